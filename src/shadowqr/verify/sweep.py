"""Decoding success rates over many noisy trials, one scene parameter varied at a time.

The curves of the paper's Figure 18 b-d from the independent verifier: light elevation, light
azimuth, ambient level (with ambient light alone) and camera tilt. Each light condition is
path-traced once; the trials differ only in the camera noise. The 2D reference is the original
code as a flat print seen through the same camera. See docs/method/verification.md.
"""
from __future__ import annotations

import math
import time
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from dataclasses import asdict, dataclass, replace
from typing import Callable, Sequence

import numpy as np

from ..phone.camera import PhoneCamera
from ..phone.decode import decode_opencv, decode_zxing
from .render import Renderer, RenderSettings, camera_axes, frame_from_report

__all__ = ["SweepPlan", "DEFAULT_PLAN", "QUICK_PLAN", "sweep", "decode_window", "describe_window",
           "reference_code", "reference_reflectance"]

DECODERS = ("zxing", "opencv")
#: Success rate (any decoder) a light elevation needs to be inside the decode window.
WINDOW_THRESHOLD = 0.9


@dataclass(frozen=True)
class SweepPlan:
    """Which points each curve samples and how (units in the names)."""

    elevation_offsets_deg: tuple[float, ...] = tuple(float(x) for x in range(-6, 7))
    """Light elevations relative to the design elevation."""
    azimuth_offsets_deg: tuple[float, ...] = tuple(float(x) for x in range(-20, 21, 5))
    """Light azimuths relative to the design azimuth (counter-clockwise seen from outside)."""
    ambient_scales: tuple[float, ...] = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0)
    """Ambient radiance as a multiple of the design's (directional light unchanged)."""
    tilts_deg: tuple[float, ...] = (0.0, 10.0, 20.0, 30.0, 40.0)
    """Perspective camera tilts about the code's u axis (toward the code's bottom edge)."""
    trials: int = 50
    """Noisy captures per point (the paper repeats each experiment 50 times)."""
    spp: int = 32
    """Samples per pixel of every render (MC noise is far below the camera's shot noise)."""
    grid: bool = False
    """Also sample every elevation x azimuth pair (the window in both angles at once)."""


DEFAULT_PLAN = SweepPlan()
#: For tests and a first look: about 10 renders at low spp and a handful of trials.
QUICK_PLAN = SweepPlan(elevation_offsets_deg=(-3.0, 0.0, 3.0),
                       azimuth_offsets_deg=(-10.0, 0.0, 10.0),
                       ambient_scales=(0.5, 1.0, 4.0), tilts_deg=(0.0, 30.0), trials=8, spp=16)


# -- the 2D reference -----------------------------------------------------------------------


def reference_code(report: dict) -> np.ndarray:
    """(n, n) bool, True = dark: segno's symbol of the report's payload, version, ECC, mask,
    with the report's quiet zone (n = modules + 2 * quiet zone)."""
    import segno

    qr = report["qr"]
    symbol = segno.make_qr(str(report["payload"]), version=int(qr["version"]),
                           error=str(qr["ecc"]).lower(), mask=int(qr["mask"]),
                           boost_error=False)
    dark = np.array([list(row) for row in symbol.matrix], dtype=bool)
    if dark.shape[0] != int(qr["modules"]):
        raise ValueError(f"segno made a {dark.shape[0]}-module symbol, the report says "
                         f"{qr['modules']}")
    return np.pad(dark, int(qr.get("quiet_zone_modules", 4)))


def reference_reflectance(report: dict, renderer: Renderer, *, supersample: int = 4
                          ) -> np.ndarray:
    """(H, W) float64 reflectance (albedo where white, 0 where dark) of the 2D code printed on
    an unbounded white plane through the code's frame, as ``renderer``'s camera sees it.

    The camera geometry is the one :mod:`shadowqr.verify.render` gives Mitsuba (orthographic along
    ``-normal``; or a pinhole at ``distance_mm`` with the axes of
    :func:`~shadowqr.verify.render.camera_axes`, field of view across its right axis), each
    pixel the mean of ``supersample``^2 rays (a box filter, as Mitsuba's film uses).
    """
    dark = reference_code(report)
    view = renderer.view
    settings = renderer.settings
    res = renderer.resolution_px
    half = 0.5 * renderer.view_side_mm
    n_total = dark.shape[0]
    side = n_total * view.module_size_mm
    # Sub-pixel centres in normalised image coordinates: x right (+u), y down (+v), in [-1, 1].
    k = int(supersample)
    centres = (np.arange(res * k) + 0.5) / (res * k) * 2.0 - 1.0
    x, y = np.meshgrid(centres, centres)
    if settings.projection == "orthographic":
        a, b = x * half, y * half
    else:
        distance = renderer.distance_mm
        # The renderer's camera in frame coordinates (u, v, n), looking at the origin.
        to_frame = np.stack([view.u, view.v, view.normal])
        right, down, back = (to_frame @ a for a in camera_axes(view, settings))
        eye = distance * back
        forward = -back
        scale = half / distance  # tan(fov / 2)
        rays = (forward[None, None, :] + scale * x[..., None] * right
                + scale * y[..., None] * down)
        s = -eye[2] / rays[..., 2]  # intersect the plane n = 0
        a = eye[0] + s * rays[..., 0]
        b = eye[1] + s * rays[..., 1]
    cols = np.floor((a + 0.5 * side) / view.module_size_mm).astype(np.int64)
    rows = np.floor((b + 0.5 * side) / view.module_size_mm).astype(np.int64)
    inside = (rows >= 0) & (rows < n_total) & (cols >= 0) & (cols < n_total)
    black = np.zeros(rows.shape, dtype=bool)
    black[inside] = dark[rows[inside], cols[inside]]
    reflectance = np.where(black, 0.0, float(renderer.material["albedo"]))
    return reflectance.reshape(res, k, res, k).mean(axis=(1, 3))


# -- trials ---------------------------------------------------------------------------------


def _decode_trials(optics: np.ndarray, exposure: float, camera: PhoneCamera, payload: str,
                   seed: int, condition: int, trials: int) -> tuple[np.ndarray, float]:
    """(trials, 2) bool: did zxing / OpenCV read ``payload`` from each noisy capture; and the
    seconds it took.

    ``optics`` is the radiance after the camera's blur (``camera.optics``); ``camera`` has its
    blur switched off, so the blur is computed once per condition, not once per trial.
    """
    t = time.perf_counter()
    out = np.zeros((trials, len(DECODERS)), dtype=bool)
    for trial in range(trials):
        photo = camera.capture(optics, np.random.default_rng([seed, condition, trial]),
                               exposure=exposure)
        out[trial, 0] = decode_zxing(photo) == payload
        out[trial, 1] = decode_opencv(photo) == payload
    return out, time.perf_counter() - t


class _Serial(Executor):
    """Runs submitted calls at once (workers=1; no process start-up cost)."""

    def submit(self, fn, /, *args, **kwargs):
        future: Future = Future()
        try:
            future.set_result(fn(*args, **kwargs))
        except BaseException as exc:  # handed to the caller through the future
            future.set_exception(exc)
        return future


def _executor(workers: int) -> Executor:
    if workers <= 1:
        return _Serial()
    import multiprocessing

    # 'spawn': the parent holds Mitsuba's JIT threads, which must not be forked.
    return ProcessPoolExecutor(max_workers=workers,
                               mp_context=multiprocessing.get_context("spawn"))


def _rates(success: np.ndarray) -> dict:
    rates = {name: float(success[:, i].mean()) for i, name in enumerate(DECODERS)}
    rates["any"] = float(success.any(axis=1).mean())
    return rates


def decode_window(elevations_deg, any_rates, design_elevation_deg: float,
                  threshold: float = WINDOW_THRESHOLD) -> dict:
    """The contiguous run of swept light elevations around the design elevation where at least
    ``threshold`` of the trials decode (any decoder).

    Returns ``{"design_elevation_deg", "threshold", "low_deg", "high_deg", "width_deg",
    "low_offset_deg", "high_offset_deg", "bounded_below", "bounded_above"}``; ``bounded_*`` is
    False when the run reaches the end of the sweep (the true window may be wider). ``low_deg``
    etc. are None when the design elevation itself decodes less often than ``threshold``.
    """
    x = np.asarray(elevations_deg, dtype=np.float64)
    rate = np.asarray(any_rates, dtype=np.float64)
    order = np.argsort(x)
    x, rate = x[order], rate[order]
    window = {"design_elevation_deg": float(design_elevation_deg), "threshold": threshold,
              "low_deg": None, "high_deg": None, "width_deg": None, "low_offset_deg": None,
              "high_offset_deg": None, "bounded_below": None, "bounded_above": None}
    centre = int(np.argmin(np.abs(x - design_elevation_deg)))
    if x.size == 0 or rate[centre] < threshold:
        return window
    lo = hi = centre
    while lo > 0 and rate[lo - 1] >= threshold:
        lo -= 1
    while hi < x.size - 1 and rate[hi + 1] >= threshold:
        hi += 1
    window.update(low_deg=float(x[lo]), high_deg=float(x[hi]), width_deg=float(x[hi] - x[lo]),
                  low_offset_deg=float(x[lo] - design_elevation_deg),
                  high_offset_deg=float(x[hi] - design_elevation_deg),
                  bounded_below=bool(lo > 0), bounded_above=bool(hi < x.size - 1))
    return window


def describe_window(window: dict) -> str:
    """'7.0° to 15.0°' for a :func:`decode_window`; '<=' / '>=' mark an end that reaches the end
    of the sweep (the window may be wider); 'none' when the design elevation fails."""
    if window["low_deg"] is None:
        return "none"
    low = ("<=" if not window["bounded_below"] else "") + f"{window['low_deg']:.1f}°"
    high = (">=" if not window["bounded_above"] else "") + f"{window['high_deg']:.1f}°"
    return f"{low} to {high}"


# -- the sweep ------------------------------------------------------------------------------


def sweep(mesh, report: dict, *, trials: int = 50, seed: int = 0, quick: bool = False,
          progress: Callable[[str, int, int], None] | None = None,
          plan: SweepPlan | None = None, camera: PhoneCamera = PhoneCamera(),
          settings: RenderSettings | None = None, workers: int = 1,
          azimuths_deg: Sequence[float] | None = None) -> dict:
    """Success rates of the decoders over ``trials`` noisy captures per point of every curve.

    Parameters
    ----------
    mesh : trimesh.Trimesh or (vertices, faces): the final (carved) mesh, mm
    report : dict, the report.json contract (``payload``, ``qr`` with version/ecc/mask,
        ``frame``, ``light``)
    trials : captures per point (in ``quick`` mode at most ``QUICK_PLAN.trials``)
    seed : seeds the renders and the camera noise: the result is deterministic for it
    quick : use :data:`QUICK_PLAN` (few points, low spp, few trials) instead of
        :data:`DEFAULT_PLAN`
    progress : called as ``progress(what, done, total)`` after each render and each decoded
        point (``total`` = renders + points)
    plan : the points to sample (overrides ``quick``; ``trials`` still applies)
    camera : the phone model (its blur is applied once per condition, noise per trial)
    settings : render settings (resolution, albedo, light levels); projection and tilt are set
        per curve, spp by the plan
    workers : decoding processes; 1 (default) decodes in this process. With more, decoding
        runs in spawned worker processes while Mitsuba renders the next condition (the CLI uses
        2); as with any multiprocessing code, a calling script needs the
        ``if __name__ == "__main__":`` guard, because the workers import the main module.
    azimuths_deg : light azimuth offsets (degrees) for the azimuth curve, and then also the
        elevation x azimuth grid; None = the plan's offsets (a grid only if ``plan.grid``)

    Returns
    -------
    dict (JSON-ready): ``curves`` -> ``elevation`` / ``azimuth`` / ``ambient`` / ``tilt``, each
    ``{"x", "unit", "label", "rates": {"zxing", "opencv", "any"}: [per x], ...}``, ``tilt`` and
    ``ambient`` with ``reference_2d`` rates too; ``ambient_only`` rates; ``decode_window`` (see
    :func:`decode_window`); with a grid, ``grid`` (see :func:`_grid`); the design light,
    plan, camera and ``timings_s``.
    """
    t_start = time.perf_counter()
    plan = plan or (QUICK_PLAN if quick else DEFAULT_PLAN)
    trials = int(trials)
    if quick and plan is QUICK_PLAN:
        trials = min(trials, QUICK_PLAN.trials)
    if azimuths_deg is not None:
        plan = replace(plan, azimuth_offsets_deg=tuple(float(a) for a in azimuths_deg),
                       grid=True)
    if trials < 1:
        raise ValueError(f"trials must be >= 1, got {trials}")
    workers = max(1, int(workers))
    settings = replace(settings or RenderSettings(), spp=int(plan.spp),
                       projection="orthographic", tilt_deg=0.0)
    payload = str(report["payload"])
    view = frame_from_report(report)
    reference_code(report)  # fail early on a report segno cannot reproduce
    points = _points(plan, view.elevation_deg, view.azimuth_deg)
    pool = _executor(workers)
    try:
        queue = _TrialQueue(pool, camera, payload, seed, trials, progress,
                            points.renders + points.decoded)
        renderer = Renderer(mesh, report, settings)
        _queue_light_curves(queue, renderer, points, plan, seed)
        _queue_tilt_curves(queue, mesh, report, settings, points, plan, seed)
        _queue_ambient_reference(queue, report, renderer, settings, points, plan)
        if plan.grid:
            _queue_grid(queue, renderer, points, seed)
        results = queue.results()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
    timings = queue.timings
    timings["total"] = time.perf_counter() - t_start
    return _sweep_result(results, points, plan, report, view, settings, renderer, camera,
                         trials=trials, seed=seed, quick=quick, workers=workers,
                         timings=timings)


@dataclass(frozen=True)
class _Points:
    """The light conditions one sweep samples around the design light."""

    design_elevation_deg: float
    design_azimuth_deg: float
    elevation_offsets: tuple[float, ...]
    """Sorted, 0 included, only elevations within 0.5-89.5 degrees."""
    azimuth_offsets: tuple[float, ...]
    """Sorted, 0 included."""
    renders: int
    decoded: int
    """Points whose trials are decoded (every curve's points, references included)."""


def _points(plan: SweepPlan, design_elevation: float, design_azimuth: float) -> _Points:
    elevation_offsets = [float(e) for e in plan.elevation_offsets_deg
                         if 0.5 <= design_elevation + float(e) <= 89.5]
    if 0.0 not in elevation_offsets:
        elevation_offsets.append(0.0)
    elevation_offsets.sort()
    azimuth_offsets = sorted({float(a) for a in plan.azimuth_offsets_deg} | {0.0})
    # Grid points off the elevation and azimuth curves (those are shared with the curves).
    n_grid = (len(elevation_offsets) - 1) * (len(azimuth_offsets) - 1) if plan.grid else 0
    n_renders = (1 + len(elevation_offsets) + (len(azimuth_offsets) - 1)
                 + 2 * len(plan.tilts_deg) + n_grid)
    n_points = (len(elevation_offsets) + len(azimuth_offsets) - 1 + len(plan.ambient_scales) + 1
                + 2 * len(plan.tilts_deg) + len(plan.ambient_scales) + n_grid)
    return _Points(design_elevation_deg=design_elevation, design_azimuth_deg=design_azimuth,
                   elevation_offsets=tuple(elevation_offsets),
                   azimuth_offsets=tuple(azimuth_offsets), renders=n_renders, decoded=n_points)


class _TrialQueue:
    """Times the renders, queues each light condition's trials on the pool and counts the
    steps for ``progress``. Conditions are numbered in the order they are queued: the number
    seeds their trials' noise."""

    def __init__(self, pool: Executor, camera: PhoneCamera, payload: str, seed: int,
                 trials: int, progress: Callable[[str, int, int], None] | None,
                 total_steps: int):
        self.pool = pool
        self.camera = camera
        self.sharp = replace(camera, blur_sigma_px=0.0)
        self.payload = payload
        self.seed = seed
        self.trials = trials
        self.progress = progress
        self.total_steps = total_steps
        self.done_steps = 0
        self.timings = {"render": 0.0, "decode": 0.0, "decode_wait": 0.0}
        self.pending: dict[str, Future] = {}
        self.ambient: np.ndarray | None = None
        """The orthographic ambient render, once made (every light condition adds it)."""
        self.condition_ids: dict[str, int] = {}

    def step(self, what: str) -> None:
        self.done_steps += 1
        if self.progress is not None:
            self.progress(what, self.done_steps, self.total_steps)

    def rendered(self, what: str, work: Callable[[], np.ndarray]) -> np.ndarray:
        """``work()``, a render, timed and counted as a step."""
        t = time.perf_counter()
        image = work()
        self.timings["render"] += time.perf_counter() - t
        self.step(f"rendered {what}")
        return image

    def submit(self, key: str, radiance: np.ndarray) -> None:
        """Queue the trials of one light condition (a radiance image)."""
        camera = self.camera
        self.condition_ids[key] = len(self.condition_ids)
        exposure = (camera.exposure if camera.exposure is not None
                    else camera.auto_exposure(radiance))
        future = self.pool.submit(_decode_trials, camera.optics(radiance), float(exposure),
                                  self.sharp, self.payload, self.seed, self.condition_ids[key],
                                  self.trials)
        self.pending[key] = future

    def results(self) -> dict[str, np.ndarray]:
        """Wait for every queued condition: key -> (trials, 2) bool successes."""
        results = {}
        t = time.perf_counter()
        for key, future in self.pending.items():
            results[key], seconds = future.result()
            self.timings["decode"] += seconds
            self.step(f"decoded {key}")
        self.timings["decode_wait"] += time.perf_counter() - t
        return results


def _queue_light_curves(queue: _TrialQueue, renderer: Renderer, points: _Points,
                        plan: SweepPlan, seed: int) -> None:
    """Render ambient light and each elevation and azimuth; queue those conditions, and the
    ambient levels (``k * ambient + design light``) and ambient light alone."""
    ambient = queue.rendered("ambient light", lambda: renderer.render_ambient(seed=seed))
    queue.ambient = ambient
    for index, d_elev in enumerate(points.elevation_offsets):
        directional = queue.rendered(
            f"light elevation {points.design_elevation_deg + d_elev:.1f}°",
            lambda d=d_elev, i=index: renderer.render_directional(
                elevation_offset_deg=d, seed=seed + 1 + i))
        queue.submit(f"elevation:{d_elev}", ambient + directional)
        if d_elev == 0.0:
            for scale in plan.ambient_scales:
                queue.submit(f"ambient:{scale}", scale * ambient + directional)
            queue.submit("ambient_only", ambient)
    for index, d_azim in enumerate(points.azimuth_offsets):
        if d_azim == 0.0:
            continue
        directional = queue.rendered(
            f"light azimuth {d_azim:+.0f}°",
            lambda d=d_azim, i=index: renderer.render_directional(
                azimuth_offset_deg=d, seed=seed + 101 + i))
        queue.submit(f"azimuth:{d_azim}", ambient + directional)


def _queue_grid(queue: _TrialQueue, renderer: Renderer, points: _Points, seed: int) -> None:
    """Render and queue each elevation x azimuth pair that neither curve has (both offsets
    non-zero); the sampler seed of the k-th is ``seed + 1001 + k``."""
    pairs = [(e, a) for e in points.elevation_offsets for a in points.azimuth_offsets
             if e != 0.0 and a != 0.0]
    for k, (d_elev, d_azim) in enumerate(pairs):
        elevation = points.design_elevation_deg + d_elev
        directional = queue.rendered(
            f"light elevation {elevation:.1f}°, azimuth {d_azim:+.0f}°",
            lambda e=d_elev, a=d_azim, i=k: renderer.render_directional(
                elevation_offset_deg=e, azimuth_offset_deg=a, seed=seed + 1001 + i))
        queue.submit(f"grid:{d_elev}:{d_azim}", queue.ambient + directional)


def _grid_key(d_elev: float, d_azim: float) -> str:
    """The queued condition holding one grid point (the curves hold its row and column)."""
    if d_azim == 0.0:
        return f"elevation:{d_elev}"
    if d_elev == 0.0:
        return f"azimuth:{d_azim}"
    return f"grid:{d_elev}:{d_azim}"


def _grid(results: dict, points: _Points) -> dict:
    """The elevation x azimuth grid: ``rates[decoder][i][j]`` at elevation offset ``i`` and
    azimuth offset ``j``; ``read`` where any decoder reaches :data:`WINDOW_THRESHOLD`."""
    elevations, azimuths = points.elevation_offsets, points.azimuth_offsets
    per = [[_rates(results[_grid_key(e, a)]) for a in azimuths] for e in elevations]
    rates = {name: [[cell[name] for cell in row] for row in per] for name in (*DECODERS, "any")}
    read = [[cell["any"] >= WINDOW_THRESHOLD for cell in row] for row in per]
    return {"label": "light elevation x azimuth offset", "unit": "deg",
            "elevation_offsets_deg": list(elevations),
            "elevation_deg": [points.design_elevation_deg + e for e in elevations],
            "azimuth_offsets_deg": list(azimuths), "threshold": WINDOW_THRESHOLD,
            "rates": rates, "read": read, "points_read": int(sum(map(sum, read))),
            "all_read": all(all(row) for row in read)}


def _flat_light(settings: RenderSettings, design_elevation: float) -> float:
    """The directional light's radiance share on a flat Lambertian print, E_d sin(theta) / pi
    (its reflectance multiplies it and the ambient radiance)."""
    return (settings.directional_irradiance
            * math.sin(math.radians(design_elevation)) / math.pi)


def _queue_tilt_curves(queue: _TrialQueue, mesh, report: dict, settings: RenderSettings,
                       points: _Points, plan: SweepPlan, seed: int) -> None:
    """For each camera tilt: render the mesh in perspective and queue it, with the 2D code seen
    the same way."""
    flat_light = _flat_light(settings, points.design_elevation_deg)
    for index, tilt in enumerate(plan.tilts_deg):
        tilted = Renderer(mesh, report, replace(settings, projection="perspective",
                                                tilt_deg=float(tilt)))
        lit = (queue.rendered(f"ambient light, camera tilt {tilt:.0f}°",
                              lambda r=tilted, i=index: r.render_ambient(seed=seed + 201 + i))
               + queue.rendered(f"design light, camera tilt {tilt:.0f}°",
                                lambda r=tilted, i=index: r.render_directional(
                                    seed=seed + 301 + i)))
        queue.submit(f"tilt:{tilt}", lit)
        paper = reference_reflectance(report, tilted)
        queue.submit(f"tilt2d:{tilt}", paper * (settings.ambient_radiance + flat_light))


def _queue_ambient_reference(queue: _TrialQueue, report: dict, renderer: Renderer,
                             settings: RenderSettings, points: _Points,
                             plan: SweepPlan) -> None:
    """Queue the 2D code under each ambient level (no render: a flat print is computed)."""
    flat_light = _flat_light(settings, points.design_elevation_deg)
    paper = reference_reflectance(report, renderer)
    for scale in plan.ambient_scales:
        queue.submit(f"ambient2d:{scale}",
                     paper * (scale * settings.ambient_radiance + flat_light))


def _curve(results: dict, prefix: str, xs) -> dict:
    per = [_rates(results[f"{prefix}:{x}"]) for x in xs]
    return {name: [p[name] for p in per] for name in (*DECODERS, "any")}


def _azimuth_rates(results: dict, azimuth_offsets) -> dict:
    """The azimuth curve; its 0 offset is the elevation curve's design point."""
    azimuth_rates = {name: [] for name in (*DECODERS, "any")}
    for d_azim in azimuth_offsets:
        rates = _rates(results["elevation:0.0" if d_azim == 0.0 else f"azimuth:{d_azim}"])
        for name in azimuth_rates:
            azimuth_rates[name].append(rates[name])
    return azimuth_rates


def _flat_irradiance(settings: RenderSettings, design_elevation: float) -> tuple[float, float]:
    """Irradiance on an unoccluded flat part: pi * L_a from the sky, E_d sin(theta) from the
    light."""
    flat_ambient = math.pi * settings.ambient_radiance
    flat_direct = settings.directional_irradiance * math.sin(math.radians(design_elevation))
    return flat_ambient, flat_direct


def _curves(results: dict, points: _Points, plan: SweepPlan, settings: RenderSettings) -> dict:
    elevation_offsets = list(points.elevation_offsets)
    azimuth_offsets = list(points.azimuth_offsets)
    elevations = [points.design_elevation_deg + e for e in elevation_offsets]
    flat_ambient, flat_direct = _flat_irradiance(settings, points.design_elevation_deg)
    return {
        "elevation": {"label": "light elevation", "unit": "deg", "x": elevations,
                      "offset_deg": elevation_offsets,
                      "rates": _curve(results, "elevation", elevation_offsets)},
        "azimuth": {"label": "light azimuth offset from design", "unit": "deg",
                    "x": azimuth_offsets,
                    "azimuth_deg": [points.design_azimuth_deg + a for a in azimuth_offsets],
                    "rates": _azimuth_rates(results, azimuth_offsets)},
        "ambient": {"label": "ambient light level (x design)", "unit": "x",
                    "x": [float(s) for s in plan.ambient_scales],
                    "ambient_to_directional": [s * flat_ambient / flat_direct
                                               for s in plan.ambient_scales],
                    "rates": _curve(results, "ambient", plan.ambient_scales),
                    "reference_2d": _curve(results, "ambient2d", plan.ambient_scales)},
        "tilt": {"label": "scanning tilt", "unit": "deg", "x": [float(t) for t in plan.tilts_deg],
                 "rates": _curve(results, "tilt", plan.tilts_deg),
                 "reference_2d": _curve(results, "tilt2d", plan.tilts_deg)},
    }


def _sweep_result(results: dict, points: _Points, plan: SweepPlan, report: dict, view,
                  settings: RenderSettings, renderer: Renderer, camera: PhoneCamera, *,
                  trials: int, seed: int, quick: bool, workers: int, timings: dict) -> dict:
    """The JSON-ready result of :func:`sweep`."""
    curves = _curves(results, points, plan, settings)
    elevation = curves["elevation"]
    flat_ambient, flat_direct = _flat_irradiance(settings, points.design_elevation_deg)
    return {
        "payload": str(report["payload"]),
        "qr": {k: report["qr"][k] for k in ("version", "ecc", "mask", "modules",
                                            "module_size_mm") if k in report["qr"]},
        "design": {"elevation_deg": points.design_elevation_deg,
                   "azimuth_deg": points.design_azimuth_deg,
                   "direction": [float(x) for x in view.light],
                   "ambient_radiance": settings.ambient_radiance,
                   "directional_irradiance": settings.directional_irradiance,
                   "ambient_to_directional": flat_ambient / flat_direct},
        "trials": trials,
        "seed": int(seed),
        "quick": bool(quick),
        "plan": {**asdict(plan), "trials": trials},
        "camera": asdict(camera),
        "render": {"variant": renderer.variant, "spp": settings.spp,
                   "max_depth": settings.max_depth, "resolution_px": renderer.resolution_px,
                   "px_per_module": settings.px_per_module, "faces": renderer.face_count,
                   "renders": points.renders},
        "curves": curves,
        "ambient_only": {"rates": _rates(results["ambient_only"]),
                         "note": "ambient light alone; an unobtrusive code decodes rarely"},
        "decode_window": decode_window(elevation["x"], elevation["rates"]["any"],
                                       points.design_elevation_deg),
        "timings_s": {k: round(v, 3) for k, v in timings.items()},
        "workers": int(workers),
        **({"grid": _grid(results, points)} if plan.grid else {}),
    }
