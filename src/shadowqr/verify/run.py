"""Render the carved mesh, photograph it, decode it: the verdict of the independent check.

The verdict passes when the photo under the design light decodes to the payload with at least
one decoder and (with the ambient check) the photo under ambient light alone decodes with
neither. Extra light conditions are reported but do not decide.
"""
from __future__ import annotations

import time
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Sequence

import numpy as np

from ..phone.camera import PhoneCamera
from ..phone.decode import decode_opencv, read_zxing
from .grade import grade_render
from .render import Renderer, RenderSettings
from .tilt import phone_renderer, tilt_info, tilt_radiance

__all__ = ["Verification", "run_verification", "verify", "image_files", "save_images"]


@dataclass
class Verification:
    """What :func:`run_verification` returns."""

    verdict: dict
    """The JSON-ready verdict (see :func:`verify`)."""
    images: dict = field(default_factory=dict)
    """name -> (H, W) array: ``radiance_*`` float64 linear renders, ``photo_*`` uint8 captures,
    ``ambient_difference`` float64 (carved - original, developed grey, only with an original)."""


def _tag(elevation_offset: float, azimuth_offset: float) -> str:
    return f"e{elevation_offset:+.1f}_a{azimuth_offset:+.1f}"


def _contrast(photo: np.ndarray, box: tuple[int, int, int, int], quiet_px: int) -> float:
    """The paper's symbol contrast phi on a photo: mean of the 10 % lightest minus the 10 %
    darkest pixels of the symbol area (quiet zone excluded), on a 0-1 scale."""
    r0, r1, c0, c1 = box
    area = photo[r0 + quiet_px:r1 - quiet_px, c0 + quiet_px:c1 - quiet_px].astype(np.float64)
    if area.size < 10:
        area = photo.astype(np.float64)
    values = np.sort(area.ravel()) / 255.0
    k = max(1, values.size // 10)
    return float(values[-k:].mean() - values[:k].mean())


def _read(photo: np.ndarray) -> tuple[dict, bool | None]:
    z = read_zxing(photo)
    decoded = {"zxing": None if z is None else z.text, "opencv": decode_opencv(photo)}
    return decoded, (None if z is None else z.mirrored)


def _names(decoded: dict, payload: str) -> list[str]:
    return [name for name, text in decoded.items() if text == payload]


def _fmt(decoded: dict) -> str:
    return ", ".join(f"{name}={text!r}" for name, text in decoded.items())


def run_verification(mesh, report: dict, *, seed: int = 0, spp: int | None = 64,
                     camera: PhoneCamera = PhoneCamera(),
                     elevation_offsets_deg: Sequence[float] = (0.0,),
                     azimuth_offsets_deg: Sequence[float] = (),
                     tilts_deg: Sequence[float] = (),
                     with_ambient_check: bool = True, original_mesh=None,
                     settings: RenderSettings | None = None,
                     side_tilts_deg: Sequence[float] = (),
                     ambient_scales: Sequence[float] = ()) -> Verification:
    """Render, photograph and decode the mesh under each light condition.

    Parameters
    ----------
    mesh : trimesh.Trimesh or (vertices, faces): the final (carved) mesh, mm
    report : dict with ``payload``, ``frame``, ``light``, ``qr`` (report.json contract)
    seed : seeds Mitsuba's sampler and the camera noise (results are deterministic for it)
    spp : samples per pixel per light pass (None = ``settings.spp``)
    camera : the phone model applied to every render
    elevation_offsets_deg : extra elevations to try, relative to the design light (0 is always
        included and is the one that decides)
    azimuth_offsets_deg : extra azimuths to try at the design elevation (e.g. 180 = light from
        the opposite side)
    tilts_deg : phone camera tilts off the normal to try under the design light, degrees,
        + toward the lamp (see :mod:`shadowqr.verify.tilt`); reported, they do not decide
    side_tilts_deg : the same across the light's plane (sideways); reported likewise
    ambient_scales : brighter (or darker) rooms to try under the design lamp, as multiples of
        the render's ambient light (the report's ``scan.room``); reported likewise
    with_ambient_check : also require that ambient light alone does not decode
    original_mesh : the uncarved mesh; if given, ``unobtrusiveness`` compares ambient photos
    settings : render settings (resolution, albedo, light levels, projection...)
    """
    t_start = time.perf_counter()
    settings = settings or RenderSettings()
    if spp is not None:
        settings = replace(settings, spp=int(spp))
    if "payload" not in report:
        raise ValueError("report lacks 'payload'")
    timings = {"setup": 0.0, "render": 0.0, "capture": 0.0, "decode": 0.0}
    shot = _shot(mesh, report, settings, camera, seed, timings)
    timings["setup"] += time.perf_counter() - t_start

    images: dict[str, np.ndarray] = {}
    with _timed(timings, "render"):
        ambient_radiance = shot.renderer.render_ambient(seed=seed)
    offsets = light_offsets(elevation_offsets_deg, azimuth_offsets_deg)
    conditions = [_lit_condition(shot, index, d_elev, d_azim, ambient_radiance, images)
                  for index, (d_elev, d_azim) in enumerate(offsets)]
    ambient = None
    if with_ambient_check:
        ambient = _ambient_condition(shot, len(offsets), ambient_radiance, images)
    tilts, rooms = _phone_and_room_conditions(shot, report, offsets, tilts_deg, side_tilts_deg,
                                              ambient_scales, ambient_radiance, images)
    images["radiance_ambient"] = ambient_radiance
    unobtrusiveness = None
    if original_mesh is not None:
        unobtrusiveness = _unobtrusiveness(shot, original_mesh, report, ambient_radiance,
                                           images)

    timings["total"] = time.perf_counter() - t_start
    verdict = _verdict(shot, report, settings, images, conditions, ambient,
                       {"tilts": tilts, "rooms": rooms}, unobtrusiveness)
    return Verification(verdict=verdict, images=images)


def _verdict(shot: _Shot, report: dict, settings: RenderSettings, images: dict, conditions,
             ambient, reported: dict, unobtrusiveness) -> dict:
    """The JSON verdict: the design light and ambient alone decide; ``reported`` (the phone's
    tilts, the rooms) and the rest are reported beside them."""
    design = conditions[0]
    ambient_ok = ambient is None or ambient["ok"]
    verdict = {
        "passed": bool(design["ok"] and ambient_ok),
        "reason": _reason(design, ambient, shot.payload, shot.renderer.view.elevation_deg),
        "payload": shot.payload,
        "conditions": conditions,
        "ambient": ambient,
        "window": _window(conditions),
        **reported,
        "grade": _grade(shot, report, images, design),
        "unobtrusiveness": unobtrusiveness,
        "render": _render_info(shot.renderer, settings),
        "timings_s": {k: round(v, 4) for k, v in shot.timings.items()},
    }
    if unobtrusiveness is None:
        del verdict["unobtrusiveness"]
    else:
        verdict["ambient_disparity_pbr"] = unobtrusiveness["ambient_disparity_pbr"]
        verdict["ambient_noise_floor"] = unobtrusiveness["noise_floor"]
    return verdict


@contextmanager
def _timed(timings: dict, key: str):
    """Add the seconds the block takes to ``timings[key]``."""
    t = time.perf_counter()
    yield
    timings[key] += time.perf_counter() - t


@dataclass(frozen=True)
class _Shot:
    """What every photo of one verification shares."""

    renderer: Renderer
    camera: PhoneCamera
    payload: str
    seed: int
    box: tuple[int, int, int, int]
    """Pixel box of the symbol with its quiet zone (see :meth:`Renderer.code_box_px`)."""
    quiet_px: int
    timings: dict


#: Seed offset of the original's second ambient render (the noise floor): apart from every
#: seed a verification's other renders use.
_NOISE_FLOOR_SEED = 100_003


def _shot(mesh, report: dict, settings: RenderSettings, camera: PhoneCamera, seed: int,
          timings: dict) -> _Shot:
    renderer = Renderer(mesh, report, settings)
    quiet_px = int(round(float(report["qr"].get("quiet_zone_modules", 4))
                         * settings.px_per_module))
    return _Shot(renderer=renderer, camera=camera, payload=str(report["payload"]), seed=seed,
                 box=renderer.code_box_px(), quiet_px=quiet_px, timings=timings)


def light_offsets(elevation_offsets_deg, azimuth_offsets_deg) -> list[tuple[float, float]]:
    """(elevation offset, azimuth offset) of each light condition; the design light first."""
    offsets = [(0.0, 0.0)]
    offsets += [(float(e), 0.0) for e in elevation_offsets_deg if float(e) != 0.0]
    offsets += [(0.0, float(a)) for a in azimuth_offsets_deg if float(a) % 360.0 != 0.0]
    return offsets


def _photograph(shot: _Shot, radiance: np.ndarray, index: int):
    """(photo, decoded, mirrored) of one capture; ``index`` seeds its noise."""
    with _timed(shot.timings, "capture"):
        photo = shot.camera.capture(radiance, np.random.default_rng([shot.seed, index]))
    with _timed(shot.timings, "decode"):
        decoded, mirrored = _read(photo)
    return photo, decoded, mirrored


def _lit_condition(shot: _Shot, index: int, d_elev: float, d_azim: float,
                   ambient_radiance: np.ndarray, images: dict) -> dict:
    """Render, photograph and decode under ambient + the offset directional light."""
    renderer = shot.renderer
    direction = renderer.light_direction(d_elev, d_azim)
    with _timed(shot.timings, "render"):
        radiance = ambient_radiance + renderer.render_directional(
            direction, seed=shot.seed + 1 + index)
    photo, decoded, mirrored = _photograph(shot, radiance, index)
    tag = _tag(d_elev, d_azim)
    images[f"radiance_lit_{tag}"] = radiance
    images[f"photo_lit_{tag}"] = photo
    return {
        "elevation_deg": renderer.view.elevation_deg + d_elev,
        "elevation_offset_deg": d_elev,
        "azimuth_offset_deg": d_azim,
        "direction": [float(x) for x in direction],
        "decoded": decoded,
        "decoded_by": _names(decoded, shot.payload),
        "ok": bool(_names(decoded, shot.payload)),
        "mirrored": mirrored,
        "contrast": _contrast(photo, shot.box, shot.quiet_px),
    }


def _window(conditions: list[dict]) -> dict:
    """Which elevation and azimuth offsets read, at a glance (the design light included)."""
    def read(key: str, other: str) -> list[float]:
        return sorted(c[key] for c in conditions if c["ok"] and c[other] == 0.0)

    return {"elevation_offsets_read": read("elevation_offset_deg", "azimuth_offset_deg"),
            "azimuth_offsets_read": read("azimuth_offset_deg", "elevation_offset_deg"),
            "all_read": all(c["ok"] for c in conditions)}


def _phone_and_room_conditions(shot: _Shot, report: dict, offsets, tilts_deg, side_tilts_deg,
                               ambient_scales, ambient_radiance, images: dict):
    """(tilted phone views, room photos): the tilts in the light's plane and across it, then
    each room at each elevation offset; photo seeds follow the light conditions' and the
    ambient photo's."""
    first = len(offsets) + 1
    views = [(float(t), False) for t in tilts_deg] + [(float(t), True) for t in side_tilts_deg]
    tilts = [_tilt_condition(shot, report, tilt, i, first + i, images, across)
             for i, (tilt, across) in enumerate(views)]
    plain = [d_elev for d_elev, d_azim in offsets if d_azim == 0.0]
    rooms = [_room_condition(shot, float(scale), d_elev, ambient_radiance, images,
                             first + len(views) + i * len(plain) + j)
             for i, scale in enumerate(ambient_scales) for j, d_elev in enumerate(plain)]
    return tilts, rooms


def _room_condition(shot: _Shot, scale: float, d_elev: float, ambient_radiance: np.ndarray,
                    images: dict, index: int) -> dict:
    """The lamp ``d_elev`` off the design elevation in a room ``scale`` times as bright: the
    ambient render is linear in the sky's radiance, so it is scaled, not rendered again."""
    tag = _tag(d_elev, 0.0)
    radiance = images[f"radiance_lit_{tag}"] + (scale - 1.0) * ambient_radiance
    photo, decoded, mirrored = _photograph(shot, radiance, index)
    images[f"photo_room_x{scale:g}_{tag}"] = photo
    names = _names(decoded, shot.payload)
    return {"ambient_scale": scale, "elevation_offset_deg": d_elev, "decoded": decoded, "decoded_by": names, "ok": bool(names),
            "mirrored": mirrored, "contrast": _contrast(photo, shot.box, shot.quiet_px)}


def _tilt_condition(shot: _Shot, report: dict, tilt: float, i: int, index: int,
                    images: dict, across: bool = False) -> dict:
    """The design light photographed by the phone tilted ``tilt`` degrees (+ toward the lamp;
    ``across``: sideways); ``index`` seeds the photo's noise, ``i`` the renders (see
    :mod:`shadowqr.verify.tilt`)."""
    tilted = phone_renderer(shot.renderer, report, tilt, across)
    with _timed(shot.timings, "render"):
        radiance = tilt_radiance(tilted, shot.seed, i)
    photo, decoded, mirrored = _photograph(shot, radiance, index)
    name = f"tilt{tilt:+g}" + ("_across" if across else "")
    images[f"radiance_{name}"] = radiance
    images[f"photo_{name}"] = photo
    names = _names(decoded, shot.payload)
    return {**tilt_info(tilted, across), "decoded": decoded, "decoded_by": names, "ok": bool(names),
            "mirrored": mirrored}


def _grade(shot: _Shot, report: dict, images: dict, design: dict) -> dict | None:
    """The design photo's print-quality grade (see :mod:`shadowqr.verify.grade`); None when
    the report lacks the symbol's version, ecc or mask."""
    tag = _tag(0.0, 0.0)
    grade = grade_render(images[f"photo_lit_{tag}"], images[f"radiance_lit_{tag}"], report,
                         shot.renderer, shot.camera, design["ok"])
    return None if grade is None else grade.as_dict()


def _ambient_condition(shot: _Shot, index: int, ambient_radiance: np.ndarray,
                       images: dict) -> dict:
    """The photo under ambient light alone: ``ok`` when no decoder reads it."""
    photo, decoded, _ = _photograph(shot, ambient_radiance, index)
    images["photo_ambient"] = photo
    return {"decoded": decoded, "ok": all(text is None for text in decoded.values()),
            "contrast": _contrast(photo, shot.box, shot.quiet_px)}


def _unobtrusiveness(shot: _Shot, original_mesh, report: dict, ambient_radiance: np.ndarray,
                     images: dict) -> dict:
    """How much the carved surface differs from the original under ambient light alone, over
    the code box (symbol + quiet zone), in developed grey 0-1; ``noise_floor`` is the same RMS
    between two renders of the original with different seeds: what no change measures."""
    camera = shot.camera
    renderer = Renderer(original_mesh, report, shot.renderer.settings)
    with _timed(shot.timings, "render"):
        original = renderer.render_ambient(seed=shot.seed)
        again = renderer.render_ambient(seed=shot.seed + _NOISE_FLOOR_SEED)
    # One fixed exposure, the one the camera picks for the original: both photos are then
    # comparable pixel by pixel (same seed, so identical surfaces give identical noise).
    exposure = camera.auto_exposure(original)
    r0, r1, c0, c1 = shot.box
    developed = camera.develop(original, exposure)[r0:r1, c0:c1]
    difference = camera.develop(ambient_radiance, exposure)[r0:r1, c0:c1] - developed
    noise = camera.develop(again, exposure)[r0:r1, c0:c1] - developed
    images["radiance_original_ambient"] = original
    images["ambient_difference"] = difference
    rms = float(np.sqrt(np.mean(difference ** 2)))
    return {"rms": rms,
            "p99": float(np.percentile(np.abs(difference), 99)),
            "mean": float(np.mean(difference)),
            "exposure": float(exposure),
            "ambient_disparity_pbr": rms,
            "noise_floor": float(np.sqrt(np.mean(noise ** 2)))}


def _reason(design: dict, ambient: dict | None, payload: str, elevation_deg: float) -> str:
    """The verdict's one-line explanation."""
    elevation = f"elevation {elevation_deg:.1f}°"
    if not design["ok"]:
        wrong = {n: x for n, x in design["decoded"].items() if x is not None and x != payload}
        if wrong:
            reason = (f"decoders read the wrong text under the design light ({elevation}): "
                      f"{_fmt(design['decoded'])}, expected {payload!r}")
        else:
            reason = (f"no decoder read the code under the design light ({elevation}): "
                      f"{_fmt(design['decoded'])}; photo contrast {design['contrast']:.2f}")
    elif not (ambient is None or ambient["ok"]):
        readers = [n for n, x in ambient["decoded"].items() if x is not None]
        reason = (f"the code is readable under ambient light alone ({' and '.join(readers)} read "
                  f"it): it is not unobtrusive; ambient photo contrast {ambient['contrast']:.2f}")
    else:
        reason = (f"decoded under the design light ({elevation}) by "
                  f"{' and '.join(_names(design['decoded'], payload))}"
                  + ("; unreadable under ambient light alone" if ambient is not None else ""))
    if design["mirrored"]:
        reason += "; warning: the code reads mirrored"
    return reason


def _render_info(renderer: Renderer, settings: RenderSettings) -> dict:
    return {"variant": renderer.variant, "spp": settings.spp,
            "max_depth": settings.max_depth, "resolution_px": renderer.resolution_px,
            "px_per_module": settings.px_per_module, "projection": settings.projection,
            "tilt_deg": settings.tilt_deg, "faces": renderer.face_count,
            "material": dict(renderer.material)}


def verify(mesh, report: dict, *, seed: int = 0, spp: int | None = 64,
           camera: PhoneCamera = PhoneCamera(),
           elevation_offsets_deg: Sequence[float] = (0.0,),
           azimuth_offsets_deg: Sequence[float] = (),
           tilts_deg: Sequence[float] = (),
           with_ambient_check: bool = True, original_mesh=None,
           settings: RenderSettings | None = None,
           side_tilts_deg: Sequence[float] = (),
           ambient_scales: Sequence[float] = ()) -> dict:
    """The verdict dict of :func:`run_verification`:

    ``{"passed", "reason", "payload", "conditions": [{"elevation_deg", "elevation_offset_deg",
    "azimuth_offset_deg", "direction", "decoded": {"zxing", "opencv"}, "decoded_by", "ok",
    "mirrored", "contrast"}], "ambient": {"decoded", "ok", "contrast"} | None, "window":
    {"elevation_offsets_read", "azimuth_offsets_read", "all_read"}, "tilts": [{"tilt_deg",
    "side", "across", "distance_mm", "px_per_module", "resolution_px", "decoded", "decoded_by", "ok",
    "mirrored"}], "rooms": [{"ambient_scale", "elevation_offset_deg", "decoded",
    "decoded_by", "ok", "mirrored", "contrast"}] (each room at each elevation offset), "grade": {"overall", "standard", "weakest", "aperture_modules",
    "parameters"} | None (the design photo's print-quality grade, see
    :mod:`shadowqr.verify.grade`), "unobtrusiveness": {"rms", "p99", "mean", "exposure",
    "ambient_disparity_pbr", "noise_floor"}, "ambient_disparity_pbr", "ambient_noise_floor" (these
    three only with ``original_mesh``), "render": {...}, "timings_s"}``.

    ``ambient_disparity_pbr`` is the RMS grey difference (0-1) between the carved and the
    original mesh under ambient light alone over the code box; ``noise_floor`` the same between
    two renders of the original with different seeds (what an invisible carving measures).
    """
    return run_verification(mesh, report, seed=seed, spp=spp, camera=camera,
                            elevation_offsets_deg=elevation_offsets_deg,
                            azimuth_offsets_deg=azimuth_offsets_deg, tilts_deg=tilts_deg,
                            with_ambient_check=with_ambient_check,
                            original_mesh=original_mesh, settings=settings,
                            side_tilts_deg=side_tilts_deg,
                            ambient_scales=ambient_scales).verdict


def _to_png_array(name: str, image: np.ndarray) -> np.ndarray:
    a = np.asarray(image)
    if a.dtype == np.uint8:
        return a
    a = np.nan_to_num(a.astype(np.float64))
    if name == "ambient_difference":
        # Signed difference: mid-grey = no change, +-0.25 grey levels span the range.
        return np.round(np.clip(0.5 + 2.0 * a, 0.0, 1.0) * 255.0).astype(np.uint8)
    top = float(np.percentile(a, 99.5)) if a.size else 0.0
    scaled = np.clip(a / top, 0.0, 1.0) if top > 0 else np.zeros_like(a)
    return np.round(np.power(scaled, 1.0 / 2.2) * 255.0).astype(np.uint8)


def image_files(images: dict, prefix: str = "") -> dict[str, bytes]:
    """``{"<prefix><name>.png": PNG bytes}`` for each image.

    uint8 photos are written as they are; float radiance renders are previewed with their
    99.5th percentile as white and a 1/2.2 gamma; ``ambient_difference`` as mid-grey +- change.
    """
    import io

    from PIL import Image

    out = {}
    for name, image in images.items():
        buffer = io.BytesIO()
        Image.fromarray(_to_png_array(name, image)).save(buffer, format="PNG")
        out[f"{prefix}{name}.png"] = buffer.getvalue()
    return out


def save_images(images: dict, directory, prefix: str = "") -> list[Path]:
    """Write :func:`image_files` into ``directory`` (all or nothing); returns the paths."""
    from ..io.outputs import write_files

    folder = Path(directory)
    files = {folder / name: data for name, data in image_files(images, prefix).items()}
    write_files(files, overwrite=True, creates=[folder])
    return list(files)
