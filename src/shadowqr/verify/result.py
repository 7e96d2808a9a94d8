"""Verify a carved mesh with progress reports, and write the verdict with its images."""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

from ..errors import OptionError
from ..io.outputs import check_folder, write_files
from ..phone.camera import PhoneCamera
from .run import Verification, light_offsets, image_files, run_verification

__all__ = ["DEFAULT_SPP", "DEFAULT_ELEVATION_OFFSETS_DEG", "verify_result",
           "verify_with_progress", "write_verdict"]

#: Samples per pixel per light pass of ``shadowqr verify`` and ``embed --verify``.
DEFAULT_SPP = 64
#: Light elevations tried besides the design one (the paper's +-2.5 degree window).
DEFAULT_ELEVATION_OFFSETS_DEG = (-2.5, 0.0, 2.5)

Progress = Callable[[str, int, int], None]


@dataclass(frozen=True)
class _TickingCamera(PhoneCamera):
    """The default phone, reporting each photo: :func:`run_verification` takes one photo right
    after each render, so the photos count the renders."""

    tick: Callable[[str], None] | None = None

    def capture(self, radiance, rng=None, *, exposure=None):
        photo = super().capture(radiance, rng, exposure=exposure)
        if self.tick is not None:
            self.tick("photo")
        return photo

    def develop(self, radiance, exposure=None):
        if self.tick is not None:
            self.tick("original")
        return super().develop(radiance, exposure)


class _RenderCount:
    """Turns the camera's ticks into ``progress(what, done, total)``; the original mesh's two
    developed images count as one step."""

    def __init__(self, total: int, progress: Progress | None):
        self.total = total
        self.progress = progress
        self.done = 0
        self.original_seen = False

    def __call__(self, kind: str) -> None:
        if kind == "original":
            if self.original_seen:
                return
            self.original_seen = True
        self.done += 1
        if self.progress is not None:
            what = {"photo": "light conditions and tilts", "original": "original mesh"}[kind]
            self.progress(what, min(self.done, self.total), self.total)


def verify_with_progress(mesh, report: dict, *, seed: int, spp: int,
                         elevation_offsets_deg: Sequence[float], original_mesh=None,
                         progress: Progress | None = None,
                         azimuth_offsets_deg: Sequence[float] = (),
                         tilts_deg: Sequence[float] = (),
                         side_tilts_deg: Sequence[float] = (),
                         ambient_scales: Sequence[float] = ()) -> Verification:
    """:func:`run_verification` with the default phone, calling ``progress(what, done, total)``
    after each render (``total`` = light conditions + the ambient photo + the camera tilts +
    the original, whose two renders count as one)."""
    offsets = sorted({float(e) for e in elevation_offsets_deg} | {0.0})
    total = (len(light_offsets(offsets, azimuth_offsets_deg)) + 1 + len(tilts_deg)
             + len(side_tilts_deg) + len(ambient_scales) * len(offsets)
             + (1 if original_mesh is not None else 0))
    camera = _TickingCamera(tick=_RenderCount(total, progress))
    return run_verification(mesh, report, seed=seed, spp=spp, camera=camera,
                            elevation_offsets_deg=offsets,
                            azimuth_offsets_deg=azimuth_offsets_deg, tilts_deg=tilts_deg,
                            original_mesh=original_mesh, side_tilts_deg=side_tilts_deg,
                            ambient_scales=ambient_scales)


def write_verdict(verification: Verification, folder: Path, extra: dict, *,
                  overwrite: bool = True, inputs=()) -> Path:
    """Write ``verdict.json`` (the verdict, ``extra`` and the image names) and the rendered
    images into ``folder``, all or nothing; returns the verdict's path."""
    images = image_files(verification.images)
    verdict = {**verification.verdict, **extra, "images": list(images)}
    path = folder / "verdict.json"
    files = {folder / name: data for name, data in images.items()}
    files[path] = (json.dumps(verdict, indent=2) + "\n").encode()
    write_files(files, overwrite=overwrite, inputs=inputs, creates=[folder])
    return path


def verify_result(result, seed: int = 0, *, spp: int = DEFAULT_SPP,
                  elevation_offsets_deg: Sequence[float] = DEFAULT_ELEVATION_OFFSETS_DEG,
                  original_mesh=None, out_dir=None, progress: Progress | None = None,
                  azimuth_offsets_deg: Sequence[float] = (),
                  tilts_deg: Sequence[float] = (),
                  side_tilts_deg: Sequence[float] = (),
                  ambient_scales: Sequence[float] = ()) -> dict:
    """Verify an ``EmbedResult`` in memory: the verdict dict of ``shadowqr verify``.

    Parameters
    ----------
    result : shadowqr.datatypes.EmbedResult (``result.mesh`` carved, ``result.report``)
    seed : seeds the renderer and the camera noise
    spp : samples per pixel per light pass
    elevation_offsets_deg : extra light elevations tried (only 0, the design light, decides)
    original_mesh : the uncarved mesh (trimesh), to add the ``unobtrusiveness`` measure
    out_dir : if given, ``verdict.json`` and the rendered images are written there
    progress : ``progress(what, done, total)`` after each render
    azimuth_offsets_deg : light azimuths tried at the design elevation (none by default)
    tilts_deg : phone camera tilts tried under the design light, + toward the lamp (none by
        default; see :mod:`shadowqr.verify.tilt`)
    side_tilts_deg : the same across the light's plane, sideways (none by default)
    ambient_scales : rooms this many times the render's ambient light (none by default)

    Returns
    -------
    dict: ``{"passed", "reason", "payload", "conditions", "ambient", "render", "timings_s"}``
    (+ ``unobtrusiveness``, ``ambient_disparity_pbr`` and ``ambient_noise_floor`` with an
    original, + ``verdict_path`` with ``out_dir``), see :func:`shadowqr.verify.run.verify`.
    """
    folder = None
    if out_dir is not None:
        folder = Path(out_dir)
        if folder.exists() and not folder.is_dir():
            raise OptionError(f"output {folder} exists and is not a folder")
        check_folder(folder.parent if str(folder.parent) else Path("."))
    verification = verify_with_progress(result.mesh, result.report, seed=seed, spp=spp,
                                        elevation_offsets_deg=elevation_offsets_deg,
                                        original_mesh=original_mesh, progress=progress,
                                        azimuth_offsets_deg=azimuth_offsets_deg,
                                        tilts_deg=tilts_deg, side_tilts_deg=side_tilts_deg,
                                        ambient_scales=ambient_scales)
    verdict = dict(verification.verdict)
    if folder is not None:
        verdict["verdict_path"] = str(write_verdict(verification, folder, {"seed": int(seed)}))
    return verdict
