"""``shadowqr verify``: path-trace the carved mesh, photograph it, decode it.

Exit code 0 = passed, 1 = the verification ran and failed (the reason is printed), 2 = a user
error (nothing is written). The check itself is :mod:`shadowqr.verify`.
"""
from __future__ import annotations

import argparse
import math
import re
from contextlib import contextmanager
from pathlib import Path

from ..errors import OptionError
from ..io.meshes import load_mesh
from ..io.outputs import check_folder, check_outputs, folder_of
from ..verify.report_file import load_report
from ..verify.result import DEFAULT_SPP, verify_with_progress, write_verdict
from .progress import interactive

HELP = ("check that a carved mesh scans: path-trace it under the report's light, photograph it "
        "with a phone model and decode it with zxing-cpp and OpenCV")

#: Light elevations tried besides the design one, in degrees (the paper's +-2.5 degree window).
DEFAULT_ELEVATION_OFFSETS = "-2.5,0,2.5"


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
        verification = verify_with_progress(mesh, report, seed=args.seed, spp=args.spp,
                                            elevation_offsets_deg=offsets,
                                            original_mesh=original, progress=progress)
    extra = {"mesh": str(mesh_path), "report": str(args.report),
             "original": None if args.original is None else str(args.original),
             "seed": int(args.seed), "elevation_offsets_deg": list(offsets)}
    path = write_verdict(verification, folder, extra, overwrite=args.overwrite, inputs=inputs)
    print(f"verify: {summary(verification.verdict)} [{path}]")
    return 0 if verification.verdict["passed"] else 1
