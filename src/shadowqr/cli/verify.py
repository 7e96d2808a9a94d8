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
from ..fabrication.printers import PRINTERS
from ..io.meshes import load_mesh
from ..io.outputs import check_folder, check_outputs, folder_of
from ..verify.report_file import load_report
from ..verify.slicer import SLICER_TIMEOUT_S
from ..verify.result import DEFAULT_SPP, verify_with_progress, write_verdict
from ..verify.tilt import DEFAULT_TILTS_DEG, report_rooms, report_tilts
from .progress import interactive

HELP = ("check that a carved mesh scans: path-trace it under the report's light, photograph it "
        "with a phone model and decode it with zxing-cpp and OpenCV")

#: Light elevations tried besides the design one, in degrees (the paper's +-2.5 degree window).
DEFAULT_ELEVATION_OFFSETS = "-2.5,0,2.5"
#: Light azimuth offset tried on each side when the report names no azimuth tolerance.
DEFAULT_AZIMUTH_TOLERANCE_DEG = 10.0
#: Phone camera tilts off the normal, in degrees, + toward the lamp (the paper's Figure 18 c).
DEFAULT_TILTS = ",".join(f"{tilt:g}" for tilt in DEFAULT_TILTS_DEG)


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
                             "ambient light (RMS and 99th-percentile grey difference, and the "
                             "RMS two renders of the original differ by: the noise floor)")
    parser.add_argument("--elevation-offsets", default=DEFAULT_ELEVATION_OFFSETS,
                        metavar="DEG,DEG,...",
                        help="light elevations to try relative to the design one (default "
                             f"{DEFAULT_ELEVATION_OFFSETS}; only the design light decides)")
    parser.add_argument("--azimuth-offsets", default=None, metavar="DEG,DEG,...",
                        help="light azimuths to try at the design elevation, relative to the "
                             "design one, counter-clockwise seen from outside (default -T,0,+T "
                             "with T the report's azimuth tolerance, else "
                             f"{DEFAULT_AZIMUTH_TOLERANCE_DEG:g}; 'none' = no azimuth offsets; "
                             "they do not decide)")
    parser.add_argument("--tilts", default=None, metavar="DEG,DEG,...",
                        help="phone camera tilts off the code's normal under the design light, "
                             "+ toward the lamp, - away from it, at the scan guide's distance "
                             "(default -T,0,+T with T the report's tilt tolerance, else "
                             f"{DEFAULT_TILTS}; 'none' = no tilted views; they do not decide)")
    parser.add_argument("--room-scales", default=None, metavar="X,X,...",
                        help="rooms this many times brighter than the render's ambient to "
                             "photograph under the design lamp (default: the brightest the "
                             "report's scan.room promises; 'none' = none; they do not decide)")
    parser.add_argument("--side-tilts", default=None, metavar="DEG,DEG,...",
                        help="phone tilts across the light's plane, sideways (default -T,+T "
                             "with T the report's tilt tolerance, else none; 'none' = none)")
    add_printed_args(parser)
    accept_negative_lists(parser)


def add_printed_args(parser: argparse.ArgumentParser) -> None:
    """--printed and the options of the check of the part as printed."""
    parser.add_argument("--printed", action="store_true",
                        help="also check the part as printed: slice the code's part of the mesh "
                             "with PrusaSlicer at the report's printer and orientation, rebuild "
                             "the surface from the G-code's lines and path-trace that "
                             "(verdict.json's 'printed'; exit 1 when it does not read)")
    parser.add_argument("--slicer-config", default=None, metavar="FILE.ini",
                        help="with --printed: slice with this config exported from PrusaSlicer "
                             "(File > Export > Export Config) instead of the report's printer")
    parser.add_argument("--printer", dest="printed_printer", default=None,
                        metavar="NAME", choices=sorted(PRINTERS),
                        help="with --printed: slice for this printer instead of the report's "
                             f"({', '.join(PRINTERS)})")
    parser.add_argument("--slicer-timeout", type=float, default=SLICER_TIMEOUT_S, metavar="S",
                        help=f"with --printed: give up slicing after S seconds (default "
                             f"{SLICER_TIMEOUT_S:g})")


def accept_negative_lists(parser: argparse.ArgumentParser) -> None:
    """Let an option value such as ``-2.5,0,2.5`` follow its option: argparse takes anything
    starting with '-' for an option unless it looks like a negative number. The parser has no
    option that looks like a number, so widening the pattern to number lists is safe; with an
    argparse lacking the attribute, ``--elevation-offsets=-2.5,0,2.5`` still works."""
    if hasattr(parser, "_negative_number_matcher"):
        parser._negative_number_matcher = re.compile(
            r"^-\d+$|^-\d*\.\d+$|^-?\d*\.?\d+(,-?\d*\.?\d+)+$")


# -- shared by verify and sweep -------------------------------------------------------------


def parse_offsets(text: str, option: str = "--elevation-offsets",
                  limit: float = 80.0) -> tuple[float, ...]:
    """'-2.5,0,2.5' -> (-2.5, 0.0, 2.5); 0 is always included; each value within +-limit."""
    try:
        values = [float(part) for part in text.replace(" ", "").split(",") if part]
    except ValueError:
        values = None
    if not values or not all(math.isfinite(v) and abs(v) <= limit for v in values):
        raise OptionError(f"{option} must be comma-separated degrees within +-{limit:g}, "
                          f"got {text!r}")
    return tuple(sorted(set(values) | {0.0}))


def _optional_offsets(text: str, option: str, limit: float) -> tuple[float, ...]:
    """:func:`parse_offsets`, or () for 'none'."""
    return () if text.strip().lower() == "none" else parse_offsets(text, option, limit)


def default_azimuth_offsets(report: dict) -> tuple[float, ...]:
    """(-T, 0, +T): T is the azimuth tolerance the report was carved for, else the default."""
    tolerance = (report.get("options") or {}).get("azimuth_tolerance_deg")
    if tolerance is None:
        tolerance = (report.get("light") or {}).get("azimuth_tolerance_deg")
    try:
        tolerance = abs(float(DEFAULT_AZIMUTH_TOLERANCE_DEG if tolerance is None else tolerance))
    except (TypeError, ValueError):
        tolerance = DEFAULT_AZIMUTH_TOLERANCE_DEG
    return tuple(sorted({-tolerance, 0.0, tolerance}))


def phone_tilts(report: dict, tilts: str | None, side_tilts: str | None):
    """(tilts in the light's plane, tilts across it): the given lists ('none' = none), else
    the report's (``verify.tilt.report_tilts``)."""
    default_in, default_across = report_tilts(report)
    in_plane = default_in if tilts is None else _optional_offsets(tilts, "--tilts", 80.0)
    across = default_across
    if side_tilts is not None:
        across = () if side_tilts.strip().lower() == "none" else tuple(
            t for t in parse_offsets(side_tilts, "--side-tilts", 80.0) if t != 0.0)
    return in_plane, across


def room_scales(report: dict, given: str | None) -> tuple[float, ...]:
    """``--room-scales``: the given multiples ('none' = none), else the report's room."""
    if given is None:
        return report_rooms(report)
    if given.strip().lower() == "none":
        return ()
    try:
        values = tuple(float(v) for v in given.replace(" ", "").split(","))
    except ValueError:
        values = ()
    if not values or not all(math.isfinite(v) and 0.0 < v <= 100.0 for v in values):
        raise OptionError(f"--room-scales must be comma-separated multiples of the ambient "
                          f"light, above 0 and at most 100, got {given!r}")
    return values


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
        line += (f"; ambient difference to the original: RMS {unobtrusive['rms']:.3f} (the "
                 f"render's noise floor {unobtrusive['noise_floor']:.3f}), "
                 f"p99 {unobtrusive['p99']:.3f} (grey 0-1)")
    return line


def _readers(entry: dict) -> str:
    return ", ".join(entry["decoded_by"]) or "no decoder"


def _degrees(values) -> str:
    return ", ".join(f"{v:+g}°" for v in values) or "none"


def condition_lines(verdict: dict) -> list[str]:
    """One line per light condition (elevation and azimuth offset, who read it), the light
    window at a glance, and one line for the phone tilts."""
    lines = []
    for i, c in enumerate(verdict["conditions"]):
        lines.append(f"light elevation {c['elevation_deg']:.1f}° "
                     f"({c['elevation_offset_deg']:+g}°), azimuth {c['azimuth_offset_deg']:+g}°"
                     f"{' (design, decides)' if i == 0 else ''}: {_readers(c)}")
    window = verdict["window"]
    lines.append(f"light window: elevation offsets read "
                 f"{_degrees(window['elevation_offsets_read'])}; azimuth offsets read "
                 f"{_degrees(window['azimuth_offsets_read'])}; "
                 + ("every condition reads" if window["all_read"] else "not every one reads"))
    views = verdict.get("tilts") or []
    for across, plane in ((False, "in the light's plane (+ toward the lamp)"),
                          (True, "sideways, across the light's plane")):
        tilts = [t for t in views if bool(t.get("across")) == across]
        if tilts:
            read = [t["tilt_deg"] for t in tilts if t["ok"]]
            unread = [t["tilt_deg"] for t in tilts if not t["ok"]]
            lines.append(f"phone at {tilts[0]['distance_mm']:.0f} mm tilted {plane}: reads at "
                         f"{_degrees(read)}" + (f"; not at {_degrees(unread)}" if unread else ""))
    rooms = verdict.get("rooms") or []
    for scale in sorted({r["ambient_scale"] for r in rooms}):
        at = [r for r in rooms if r["ambient_scale"] == scale]
        read = [r["elevation_offset_deg"] for r in at if r["ok"]]
        unread = [r["elevation_offset_deg"] for r in at if not r["ok"]]
        lines.append(f"room light {scale:g}x the render's ambient: lamp offsets read "
                     f"{_degrees(read)}" + (f"; not {_degrees(unread)}" if unread else ""))
    return lines


def grade_line(grade: dict | None) -> str:
    """One line: the design photo's overall print-quality grade and its weakest parameter."""
    if grade is None:
        return ("no print-quality grade: the report lacks the code's qr.version, qr.ecc or "
                "qr.mask")
    weakest = grade["weakest"]
    worst = grade["parameters"][weakest]
    return (f"print-quality grade {grade['overall']} of 4 at the design light (an emulation of "
            f"ISO/IEC TR 29158 on the simulated photo, not a certified grade); weakest: "
            f"{weakest.replace('_', ' ')} {worst['value']:.3g} (grade {worst['grade']})")


def run(args) -> int:
    from ..verify.render import require_mitsuba

    require_mitsuba()
    if args.spp < 1:
        raise OptionError(f"--spp must be at least 1, got {args.spp}")
    if args.seed < 0:
        raise OptionError(f"--seed must be 0 or more, got {args.seed}")
    offsets = parse_offsets(args.elevation_offsets)
    azimuths = (None if args.azimuth_offsets is None
                else _optional_offsets(args.azimuth_offsets, "--azimuth-offsets", 180.0))
    mesh_path = Path(args.mesh)
    report = load_report(args.report)
    if azimuths is None:
        azimuths = default_azimuth_offsets(report)
    tilts, side_tilts = phone_tilts(report, args.tilts, args.side_tilts)
    rooms = room_scales(report, args.room_scales)
    mesh = load_mesh(mesh_path)
    original = load_mesh(args.original) if args.original else None
    folder = output_folder(args.out, mesh_path, ".verify")
    inputs = [mesh_path, Path(args.report)] + ([Path(args.original)] if args.original else [])
    check_outputs([folder / "verdict.json"], inputs=inputs, overwrite=args.overwrite,
                  creates=[folder])
    if args.printed:
        check_printed_args(args)
    with step_bar("verifying") as progress:
        verification = verify_with_progress(mesh, report, seed=args.seed, spp=args.spp,
                                            elevation_offsets_deg=offsets,
                                            azimuth_offsets_deg=azimuths, tilts_deg=tilts,
                                            side_tilts_deg=side_tilts, ambient_scales=rooms,
                                            original_mesh=original, progress=progress)
    extra = {"mesh": str(mesh_path), "report": str(args.report),
             "original": None if args.original is None else str(args.original),
             "seed": int(args.seed), "elevation_offsets_deg": list(offsets),
             "azimuth_offsets_deg": list(azimuths), "tilts_deg": list(tilts),
             "side_tilts_deg": list(side_tilts), "room_scales": list(rooms)}
    if args.printed:
        verification = with_printed(verification, mesh, report, args)
    from ..verify.printed import decision
    choice = verification.verdict.setdefault("decision", decision(verification.verdict, report))
    path = write_verdict(verification, folder, extra, overwrite=args.overwrite, inputs=inputs)
    print(f"verify: {summary(verification.verdict)} [{path}]")
    print(f"verify: {grade_line(verification.verdict['grade'])}")
    for line in condition_lines(verification.verdict):
        print(f"verify: {line}")
    if args.printed:
        for line in printed_lines(verification.verdict["printed"]):
            print(f"verify: {line}")
    print(f"verify: {'PASSED' if choice['passed'] else 'FAILED'}, decided by {choice['by']}"
          + (" (a layered printer does not make the ideal mesh)"
             if choice["by"] == "the part as printed" else ""))
    return 0 if choice["passed"] else 1


def check_printed_args(args) -> None:
    """Fail before any rendering when --printed cannot run: no slicer, a bad config."""
    from ..verify.slicer import check_slicer_config, slicer_path

    slicer_path()
    if args.slicer_config is not None:
        check_slicer_config(args.slicer_config)
    if not args.slicer_timeout > 0:
        raise OptionError(f"--slicer-timeout must be above 0 s, got {args.slicer_timeout:g}")


def with_printed(verification, mesh, report: dict, args):
    """The verification with the check of the part as printed added (verdict 'printed',
    its photos as printed_*.png)."""
    from ..verify.printed import check_printed, decided
    from ..verify.run import Verification

    with step_bar("slicing and rendering the printed part") as progress:
        progress("slicing", 0, 1)
        printed = check_printed(mesh, report, seed=args.seed, spp=min(args.spp, 32),
                                printer=args.printed_printer,
                                slicer_config=args.slicer_config,
                                timeout_s=args.slicer_timeout)
    verdict = decided(verification.verdict, printed.verdict, report)
    return Verification(verdict=verdict, images={**verification.images, **printed.images})


def printed_lines(printed: dict) -> list[str]:
    """The printed check in a few lines: verdict, what was sliced, which offsets read."""
    g, p = printed["gcode"], printed["printer"]
    dev = printed["surface_deviation"]
    lines = [f"as printed: {'PASSED' if printed['passed'] else 'FAILED'}: {printed['reason']}",
             f"as printed: {p['name']} sliced by PrusaSlicer, G-code layers {g['layer_mm']:.3g} "
             f"mm, lines {g['width_mm']:.3g} mm; {printed['orientation']['words']}"]
    if printed["slicer"]["note"]:
        lines.append(f"as printed: {printed['slicer']['note']}")
    if dev.get("samples"):
        lines.append(f"as printed: the bead surface lies {dev['median_abs_mm']:.3f} mm (median; "
                     f"90 % within {dev['p90_abs_mm']:.3f} mm) from the ideal one")
    lines.append(f"as printed: light elevation offsets read "
                 f"{_degrees(printed['reads_at_offsets'])}; "
                 f"{printed['timings_s']['total']:.0f} s")
    return lines
