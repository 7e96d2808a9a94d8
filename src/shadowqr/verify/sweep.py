"""Decoding success rates over many noisy trials, one scene parameter varied at a time.

The paper measures robustness by scanning each printed code 50 times while changing one thing:
the light (Figure 18 d), the room's ambient light (18 b) and the scanning angle (18 c). Here the
same curves come from the independent verifier's path tracer (:mod:`shadowqr.verify.render`), phone
model (:mod:`shadowqr.verify.camera`) and decoders (:mod:`shadowqr.verify.decode`):

``elevation``
    light elevation from ``design - 6°`` to ``design + 6°`` in 1° steps (design azimuth);
``azimuth``
    light azimuth from ``design - 20°`` to ``design + 20°`` in 5° steps (design elevation);
``ambient``
    the ambient level from 0.25x to 8x the report's (a dim room to a bright one) with the design
    directional light, plus ambient light alone (``ambient_only``: the code should NOT decode);
``tilt``
    a perspective phone tilted by 0°-40° about the code's horizontal axis.

Speed: path tracing every trial would cost minutes per point. Light is linear, so each light
condition is rendered once (at a good ``spp``) and the trials differ only in the camera: every
trial captures the same radiance with its own sensor noise (seeded by ``seed``, condition and
trial) and is decoded by zxing-cpp and OpenCV. The ambient curve needs no extra renders at all
(``k * ambient + directional``). Decoding, the other half of the cost, can run in worker
processes while Mitsuba renders the next condition (``workers``).

The reference curve (``reference_2d``) is the original 2D code: a perfect black (0) / white
(the mesh's albedo) segno image of the payload with the report's version, ECC level and mask,
lit like the model and seen through the same camera geometry (orthographic or tilted
perspective) and the same phone model. On a flat print the light direction only rescales the
image uniformly, which auto-exposure cancels, so the light curves have no reference; the ambient
curve carries it for comparison (flat for the same reason, but computed, not assumed) and the
tilt curve, where perspective degrades both codes, is the paper's Figure 18 c comparison.

Example
-------
>>> result = sweep(carved_mesh, report, quick=True)                  # doctest: +SKIP
>>> result["decode_window"]["low_deg"], result["decode_window"]["high_deg"]   # doctest: +SKIP
(9.0, 15.0)
"""
from __future__ import annotations

import math
import time
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from dataclasses import asdict, dataclass, replace
from typing import Callable

import numpy as np

from .camera import PhoneCamera
from .decode import decode_opencv, decode_zxing
from .render import Renderer, RenderSettings, frame_from_report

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
    ``-normal``; or a pinhole at ``distance_mm`` rotated by ``tilt_deg`` about ``u``, field of
    view across ``u``), each pixel the mean of ``supersample``^2 rays (a box filter, as Mitsuba's
    film uses).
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
        distance = (settings.distance_mm if settings.distance_mm is not None
                    else 4.0 * renderer.view_side_mm)
        tilt = math.radians(settings.tilt_deg)
        # In frame coordinates (u, v, n): the eye rotated about u toward +v, looking at the origin.
        eye = distance * np.array([0.0, math.sin(tilt), math.cos(tilt)])
        forward = -eye / distance
        down = np.array([0.0, math.cos(tilt), -math.sin(tilt)])
        right = np.array([1.0, 0.0, 0.0])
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
    reflectance = np.where(black, 0.0, float(settings.albedo))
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
          settings: RenderSettings | None = None, workers: int = 1) -> dict:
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

    Returns
    -------
    dict (JSON-ready): ``curves`` -> ``elevation`` / ``azimuth`` / ``ambient`` / ``tilt``, each
    ``{"x", "unit", "label", "rates": {"zxing", "opencv", "any"}: [per x], ...}``, ``tilt`` and
    ``ambient`` with ``reference_2d`` rates too; ``ambient_only`` rates; ``decode_window`` (see
    :func:`decode_window`); the design light, plan, camera and ``timings_s``.
    """
    t_start = time.perf_counter()
    plan = plan or (QUICK_PLAN if quick else DEFAULT_PLAN)
    trials = int(trials)
    if quick and plan is QUICK_PLAN:
        trials = min(trials, QUICK_PLAN.trials)
    if trials < 1:
        raise ValueError(f"trials must be >= 1, got {trials}")
    workers = max(1, int(workers))
    settings = replace(settings or RenderSettings(), spp=int(plan.spp),
                       projection="orthographic", tilt_deg=0.0)
    payload = str(report["payload"])
    view = frame_from_report(report)
    reference_code(report)  # fail early on a report segno cannot reproduce
    sharp = replace(camera, blur_sigma_px=0.0)
    design_elevation = view.elevation_deg
    design_azimuth = view.azimuth_deg

    elevation_offsets = [float(e) for e in plan.elevation_offsets_deg
                         if 0.5 <= design_elevation + float(e) <= 89.5]
    if 0.0 not in elevation_offsets:
        elevation_offsets.append(0.0)
    elevation_offsets.sort()
    azimuth_offsets = sorted({float(a) for a in plan.azimuth_offsets_deg} | {0.0})
    n_renders = 1 + len(elevation_offsets) + (len(azimuth_offsets) - 1) + 2 * len(plan.tilts_deg)
    n_points = (len(elevation_offsets) + len(azimuth_offsets) - 1 + len(plan.ambient_scales) + 1
                + 2 * len(plan.tilts_deg) + len(plan.ambient_scales))
    total_steps = n_renders + n_points
    done_steps = 0
    timings = {"render": 0.0, "decode": 0.0, "decode_wait": 0.0}

    def step(what: str) -> None:
        nonlocal done_steps
        done_steps += 1
        if progress is not None:
            progress(what, done_steps, total_steps)

    pending: dict[str, Future] = {}
    condition_ids: dict[str, int] = {}

    def submit(key: str, radiance: np.ndarray, pool: Executor) -> None:
        """Queue the trials of one light condition (a radiance image)."""
        condition_ids[key] = len(condition_ids)
        exposure = (camera.exposure if camera.exposure is not None
                    else camera.auto_exposure(radiance))
        future = pool.submit(_decode_trials, camera.optics(radiance), float(exposure), sharp,
                             payload, seed, condition_ids[key], trials)
        pending[key] = future

    def rendered(what: str, work: Callable[[], np.ndarray]) -> np.ndarray:
        t = time.perf_counter()
        image = work()
        timings["render"] += time.perf_counter() - t
        step(f"rendered {what}")
        return image

    pool = _executor(workers)
    try:
        renderer = Renderer(mesh, report, settings)
        ambient = rendered("ambient light", lambda: renderer.render_ambient(seed=seed))
        directional = {}
        for index, d_elev in enumerate(elevation_offsets):
            directional[("e", d_elev)] = rendered(
                f"light elevation {design_elevation + d_elev:.1f}°",
                lambda d=d_elev, i=index: renderer.render_directional(
                    elevation_offset_deg=d, seed=seed + 1 + i))
            submit(f"elevation:{d_elev}", ambient + directional[("e", d_elev)], pool)
            if d_elev == 0.0:
                design = directional[("e", 0.0)]
                for scale in plan.ambient_scales:
                    submit(f"ambient:{scale}", scale * ambient + design, pool)
                submit("ambient_only", ambient, pool)
        for index, d_azim in enumerate(azimuth_offsets):
            if d_azim == 0.0:
                continue
            directional[("a", d_azim)] = rendered(
                f"light azimuth {d_azim:+.0f}°",
                lambda d=d_azim, i=index: renderer.render_directional(
                    azimuth_offset_deg=d, seed=seed + 101 + i))
            submit(f"azimuth:{d_azim}", ambient + directional[("a", d_azim)], pool)

        # 2D reference lighting: a flat Lambertian print, L = rho * (k * L_a + E_d sin(theta) / pi).
        flat_light = (settings.directional_irradiance
                      * math.sin(math.radians(design_elevation)) / math.pi)
        for index, tilt in enumerate(plan.tilts_deg):
            tilted = Renderer(mesh, report, replace(settings, projection="perspective",
                                                    tilt_deg=float(tilt)))
            lit = (rendered(f"ambient light, camera tilt {tilt:.0f}°",
                            lambda r=tilted, i=index: r.render_ambient(seed=seed + 201 + i))
                   + rendered(f"design light, camera tilt {tilt:.0f}°",
                              lambda r=tilted, i=index: r.render_directional(
                                  seed=seed + 301 + i)))
            submit(f"tilt:{tilt}", lit, pool)
            paper = reference_reflectance(report, tilted)
            submit(f"tilt2d:{tilt}", paper * (settings.ambient_radiance + flat_light), pool)
        paper = reference_reflectance(report, renderer)
        for scale in plan.ambient_scales:
            submit(f"ambient2d:{scale}", paper * (scale * settings.ambient_radiance + flat_light),
                   pool)

        results = {}
        t = time.perf_counter()
        for key, future in pending.items():
            results[key], seconds = future.result()
            timings["decode"] += seconds
            step(f"decoded {key}")
        timings["decode_wait"] += time.perf_counter() - t
    finally:
        pool.shutdown(wait=True, cancel_futures=True)

    def curve(prefix: str, xs) -> dict:
        per = [_rates(results[f"{prefix}:{x}"]) for x in xs]
        return {name: [p[name] for p in per] for name in (*DECODERS, "any")}

    elevation_rates = curve("elevation", elevation_offsets)
    azimuth_rates = {name: [] for name in (*DECODERS, "any")}
    for d_azim in azimuth_offsets:
        rates = _rates(results["elevation:0.0" if d_azim == 0.0 else f"azimuth:{d_azim}"])
        for name in azimuth_rates:
            azimuth_rates[name].append(rates[name])
    elevations = [design_elevation + e for e in elevation_offsets]
    # Irradiance on an unoccluded flat part: pi * L_a from the sky, E_d sin(theta) from the light.
    flat_ambient = math.pi * settings.ambient_radiance
    flat_direct = settings.directional_irradiance * math.sin(math.radians(design_elevation))
    curves = {
        "elevation": {"label": "light elevation", "unit": "deg", "x": elevations,
                      "offset_deg": elevation_offsets, "rates": elevation_rates},
        "azimuth": {"label": "light azimuth offset from design", "unit": "deg",
                    "x": azimuth_offsets,
                    "azimuth_deg": [design_azimuth + a for a in azimuth_offsets],
                    "rates": azimuth_rates},
        "ambient": {"label": "ambient light level (x design)", "unit": "x",
                    "x": [float(s) for s in plan.ambient_scales],
                    "ambient_to_directional": [s * flat_ambient / flat_direct
                                               for s in plan.ambient_scales],
                    "rates": curve("ambient", plan.ambient_scales),
                    "reference_2d": curve("ambient2d", plan.ambient_scales)},
        "tilt": {"label": "scanning tilt", "unit": "deg", "x": [float(t) for t in plan.tilts_deg],
                 "rates": curve("tilt", plan.tilts_deg),
                 "reference_2d": curve("tilt2d", plan.tilts_deg)},
    }
    timings["total"] = time.perf_counter() - t_start
    return {
        "payload": payload,
        "qr": {k: report["qr"][k] for k in ("version", "ecc", "mask", "modules",
                                            "module_size_mm") if k in report["qr"]},
        "design": {"elevation_deg": design_elevation, "azimuth_deg": design_azimuth,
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
                   "renders": n_renders},
        "curves": curves,
        "ambient_only": {"rates": _rates(results["ambient_only"]),
                         "note": "ambient light alone; an unobtrusive code decodes rarely"},
        "decode_window": decode_window(elevations, elevation_rates["any"], design_elevation),
        "timings_s": {k: round(v, 3) for k, v in timings.items()},
        "workers": int(workers),
    }
