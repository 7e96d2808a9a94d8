// The page's flow: model -> code settings -> spot -> embed -> light -> verify -> download.
// Every number comes from the server (the shadowqr library); this file only shows them.
import { Viewer } from './viewer.js';

const $ = (id) => document.getElementById(id);
const state = { mesh: null, spots: [], spot: null, at: null, job: null, verified: null };
const viewer = new Viewer($('viewer'), $('labels'));
const fmt = (x, digits = 1) => Number(x).toFixed(digits);
// The pipeline's stage names, in words.
const STAGES = {
  qr: 'encoding the code', load: 'loading the model', search: 'searching the best spot',
  place: 'placing the code', sample: 'sampling the surface', initial_carve: 'carving (first pass)',
  shade: 'simulating the light', modules: 'choosing modules to flip', modules_eval: 'choosing modules to flip',
  carve: 'optimizing the carving', carve_eval: 'optimizing the carving', post: 'finishing the carving',
  check: 'checking that it reads', robustness: 'checking it reads ±2.5° off', window: 'measuring the lamp window',
  fallback_eval: 'trying a shallower fallback', build: 'building the mesh', write: 'writing the files',
};
const point = (p) => `(${p.map((c) => fmt(c)).join(', ')}) mm`;

// ---- server calls ------------------------------------------------------------------------

async function api(method, url, body) {
  const init = { method, headers: {} };
  if (body instanceof FormData) init.body = body;
  else if (body !== undefined) {
    init.body = JSON.stringify(body);
    init.headers['Content-Type'] = 'application/json';
  }
  const response = await fetch(url, init);
  const data = await response.json().catch(() => ({ error: `${response.status} ${response.statusText}` }));
  if (!response.ok) {
    const error = new Error(data.error || response.statusText);
    error.field = data.field;
    throw error;
  }
  return data;
}

// Follow a job's server-sent events until it ends; onUpdate(snapshot) on each change.
function follow(id, onUpdate) {
  return new Promise((resolve) => {
    const events = new EventSource(`/api/jobs/${id}/events`);
    events.onmessage = (message) => {
      const snapshot = JSON.parse(message.data);
      onUpdate(snapshot);
      if (snapshot.state === 'done' || snapshot.state === 'failed') {
        events.close();
        resolve(snapshot);
      }
    };
    events.onerror = () => {  // the stream broke: poll instead
      events.close();
      const poll = async () => {
        const snapshot = await api('GET', `/api/jobs/${id}`);
        onUpdate(snapshot);
        if (snapshot.state === 'done' || snapshot.state === 'failed') resolve(snapshot);
        else setTimeout(poll, 500);
      };
      poll();
    };
  });
}

// ---- messages next to the controls -------------------------------------------------------

function showError(field, message) {
  const box = document.querySelector(`.error[data-for="${field}"]`) ||
    document.querySelector('.error[data-for="embed"]');
  box.textContent = message;
}

function clearErrors(...fields) {
  for (const box of document.querySelectorAll('.error')) {
    if (!fields.length || fields.includes(box.dataset.for)) box.textContent = '';
  }
}

function status(text) { $('status').textContent = text || ''; }

function enableSteps() {
  for (const s of document.querySelectorAll('.needs-model')) s.classList.toggle('disabled', !state.mesh);
  for (const s of document.querySelectorAll('.needs-result')) s.classList.toggle('disabled', !state.job);
}

// ---- 1. model ------------------------------------------------------------------------------

const scale = () => Number($('units').value);

async function showMesh(info) {
  state.mesh = info;
  state.spots = [];
  state.job = null;
  state.verified = null;
  chooseSpot(null);
  $('spot-list').innerHTML = '';
  $('spots-time').textContent = '';
  $('results').hidden = true;
  const [low, high] = info.bounds_mm;
  const size = high.map((h, i) => fmt(h - low[i])).join(' × ');
  $('model-info').innerHTML = `<b>${escape(info.name)}</b>: ${info.faces.toLocaleString('en')} triangles, ` +
    `${size} mm${info.watertight ? ', watertight' : ', <span class="bad">not watertight</span>'}`;
  status('loading the model…');
  const buffer = await (await fetch(`/api/meshes/${info.id}/mesh.stl?scale=${info.scale}`)).arrayBuffer();
  viewer.showModel(buffer);
  viewer.showSpots([]);
  viewer.setLampOn(false);
  $('viewer-hint').hidden = true;
  status('');
  enableSteps();
}

async function upload(file) {
  clearErrors();
  const form = new FormData();
  form.append('file', file, file.name);
  status(`uploading ${file.name}…`);
  try {
    await showMesh(await api('POST', `/api/meshes?scale=${scale()}`, form));
  } catch (error) {
    status('');
    showError('file', error.message);
  }
}

async function useBundled() {
  clearErrors();
  $('units').value = '1';
  try { await showMesh(await api('POST', '/api/meshes/bundled')); } catch (error) { showError('file', error.message); }
}

// ---- 2. code settings ----------------------------------------------------------------------

function codeQuery() {
  const size = $('module-auto').checked ? 'auto' : $('module-size').value;
  return new URLSearchParams({ text: $('text').value, module_size: size, ecc: $('ecc').value, scale: state.mesh.scale });
}

function jobOptions() {
  const options = { ecc: $('ecc').value, scale: state.mesh.scale };
  options.module_size_mm = $('module-auto').checked ? 'auto' : Number($('module-size').value);
  options.light_elevation_deg = $('elevation-auto').checked ? 'auto' : Number($('elevation').value);
  return { ...options, ...printOptions() };
}

// ---- print settings (the choices are the server's: MATERIALS, PRINTERS, the model axes) --

const OTHER = 'other';  // the select's entry for an albedo or a direction typed in

function printOptions() {
  const material = $('material').value === OTHER ? $('material-albedo').value.trim() : $('material').value;
  const up = $('print-up').value === OTHER ? $('print-up-direction').value.trim() : $('print-up').value;
  return { material: material === '' || isNaN(Number(material)) ? material : Number(material),
    printer: $('printer').value, print_up: up };
}

function fillSelect(select, entries) {
  select.innerHTML = '';
  for (const [value, text] of entries) select.add(new Option(text, value));
}

// The selects from /api/defaults, set to the library's defaults (a number or a direction
// default goes into the box beside its select).
function showPrintChoices(defaults) {
  const { materials, printers, print_up: axes, options } = defaults;
  fillSelect($('material'), materials.map((m) => [m.name, `${m.name}: ${m.words}`])
    .concat([[OTHER, 'a matte surface of albedo…']]));
  fillSelect($('printer'), printers.map((p) => [p.name, `${p.name}: ${p.words.replace(/^an? /, '')}`]));
  fillSelect($('print-up'), axes.map((a) => [a, a.replace('-', '−')]).concat([[OTHER, 'a direction x,y,z…']]));
  const known = (select, value) => [...select.options].some((o) => o.value === value);
  const material = String(options.material);
  $('material').value = known($('material'), material) ? material : OTHER;
  $('material-albedo').value = known($('material'), material) ? '' : material;
  $('printer').value = options.printer;
  const up = Array.isArray(options.print_up) ? options.print_up.join(',') : String(options.print_up);
  const axis = [...$('print-up').options].find((o) => o.value.toLowerCase() === up.toLowerCase());
  $('print-up').value = axis ? axis.value : OTHER;
  $('print-up-direction').value = axis ? '' : up;
  otherBoxes();
}

// The typed-in box shows beside its select when that asks for it.
function otherBoxes() {
  $('material-albedo').hidden = $('material').value !== OTHER;
  $('print-up-direction').hidden = $('print-up').value !== OTHER;
}

// ---- 3. spot -----------------------------------------------------------------------------

async function findSpots() {
  clearErrors('at', 'text', 'module_size_mm', 'ecc');
  if (state.job) await showMesh(state.mesh);  // back from the carved part to the model
  $('find-spots').disabled = true;
  status('ranking spots…');
  try {
    const found = await api('GET', `/api/meshes/${state.mesh.id}/spots?${codeQuery()}`);
    state.spots = found.spots.map((s) => ({ ...s, label: `#${s.rank} ${s.face}` }));
    $('spots-time').textContent = `ranked in ${fmt(found.seconds)} s`;
    state.spotSeconds = found.seconds;
    const list = $('spot-list');
    list.innerHTML = '';
    for (const spot of state.spots) {
      const li = document.createElement('li');
      li.className = 'spot';
      li.innerHTML = `<span class="rank">#${spot.rank}</span><span class="face">${escape(spot.face)}</span>` +
        `<span>lamp ${fmt(lampFor(spot))}°</span><span>depth ≈ ${fmt(spot.predicted_mean_depth_mm, 2)} mm</span>`;
      li.title = `at ${point(spot.at)}; the lamp embed would use, in degrees above the surface ` +
        `(every white module is lit from ${fmt(spot.min_elevation_deg)}°); ` +
        'the depth is the predicted mean carving (the optimized one is shallower); click to look at it';
      li.onclick = () => { chooseSpot(spot); viewer.lookAtSpot(spot); };
      spot.row = li;
      list.append(li);
    }
    chooseSpot(state.spots[0]);
  } catch (error) {
    showError(error.field || 'at', error.message);
  } finally {
    $('find-spots').disabled = false;
    status('');
  }
}

// The lamp elevation embed would use at a spot: the one given, or the automatic one (the
// spot's minimum plus the margin, at least the floor: the server's spot.elevation_deg).
function lampFor(spot) {
  return $('elevation-auto').checked ? spot.elevation_deg : Number($('elevation').value);
}

function chooseSpot(spot) {
  state.spot = spot;
  state.at = spot ? spot.at : null;
  for (const s of state.spots) s.row && s.row.classList.toggle('selected', s === spot);
  viewer.showSpots(state.spots.concat(spot && !state.spots.includes(spot) ? [spot] : []), spot);
  viewer.showOutline(spot);
  $('at-readout').innerHTML = !spot ? 'Spot: automatic (Embed searches the best one)' :
    `Spot ${spot.rank ? '#' + spot.rank : '(clicked)'} at ${point(spot.at)}` +
    (spot.min_elevation_deg !== undefined ? ` on the ${escape(spot.face)}: the lamp goes <b>${fmt(lampFor(spot))}°</b> ` +
      `above the surface (every white module is lit from ${fmt(spot.min_elevation_deg)}°); ` +
      `predicted depth ${fmt(spot.predicted_mean_depth_mm, 2)} mm; code ${fmt(spot.region_size_mm)} mm wide` : '');
}

async function placeAt(at) {
  clearErrors('at');
  const clicked = { at, label: 'here', rank: 0 };
  chooseSpot(clicked);
  try {
    const query = codeQuery();
    query.set('at', at.join(','));
    const found = await api('GET', `/api/meshes/${state.mesh.id}/check?${query}`);
    if (state.spot === clicked) chooseSpot({ ...found.spot, rank: 0, label: `here: ${found.spot.face}` });
  } catch (error) {
    showError(error.field || 'at', error.message);
  }
}

// ---- 4. embed ----------------------------------------------------------------------------

async function embed() {
  clearErrors();
  const body = { mesh_id: state.mesh.id, text: $('text').value, at: state.at || 'auto', options: jobOptions() };
  let id;
  try {
    id = (await api('POST', '/api/jobs', body)).id;
  } catch (error) {
    showError(error.field || 'embed', error.message);
    return;
  }
  const bar = $('embed-progress');
  bar.hidden = false;
  bar.value = 0;
  $('embed').disabled = true;
  $('cancel').hidden = false;
  $('cancel').onclick = () => api('DELETE', `/api/jobs/${id}`);
  const started = performance.now();
  const final = await follow(id, (snapshot) => {
    bar.value = snapshot.progress;
    const stage = snapshot.state === 'queued' ? 'waiting for a free worker' : STAGES[snapshot.stage] || snapshot.stage;
    $('embed-stage').textContent = `${stage}… ${Math.round(100 * snapshot.progress)} %`;
    status(`embedding… ${Math.round(100 * snapshot.progress)} %`);
  });
  $('embed').disabled = false;
  $('cancel').hidden = true;
  bar.hidden = true;
  status('');
  if (final.state === 'failed') {
    $('embed-stage').textContent = '';
    showError(final.field || 'embed', final.error);
    return;
  }
  $('embed-stage').textContent = `done in ${fmt((performance.now() - started) / 1000)} s ` +
    `(server: ${fmt(final.report.timings_s.total)} s carving)`;
  await showResult(final);
}

async function showResult(job) {
  state.job = job;
  state.verified = null;
  const report = job.report;
  const buffer = await (await fetch(fileUrl(job, 'part.stl'))).arrayBuffer();
  viewer.showModel(buffer, true);
  viewer.showSpots([]);
  viewer.showOutline(null);
  viewer.setLamp(report);
  $('lamp-elevation').value = viewer.lampState.design;
  $('lamp-azimuth').value = 0;
  setLight(true);
  viewer.lookAtCode();
  lampChanged();
  for (const name of ['U', 'Qa', 'Qad']) $(`img-${name}`).src = fileUrl(job, `${name}.png`);
  $('fig-photos').hidden = $('fig-photo-room').hidden = true;
  $('verdict').textContent = '';
  showMetrics(report);
  showGuide(job);
  showDownloads(job);
  $('results').hidden = false;
  enableSteps();
  $('step-light').scrollIntoView({ block: 'start', behavior: 'smooth' });
}

function fileUrl(job, name) { return `/api/jobs/${job.id}/files/${encodeURIComponent(name)}`; }

function showMetrics(report) {
  const m = report.metrics, qr = report.qr, light = report.light;
  const win = light.predicted_window_deg;
  const rows = [
    ['QR code', `version ${qr.version}-${qr.ecc}, ${qr.modules} × ${qr.modules} modules`],
    ['module / code side', `${fmt(qr.module_size_mm, 2)} mm / ${fmt(qr.region_size_mm)} mm`],
    ['lamp elevation', `${fmt(light.elevation_deg)}°` + (win ? ` (reads ${fmt(win[0])}–${fmt(win[1])}°)` : '')],
    ['mean carving depth', `${fmt(m.mean_depth_mm, 3)} mm`],
    ['deepest cut / raised', `${fmt(m.max_inward_mm, 2)} / ${fmt(m.max_outward_mm, 2)} mm`],
    ['symbol contrast', fmt(m.symbol_contrast, 2)],
    ['modules flipped', m.flipped_modules],
    ['decodes (simulated)', m.decoded ? '<span class="ok">yes</span>' : '<span class="bad">no</span>'],
    ['material / printer', `${escape((report.material || {}).name)} / ${escape((report.print || {}).printer)}`],
    ['carving time', `${fmt(report.timings_s.total)} s`],
  ];
  const warnings = (report.warnings || []).map((w) => `<tr><td>warning</td><td>${escape(w)}</td></tr>`).join('');
  $('metrics').innerHTML = '<table>' + rows.map(([k, v]) => `<tr><td>${k}</td><td>${v}</td></tr>`).join('') +
    warnings + '</table>';
}

// How to print it and what it should read in, beside the lamp and phone lines.
function showPrint(report) {
  const block = report.print || {}, material = report.material || {};
  const reads = material.predicted_reads_in;
  const lines = [
    block.words && `${block.words}; ${block.up_words || 'printed as the model stands'}`,
    material.words && `in ${material.words}`,
    reads && `reads (predicted) in: ${reads.length ? reads.join(', ') : 'none of the table'}`,
  ];
  $('print-words').innerHTML = lines.filter(Boolean).map((l) => `<li>${escape(l)}</li>`).join('');
}

function showGuide(job) {
  showPrint(job.report);
  const scan = job.report.scan;
  const words = $('scan-words');
  words.innerHTML = '';
  if (scan) {
    for (const line of [scan.code_faces && scan.code_faces.words, scan.lamp && scan.lamp.words,
      scan.phone && scan.phone.words, scan.room && scan.room.words, scan.advice]) {
      if (line) words.insertAdjacentHTML('beforeend', `<li>${escape(line)}</li>`);
    }
  }
  const has = job.files.includes('scan_guide.png');
  if (has) {
    $('img-guide').src = $('guide-link').href = fileUrl(job, 'scan_guide.png');
  } else {
    $('img-guide').removeAttribute('src');
    $('guide-link').removeAttribute('href');
  }
  if (!has && !scan) words.innerHTML = '<li>This shadowqr writes no scan guide.</li>';
}

function showDownloads(job, reportJob = job) {
  const stem = state.mesh.name.replace(/\.[^.]*$/, '') || 'part';
  for (const a of document.querySelectorAll('#downloads a')) {
    const name = a.dataset.file;
    const owner = name === 'report.json' ? reportJob : job;
    if (owner.files.includes(name)) {
      a.href = fileUrl(owner, name);
      a.download = name.startsWith('part.') ? `${stem}_qr.${name.split('.')[1]}` : `${stem}_qr.${name}`;
    } else {
      a.removeAttribute('href');
    }
  }
}

// ---- 5. light ----------------------------------------------------------------------------

function setLight(lamp) {
  viewer.setLampOn(lamp);
  status(lamp ? 'lamp on: the code shows in the shadows it casts; switch to room light to see it vanish' :
    'room light: the code is hard to see; switch the lamp on to see it appear');
  $('light-lamp').classList.toggle('on', lamp);
  $('light-room').classList.toggle('on', !lamp);
  lampChanged();
}

function lampChanged() {
  if (!state.job) return;
  const elevation = Number($('lamp-elevation').value), azimuth = Number($('lamp-azimuth').value);
  viewer.aimLamp(elevation, azimuth);
  $('lamp-elevation-value').textContent = `${fmt(elevation)}°`;
  $('lamp-azimuth-value').textContent = `${azimuth > 0 ? '+' : ''}${fmt(azimuth, 0)}°`;
  const light = state.job.report.light;
  const win = light.predicted_window_deg, az = light.predicted_azimuth_window_deg;
  const inside = (!win || (elevation >= win[0] && elevation <= win[1])) && (!az || (azimuth >= az[0] && azimuth <= az[1]));
  const lampOn = $('light-lamp').classList.contains('on');
  $('lamp-readout').innerHTML = !lampOn ? 'Room light only: the code should be hard to see.' :
    `Design lamp: ${fmt(light.elevation_deg)}° above the surface` +
    (win ? `; the code reads from ${fmt(win[0])}° to ${fmt(win[1])}°` : '') +
    (az ? ` and turned ${fmt(az[0], 0)}° to +${fmt(az[1], 0)}°` : '') + '. ' +
    (inside ? '<span class="ok">This lamp is inside that window.</span>' :
      '<span class="bad">This lamp is outside it: the code fades.</span>');
}

// ---- 6. verify ---------------------------------------------------------------------------

async function verify() {
  clearErrors('verify');
  let id;
  try {
    id = (await api('POST', `/api/jobs/${state.job.id}/verify`)).id;
  } catch (error) {
    showError('verify', error.message);
    return;
  }
  const bar = $('verify-progress');
  bar.hidden = false;
  $('verify').disabled = true;
  const final = await follow(id, (snapshot) => {
    bar.value = snapshot.progress;
    $('verify-stage').textContent = snapshot.state === 'queued' ? 'waiting for a free worker…' :
      `rendering: ${snapshot.stage}`;
    status(`verifying… ${Math.round(100 * snapshot.progress)} %`);
  });
  bar.hidden = true;
  $('verify').disabled = false;
  $('verify-stage').textContent = '';
  status('');
  if (final.state === 'failed') { showError('verify', final.error); return; }
  state.verified = final;
  const verdict = final.report.verification;
  $('verdict').innerHTML = `<span class="${verdict.passed ? 'ok' : 'bad'}">${verdict.passed ? 'PASSED' : 'FAILED'}</span>: ` +
    escape(verdict.reason);
  const lit = final.files.find((n) => n === 'photo_lit_e+0.0_a+0.0.png');
  if (lit) { $('img-photo-lit').src = fileUrl(final, lit); $('fig-photos').hidden = false; }
  if (final.files.includes('photo_ambient.png')) {
    $('img-photo-room').src = fileUrl(final, 'photo_ambient.png');
    $('fig-photo-room').hidden = false;
  }
  showDownloads(state.job, final);
  $('results').scrollLeft = 0;
}

// ---- defaults -----------------------------------------------------------------------------

// The controls start at the library's defaults (shadowqr.Options()), as the server gives them.
async function loadDefaults() {
  const defaults = await api('GET', '/api/defaults');
  const { text, options } = defaults;
  showPrintChoices(defaults);
  $('text').value = text;
  const autoSize = options.module_size_mm === 'auto';
  $('module-auto').checked = autoSize;
  $('module-size').value = autoSize ? 1.2 : options.module_size_mm;
  $('module-size').disabled = autoSize;
  $('ecc').value = options.ecc;
  const autoLamp = options.light_elevation_deg === null;
  $('elevation-auto').checked = autoLamp;
  $('elevation').value = autoLamp ? options.elevation_floor_deg + options.elevation_margin_deg : options.light_elevation_deg;
  $('elevation').disabled = autoLamp;
  state.defaults = options;
}

// ---- wiring ------------------------------------------------------------------------------

function escape(text) {
  return String(text).replace(/[&<>"]/g, (c) => ({ '&': '&amp;', '<': '&lt;', '>': '&gt;', '"': '&quot;' }[c]));
}

function wire() {
  $('file-input').onchange = (e) => e.target.files[0] && upload(e.target.files[0]);
  for (const zone of [$('drop'), $('viewer')]) {
    zone.addEventListener('dragover', (e) => { e.preventDefault(); zone.classList.add('over'); });
    zone.addEventListener('dragleave', () => zone.classList.remove('over'));
    zone.addEventListener('drop', (e) => {
      e.preventDefault();
      zone.classList.remove('over');
      if (e.dataTransfer.files[0]) upload(e.dataTransfer.files[0]);
    });
  }
  $('bundled').onclick = useBundled;
  $('units').onchange = () => state.mesh && api('GET', `/api/meshes/${state.mesh.id}?scale=${scale()}`)
    .then(showMesh).catch((error) => showError('file', error.message));
  $('module-auto').onchange = () => { $('module-size').disabled = $('module-auto').checked; };
  $('elevation-auto').onchange = () => { $('elevation').disabled = $('elevation-auto').checked; };
  $('material').onchange = $('print-up').onchange = otherBoxes;
  $('find-spots').onclick = findSpots;
  $('embed').onclick = embed;
  $('light-room').onclick = () => setLight(false);
  $('light-lamp').onclick = () => setLight(true);
  $('lamp-elevation').oninput = lampChanged;
  $('lamp-azimuth').oninput = lampChanged;
  $('lamp-reset').onclick = () => {
    $('lamp-elevation').value = viewer.lampState.design;
    $('lamp-azimuth').value = 0;
    lampChanged();
  };
  $('verify').onclick = verify;
  viewer.onLampDrag = (elevation, azimuth) => {
    $('lamp-elevation').value = elevation;
    $('lamp-azimuth').value = azimuth;
    lampChanged();
  };
  wireClicks();
}

// A click (not a drag) on the model places the code; on a marker it picks that spot.
function wireClicks() {
  const canvas = viewer.renderer.domElement;
  let down = null, lastMove = 0;
  canvas.addEventListener('pointerdown', (e) => { down = [e.clientX, e.clientY]; });
  canvas.addEventListener('pointerup', (e) => {
    const click = down && Math.hypot(e.clientX - down[0], e.clientY - down[1]) < 5;
    down = null;
    if (viewer.justDragged) { viewer.justDragged = false; return; }
    if (!click || !state.mesh || state.job || !viewer.mesh) return;
    const marker = viewer.hit(e, viewer.markers.children);
    if (marker) { chooseSpot(marker.object.userData.spot); viewer.lookAtSpot(marker.object.userData.spot); return; }
    const hit = viewer.hit(e, [viewer.mesh]);
    if (hit) placeAt(hit.point.toArray().map((c) => Math.round(c * 100) / 100));
  });
  canvas.addEventListener('pointermove', (e) => {
    if (!viewer.mesh || e.timeStamp - lastMove < 120) return;
    lastMove = e.timeStamp;
    const hit = viewer.hit(e, [viewer.mesh]);
    $('cursor').textContent = hit ? `cursor at ${point(hit.point.toArray())}` : '';
  });
}

wire();
enableSteps();
await loadDefaults().catch((error) => showError('text', `the server's defaults did not load: ${error.message}`));
window.shadowqr = { state, viewer, readyAt: performance.now(), measureFps: (ms) => viewer.measureFps(ms) };
document.body.dataset.ready = '1';
