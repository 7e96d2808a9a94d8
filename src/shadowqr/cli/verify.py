"""``shadowqr verify``: will it scan? Path-trace the final mesh, photograph it, decode it.

The check is independent of the pipeline's own light simulation (see :mod:`shadowqr.verify.run`):
Mitsuba renders the triangle mesh under the report's light (and at elevation offsets), a phone
model takes the photo, zxing-cpp and OpenCV read it. Exit code 0 = passed, 1 = the verification
ran and failed (the reason is printed), 2 = a user error (nothing is written).

``verify_result(result, seed)`` is the same check for an in-memory ``EmbedResult`` (for
``shadowqr embed --verify``).
"""
from __future__ import annotations

import argparse
import json
import math
import re
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

from ..verify.camera import PhoneCamera
from ..errors import InputError, OptionError
from ..io.meshes import load_mesh
from ..io.outputs import check_folder, check_outputs, folder_of, write_files
from .progress import interactive

HELP = ("check that a carved mesh scans: path-trace it under the report's light, photograph it "
        "with a phone model and decode it with zxing-cpp and OpenCV")

#: Light elevations tried besides the design one, in degrees (the paper's +-2.5 degree window).
DEFAULT_ELEVATION_OFFSETS = "-2.5,0,2.5"
DEFAULT_SPP = 64

#: Report keys the verifier reads: section -> keys (values checked to be 3-vectors where named).
_NEEDED = {"frame": ("origin", "normal", "u", "v"), "light": ("direction",),
           "qr": ("modules", "module_size_mm")}
_VECTORS = {"frame.origin", "frame.normal", "frame.u", "frame.v", "light.direction"}


def add_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("mesh", help="the carved mesh (STL, OBJ, PLY, OFF, 3MF)")
    parser.add_argument("--report", required=True, metavar="FILE",
                        help="the report.json shadowqr embed wrote for this mesh")
    parser.add_argument("--out", default=None, metavar="DIR",
                        help="folder for verdict.json and the rendered images "
                             "(default: next to MESH, <mesh name>.verify/)")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace an earlier verdict.json and images in that folder")
    parser.add_argument("--seed", type=int, default=0,
                        help="seed of the renderer and the camera noise (default 0)")
    parser.add_argument("--spp", type=int, default=DEFAULT_SPP, metavar="N",
                        help=f"samples per pixel per light pass (default {DEFAULT_SPP})")
    parser.add_argument("--original", default=None, metavar="MESH",
                        help="the uncarved mesh: also measure how visible the code is under "
                             "ambient light (RMS and 99th-percentile grey difference)")
    parser.add_argument("--elevation-offsets", default=DEFAULT_ELEVATION_OFFSETS,
                        metavar="DEG,DEG,...",
                        help="light elevations to try relative to the design one (default "
                             f"{DEFAULT_ELEVATION_OFFSETS}; only the design light decides)")
    accept_negative_lists(parser)


def accept_negative_lists(parser: argparse.ArgumentParser) -> None:
    """Let an option value such as ``-2.5,0,2.5`` follow its option: argparse takes anything
    starting with '-' for an option unless it looks like a negative number. The parser has no
    option that looks like a number, so widening the pattern to number lists is safe; with an
    argparse lacking the attribute, ``--elevation-offsets=-2.5,0,2.5`` still works."""
    if hasattr(parser, "_negative_number_matcher"):
        parser._negative_number_matcher = re.compile(
            r"^-\d+$|^-\d*\.\d+$|^-?\d*\.?\d+(,-?\d*\.?\d+)+$")


# -- shared by verify and sweep -------------------------------------------------------------


def parse_offsets(text: str, option: str = "--elevation-offsets") -> tuple[float, ...]:
    """'-2.5,0,2.5' -> (-2.5, 0.0, 2.5); 0 is always included."""
    try:
        values = [float(part) for part in text.replace(" ", "").split(",") if part]
    except ValueError:
        values = None
    if not values or not all(math.isfinite(v) and abs(v) < 80.0 for v in values):
        raise OptionError(f"{option} must be comma-separated degrees within +-80, got {text!r}")
    return tuple(sorted(set(values) | {0.0}))


def load_report(path, *, sweep: bool = False) -> dict:
    """Read a report.json and check the keys the verifier (``sweep``: and the 2D reference
    code) needs; raises InputError naming the first problem."""
    from ..verify.render import frame_from_report

    path = Path(path)
    if not path.exists():
        raise InputError(f"report not found: {path}; give the report.json shadowqr embed wrote")
    if not path.is_file():
        raise InputError(f"report is not a file: {path}")
    try:
        report = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise InputError(f"cannot read report {path}: {exc.strerror}") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"report {path} is not valid JSON ({exc}); give the report.json "
                         "shadowqr embed wrote") from None
    if not isinstance(report, dict):
        raise InputError(f"report {path} is not a JSON object; give the report.json "
                         "shadowqr embed wrote")
    needed = {k: list(v) for k, v in _NEEDED.items()}
    if sweep:
        needed["qr"] += ["version", "ecc", "mask"]
    hint = "(write it with shadowqr embed, or add the key)"
    if not isinstance(report.get("payload"), str) or not report["payload"]:
        raise InputError(f"report {path} lacks 'payload' (the encoded text) {hint}")
    for section, keys in needed.items():
        block = report.get(section)
        if not isinstance(block, dict):
            raise InputError(f"report {path} lacks '{section}' {hint}")
        for key in keys:
            name = f"{section}.{key}"
            if block.get(key) is None:
                raise InputError(f"report {path} lacks '{name}' {hint}")
            value = block[key]
            if name in _VECTORS and not (isinstance(value, list) and len(value) == 3 and all(
                    isinstance(x, (int, float)) and math.isfinite(x) for x in value)):
                raise InputError(f"report {path}: '{name}' must be three numbers, got {value!r}")
    try:
        frame_from_report(report)
    except (TypeError, ValueError) as exc:
        raise InputError(f"report {path}: {exc}") from None
    return report


def output_folder(out, mesh_path: Path, suffix: str) -> Path:
    """``out``, or ``<mesh folder>/<mesh name><suffix>`` (the whole name: part.stl and
    part.3mf keep their own); checked (not created) here."""
    folder = Path(out) if out else mesh_path.parent / f"{mesh_path.name}{suffix}"
    if folder.exists() and not folder.is_dir():
        raise OptionError(f"output {folder} exists and is not a folder; choose another --out")
    check_folder(folder_of(folder))
    return folder


@contextmanager
def step_bar(title: str):
    """Yields ``update(what, done, total)``; a rich progress bar on a terminal, else nothing."""
    if not interactive():
        yield lambda what, done, total: None
        return
    from rich.console import Console
    from rich.progress import (BarColumn, MofNCompleteColumn, Progress, SpinnerColumn,
                               TextColumn, TimeElapsedColumn)

    with Progress(SpinnerColumn(), TextColumn("{task.description}"), BarColumn(),
                  MofNCompleteColumn(), TimeElapsedColumn(), console=Console(stderr=True),
                  transient=True) as bar:
        task = bar.add_task(title, total=None)
        yield lambda what, done, total: bar.update(task, completed=done, total=total,
                                                   description=f"{title}: {what}")


# -- the check ------------------------------------------------------------------------------


@dataclass(frozen=True)
class _TickingCamera(PhoneCamera):
    """The default phone, reporting each photo: :func:`shadowqr.verify.run.run_verification`
    takes one photo right after each render, so the photos count the renders."""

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


def _run(mesh, report: dict, *, seed: int, spp: int, elevation_offsets_deg: Sequence[float],
         original_mesh=None, progress: Callable[[str, int, int], None] | None = None):
    from ..verify.run import run_verification

    offsets = sorted({float(e) for e in elevation_offsets_deg} | {0.0})
    # One photo per light condition, one of ambient light, and the original's render.
    total = len(offsets) + 1 + (1 if original_mesh is not None else 0)
    state = {"done": 0, "original": False}

    def tick(kind: str) -> None:
        if kind == "original":
            if state["original"]:
                return
            state["original"] = True
        state["done"] += 1
        if progress is not None:
            what = {"photo": "light conditions", "original": "original mesh"}[kind]
            progress(what, min(state["done"], total), total)

    camera = _TickingCamera(tick=tick)
    return run_verification(mesh, report, seed=seed, spp=spp, camera=camera,
                            elevation_offsets_deg=offsets, original_mesh=original_mesh)


def _write(verification, folder: Path, extra: dict, *, overwrite: bool = True,
           inputs=()) -> Path:
    """verdict.json and the rendered images, all or nothing."""
    from ..verify.run import image_files

    images = image_files(verification.images)
    verdict = {**verification.verdict, **extra, "images": list(images)}
    path = folder / "verdict.json"
    files = {folder / name: data for name, data in images.items()}
    files[path] = (json.dumps(verdict, indent=2) + "\n").encode()
    write_files(files, overwrite=overwrite, inputs=inputs, creates=[folder])
    return path


def verify_result(result, seed: int = 0, *, spp: int = DEFAULT_SPP,
                  elevation_offsets_deg: Sequence[float] = (-2.5, 0.0, 2.5),
                  original_mesh=None, out_dir=None,
                  progress: Callable[[str, int, int], None] | None = None) -> dict:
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

    Returns
    -------
    dict: ``{"passed", "reason", "payload", "conditions", "ambient", "render", "timings_s"}``
    (+ ``unobtrusiveness`` with an original), see :func:`shadowqr.verify.run.verify`.
    """
    folder = None
    if out_dir is not None:
        folder = Path(out_dir)
        if folder.exists() and not folder.is_dir():
            raise OptionError(f"output {folder} exists and is not a folder")
        check_folder(folder.parent if str(folder.parent) else Path("."))
    verification = _run(result.mesh, result.report, seed=seed, spp=spp,
                        elevation_offsets_deg=elevation_offsets_deg,
                        original_mesh=original_mesh, progress=progress)
    verdict = dict(verification.verdict)
    if folder is not None:
        verdict["verdict_path"] = str(_write(verification, folder, {"seed": int(seed)}))
    return verdict


def summary(verdict: dict) -> str:
    """One line: PASSED/FAILED, the reason, and the unobtrusiveness numbers if measured."""
    line = f"{'PASSED' if verdict['passed'] else 'FAILED'}: {verdict['reason']}"
    unobtrusive = verdict.get("unobtrusiveness")
    if unobtrusive:
        line += (f"; ambient difference to the original: RMS {unobtrusive['rms']:.3f}, "
                 f"p99 {unobtrusive['p99']:.3f} (grey 0-1)")
    return line


def run(args) -> int:
    from ..verify.render import require_mitsuba

    require_mitsuba()
    if args.spp < 1:
        raise OptionError(f"--spp must be at least 1, got {args.spp}")
    if args.seed < 0:
        raise OptionError(f"--seed must be 0 or more, got {args.seed}")
    offsets = parse_offsets(args.elevation_offsets)
    mesh_path = Path(args.mesh)
    report = load_report(args.report)
    mesh = load_mesh(mesh_path)
    original = load_mesh(args.original) if args.original else None
    folder = output_folder(args.out, mesh_path, ".verify")
    inputs = [mesh_path, Path(args.report)] + ([Path(args.original)] if args.original else [])
    check_outputs([folder / "verdict.json"], inputs=inputs, overwrite=args.overwrite,
                  creates=[folder])
    with step_bar("verifying") as progress:
        verification = _run(mesh, report, seed=args.seed, spp=args.spp,
                            elevation_offsets_deg=offsets, original_mesh=original,
                            progress=progress)
    extra = {"mesh": str(mesh_path), "report": str(args.report),
             "original": None if args.original is None else str(args.original),
             "seed": int(args.seed), "elevation_offsets_deg": list(offsets)}
    path = _write(verification, folder, extra, overwrite=args.overwrite, inputs=inputs)
    print(f"verify: {summary(verification.verdict)} [{path}]")
    return 0 if verification.verdict["passed"] else 1
