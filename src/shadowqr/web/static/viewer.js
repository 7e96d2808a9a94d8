// The 3D view: the model in millimetres with axes and a grid, spot markers, the code's
// outline, and the lamp (a directional light with shadows, drawn as a handle one can drag).
import * as THREE from 'three';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';
import { STLLoader } from 'three/addons/loaders/STLLoader.js';
import { mergeVertices } from 'three/addons/utils/BufferGeometryUtils.js';

const DEG = Math.PI / 180;
// Shadow map texels across the code region: ~40 per module for a 25-module code at 1.5x.
const SHADOW_MAP_PX = 2048;

function niceLength(x) {
  const p = Math.pow(10, Math.floor(Math.log10(x)));
  return [1, 2, 5, 10].map((m) => m * p).filter((v) => v <= x).pop() || p;
}

function softwareRenderer() {
  const gl = document.createElement('canvas').getContext('webgl2');
  const info = gl && gl.getExtension('WEBGL_debug_renderer_info');
  const name = info ? gl.getParameter(info.UNMASKED_RENDERER_WEBGL) : '';
  if (gl) gl.getExtension('WEBGL_lose_context')?.loseContext();
  return /swiftshader|llvmpipe|softpipe|software/i.test(name);
}

export class Viewer {
  constructor(container, labels) {
    this.container = container;
    this.labelBox = labels;
    this.labels = [];
    // Multisampling costs a software renderer (SwiftShader, llvmpipe) more than half its
    // frame rate; there the edges stay jagged.
    this.software = softwareRenderer();
    this.renderer = new THREE.WebGLRenderer({ antialias: !this.software });
    this.renderer.setPixelRatio(Math.min(window.devicePixelRatio || 1, 2));
    this.renderer.shadowMap.enabled = true;
    // One shadow-map tap a pixel in software: the map is fine enough over the code (below).
    this.renderer.shadowMap.type = this.software ? THREE.BasicShadowMap : THREE.PCFShadowMap;
    // Shadows change only when the lamp or the model does, not when the camera orbits.
    this.renderer.shadowMap.autoUpdate = false;
    container.prepend(this.renderer.domElement);
    this.scene = new THREE.Scene();
    this.scene.background = new THREE.Color(0xe9e7e2);
    this.camera = new THREE.PerspectiveCamera(35, 1, 0.1, 5000);
    this.camera.up.set(0, 0, 1);
    this.camera.position.set(300, -400, 300);
    // Room light: soft light from the whole sky, no cast shadows.
    this.sky = new THREE.HemisphereLight(0xffffff, 0x6f6a60, 2.2);
    this.sky.position.set(0, 0, 1);
    this.scene.add(this.sky);
    this.lamp = new THREE.DirectionalLight(0xffffff, 3.2);
    this.lamp.castShadow = true;
    this.lamp.shadow.mapSize.set(SHADOW_MAP_PX, SHADOW_MAP_PX);
    this.lamp.shadow.bias = -0.0002;
    this.lamp.visible = false;
    this.scene.add(this.lamp, this.lamp.target);
    this.material = new THREE.MeshLambertMaterial({ color: 0xe6dfd0, flatShading: true });
    this.group = new THREE.Group();        // axes, grid
    this.markers = new THREE.Group();      // spots
    this.overlay = new THREE.Group();      // outline, lamp handle
    this.scene.add(this.group, this.markers, this.overlay);
    this.raycaster = new THREE.Raycaster();
    this.dirty = true;
    this.lampState = null;
    this.onLampDrag = null;
    this._pointer();
    this.controls = new OrbitControls(this.camera, this.renderer.domElement);
    this.controls.addEventListener('change', () => this.request());
    this.controls.addEventListener('end', () => this.markOccluded());
    new ResizeObserver(() => this.resize()).observe(container);
    this.resize();
    const loop = () => { if (this.dirty) this.render(); requestAnimationFrame(loop); };
    requestAnimationFrame(loop);
  }

  request(shadows = false) {
    this.dirty = true;
    if (shadows) this.renderer.shadowMap.needsUpdate = true;
  }

  resize() {
    const { clientWidth: w, clientHeight: h } = this.container;
    if (!w || !h) return;
    this.renderer.setSize(w, h, false);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
    this.request();
  }

  render() {
    this.dirty = false;
    this.renderer.render(this.scene, this.camera);
    const { clientWidth: w, clientHeight: h } = this.container;
    const v = new THREE.Vector3();
    for (const label of this.labels) {
      v.copy(label.at).project(this.camera);
      const hidden = v.z > 1 || Math.abs(v.x) > 1.05 || Math.abs(v.y) > 1.05;
      label.el.style.display = hidden ? 'none' : '';
      label.el.style.left = `${(v.x + 1) * 0.5 * w}px`;
      label.el.style.top = `${(1 - v.y) * 0.5 * h}px`;
    }
  }

  label(text, at, kind) {
    const el = document.createElement('div');
    el.className = `label ${kind}`;
    el.textContent = text;
    this.labelBox.append(el);
    const label = { el, at: at.clone(), kind };
    this.labels.push(label);
    return label;
  }

  clearLabels(kind) {
    this.labels = this.labels.filter((l) => (l.kind.startsWith(kind) ? (l.el.remove(), false) : true));
  }

  // Show an STL (ArrayBuffer) as the model; frame the camera on it unless keepView.
  showModel(buffer, keepView = false) {
    // Shared vertices: a sixth of the vertex work of STL's three a triangle; the flat-shaded
    // material takes each face's normal from the surface itself, so none are needed.
    const soup = new STLLoader().parse(buffer);
    soup.deleteAttribute('normal');
    const geometry = mergeVertices(soup);
    soup.dispose();
    geometry.computeBoundingBox();
    geometry.computeBoundingSphere();
    if (this.mesh) { this.scene.remove(this.mesh); this.mesh.geometry.dispose(); }
    this.mesh = new THREE.Mesh(geometry, this.material);
    this.mesh.castShadow = true;
    this.mesh.receiveShadow = true;
    this.scene.add(this.mesh);
    this.renderer.shadowMap.needsUpdate = true;
    this.box = geometry.boundingBox.clone();
    this.size = this.box.getSize(new THREE.Vector3());
    this.diag = this.size.length();
    if (!keepView) {
      this._axes();
      const c = this.box.getCenter(new THREE.Vector3());
      this.controls.target.copy(c);
      this.camera.position.copy(c).add(new THREE.Vector3(0.55, -1.0, 0.55).multiplyScalar(this.diag * 1.25));
      this.camera.near = this.diag / 500;
      this.camera.far = this.diag * 20;
      this.camera.updateProjectionMatrix();
      this.controls.update();
    }
    this.request();
  }

  _axes() {
    this.group.clear();
    this.clearLabels('axis');
    const { min, max } = this.box;
    const length = niceLength(Math.max(this.size.x, this.size.y, this.size.z) * 0.4);
    const colours = [0xd03030, 0x2c9a3c, 0x2f5fd0];
    ['X', 'Y', 'Z'].forEach((name, i) => {
      const end = min.clone();
      end.setComponent(i, end.getComponent(i) + length);
      const line = new THREE.Line(new THREE.BufferGeometry().setFromPoints([min, end]),
        new THREE.LineBasicMaterial({ color: colours[i] }));
      this.group.add(line);
      this.label(name, end.clone().add(end.clone().sub(min).multiplyScalar(0.08)), 'axis');
    });
    const mid = min.clone();
    mid.x += length / 2;
    this.axisLabel = this.label(`${length} mm`, mid, 'axis grid');
    // A floor grid of 10 mm squares under the model (the XY plane at its lowest Z).
    const cell = niceLength(Math.max(this.size.x, this.size.y) / 12);
    const span = Math.ceil(Math.max(this.size.x, this.size.y) * 1.3 / cell) * cell;
    const grid = new THREE.GridHelper(span, span / cell, 0xb0aca2, 0xcfcbc2);
    grid.rotation.x = Math.PI / 2;
    grid.position.set((min.x + max.x) / 2, (min.y + max.y) / 2, min.z);
    this.group.add(grid);
    this.axisLabel.el.textContent = `${length} mm · grid ${cell} mm`;
  }

  // Spot markers: [{at, rank, text}]; returns the marker meshes (their userData.spot).
  showSpots(spots, selected) {
    this.markers.clear();
    this.clearLabels('spot');
    const radius = Math.max(0.8, this.diag * 0.008);
    const geometry = new THREE.SphereGeometry(radius, 16, 12);
    for (const spot of spots) {
      const on = spot === selected;
      const marker = new THREE.Mesh(geometry, new THREE.MeshBasicMaterial({ color: on ? 0xffb000 : 0x23282d }));
      marker.position.fromArray(spot.at);
      marker.userData.spot = spot;
      this.markers.add(marker);
      marker.userData.label = this.label(spot.label, marker.position, on ? 'spot selected' : 'spot');
    }
    this.markOccluded();
  }

  // Hide the labels of markers the model hides from the camera: on a face turned away from
  // it, or with the model in between.
  markOccluded() {
    if (!this.mesh) return;
    this.camera.updateMatrixWorld();
    for (const marker of this.markers.children) {
      const to = marker.position.clone().sub(this.camera.position);
      const distance = to.length();
      const normal = marker.userData.spot.normal;
      const away = normal && new THREE.Vector3().fromArray(normal).dot(to) > 0;
      this.raycaster.set(this.camera.position, to.normalize());
      const hit = away ? null : this.raycaster.intersectObject(this.mesh, false)[0];
      const behind = away || (hit && hit.distance < distance - 2 * marker.geometry.parameters.radius);
      marker.userData.label.el.classList.toggle('behind', Boolean(behind));
    }
    this.request();
  }

  // Turn the view to look at a spot ({at, normal, region_size_mm}) from outside its face.
  lookAtSpot(spot) {
    const at = new THREE.Vector3().fromArray(spot.at);
    const dir = spot.normal ? new THREE.Vector3().fromArray(spot.normal).normalize()
      : this.camera.position.clone().sub(at).normalize();
    // Straight along the up axis the orbit controls cannot turn: lean toward the viewer (-Y).
    if (Math.abs(dir.dot(this.camera.up)) > 0.95) dir.add(new THREE.Vector3(0, -0.35, 0)).normalize();
    const distance = Math.max(3 * (spot.region_size_mm || 0), 0.6 * this.diag);
    this.controls.target.copy(at);
    this.camera.position.copy(at).addScaledVector(dir, distance);
    this.controls.update();
    this.markOccluded();
  }

  // The code's square on the surface (centre, normal, u, v, side in mm), or null.
  showOutline(spot) {
    this.overlay.remove(this.outline);
    this.outline = null;
    if (spot && spot.u) {
      const o = new THREE.Vector3().fromArray(spot.at);
      const n = new THREE.Vector3().fromArray(spot.normal);
      const u = new THREE.Vector3().fromArray(spot.u).multiplyScalar(spot.region_size_mm / 2);
      const v = new THREE.Vector3().fromArray(spot.v).multiplyScalar(spot.region_size_mm / 2);
      o.addScaledVector(n, Math.max(0.3, this.diag * 0.002));
      const corners = [[1, 1], [-1, 1], [-1, -1], [1, -1]].map(([a, b]) =>
        o.clone().addScaledVector(u, a).addScaledVector(v, b));
      this.outline = new THREE.LineLoop(new THREE.BufferGeometry().setFromPoints(corners),
        new THREE.LineBasicMaterial({ color: 0xffb000 }));
      this.overlay.add(this.outline);
    }
    this.request();
  }

  // The lamp of a report: design direction, code frame and size; aims the shadow camera.
  setLamp(report) {
    const n = new THREE.Vector3().fromArray(report.frame.normal).normalize();
    const d = new THREE.Vector3().fromArray(report.light.direction).normalize();
    const t = d.clone().addScaledVector(n, -d.dot(n)).normalize();
    const b = new THREE.Vector3().crossVectors(n, t);
    const origin = new THREE.Vector3().fromArray(report.frame.origin);
    const size = report.qr.region_size_mm;
    this.lampState = { n, t, b, origin, size, design: Math.asin(d.dot(n)) / DEG, reach: size * 1.4 };
    const shadow = this.lamp.shadow.camera;
    shadow.left = shadow.bottom = -0.8 * size;
    shadow.right = shadow.top = 0.8 * size;
    shadow.near = 0.5;
    shadow.far = 3 * this.diag;
    shadow.updateProjectionMatrix();
    this.lamp.shadow.normalBias = Math.max(0.01, size / SHADOW_MAP_PX);
    this.lamp.target.position.copy(origin);
    this.lamp.target.updateMatrixWorld();
    this._lampHandle();
    this.aimLamp(this.lampState.design, 0);
  }

  // Lamp at elevationDeg above the code, turned azimuthDeg from the design direction.
  aimLamp(elevationDeg, azimuthDeg) {
    const s = this.lampState;
    const e = elevationDeg * DEG, a = azimuthDeg * DEG;
    const dir = s.t.clone().multiplyScalar(Math.cos(a)).addScaledVector(s.b, Math.sin(a))
      .multiplyScalar(Math.cos(e)).addScaledVector(s.n, Math.sin(e));
    s.elevation = elevationDeg;
    s.azimuth = azimuthDeg;
    this.lamp.position.copy(s.origin).addScaledVector(dir, 1.5 * this.diag);
    this.handle.position.copy(s.origin).addScaledVector(dir, s.reach);
    this.beam.geometry.setFromPoints([this.handle.position, s.origin]);
    this.beam.computeLineDistances();
    this.lampLabel.at.copy(this.handle.position);
    this.request(true);
  }

  _lampHandle() {
    if (this.handle) this.overlay.remove(this.handle, this.beam);
    this.clearLabels('lamp');
    const s = this.lampState;
    this.handle = new THREE.Mesh(new THREE.SphereGeometry(s.size * 0.07, 20, 14),
      new THREE.MeshBasicMaterial({ color: 0xffc233 }));
    this.beam = new THREE.Line(new THREE.BufferGeometry(),
      new THREE.LineDashedMaterial({ color: 0xb58a1d, dashSize: s.size * 0.05, gapSize: s.size * 0.04 }));
    this.overlay.add(this.handle, this.beam);
    this.lampLabel = this.label('lamp: drag to turn it', this.handle.position, 'lamp');
  }

  setLampOn(on) {
    this.lamp.visible = on;
    this.sky.intensity = on ? 0.45 : 2.2;
    if (this.handle) {
      this.handle.visible = this.beam.visible = on;
      this.lampLabel.el.hidden = !on;
    }
    this.request(true);
  }

  // Look at the code from outside, as a phone would, a little from the lamp's side.
  lookAtCode() {
    const s = this.lampState;
    this.controls.target.copy(s.origin);
    this.camera.position.copy(s.origin).addScaledVector(s.n, s.size * 3.2).addScaledVector(s.t, s.size * 1.2);
    this.controls.update();
    this.request();
  }

  hit(event, objects) {
    const r = this.renderer.domElement.getBoundingClientRect();
    const p = new THREE.Vector2(((event.clientX - r.left) / r.width) * 2 - 1,
      -((event.clientY - r.top) / r.height) * 2 + 1);
    this.raycaster.setFromCamera(p, this.camera);
    return this.raycaster.intersectObjects(objects, false)[0] || null;
  }

  // Dragging the lamp handle (registered before OrbitControls, so it can stop an orbit).
  _pointer() {
    const canvas = this.renderer.domElement;
    canvas.addEventListener('pointerdown', (event) => {
      if (!this.handle || !this.lamp.visible || !this.hit(event, [this.handle])) return;
      this.dragging = true;
      this.controls.enabled = false;
      canvas.setPointerCapture(event.pointerId);
    });
    canvas.addEventListener('pointermove', (event) => {
      if (!this.dragging) return;
      const s = this.lampState;
      this.hit(event, []);
      const point = this.raycaster.ray.intersectSphere(new THREE.Sphere(s.origin, s.reach), new THREE.Vector3());
      if (!point) return;
      const dir = point.sub(s.origin).normalize();
      const elevation = Math.min(89, Math.max(1, Math.asin(dir.dot(s.n)) / DEG));
      const azimuth = Math.atan2(dir.dot(s.b), dir.dot(s.t)) / DEG;
      this.aimLamp(elevation, azimuth);
      if (this.onLampDrag) this.onLampDrag(elevation, azimuth);
    });
    canvas.addEventListener('pointerup', () => {
      if (!this.dragging) return;
      this.dragging = false;
      this.controls.enabled = true;
      this.justDragged = true;
    });
  }

  // Frames per second over `ms` milliseconds, re-rendering every frame while orbiting.
  measureFps(ms = 3000) {
    return new Promise((resolve) => {
      let frames = 0;
      const start = performance.now();
      const step = (now) => {
        const target = this.controls.target;
        this.camera.position.sub(target).applyAxisAngle(this.camera.up, 0.004).add(target);
        this.camera.lookAt(target);
        this.render();
        frames += 1;
        if (now - start < ms) requestAnimationFrame(step);
        else resolve(frames / ((performance.now() - start) / 1000));
      };
      requestAnimationFrame(step);
    });
  }
}
