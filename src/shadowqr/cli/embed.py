"""``shadowqr embed``: carve a QR code into a mesh file."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..config import (AUTO, FLAGS, MARKS, Options, is_auto, number_or_auto,
                      parse_module_size, parse_point)
from ..errors import MissingDependencyError, OptionError
from ..fabrication.materials import MATERIALS
from ..fabrication.printers import PRINTERS
from ..io.meshes import check_output_path
from ..io.outputs import check_outputs
from ..pipeline import embed
from ..io.previews import PREVIEW_NAMES
from ..guide.scan import window_words
from .. import results
from .progress import stage_progress

HELP = "carve a QR code into a mesh (STL, OBJ, PLY, OFF, 3MF in; STL, 3MF, OBJ, PLY out)"


def add_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("input", help="input mesh file")
    parser.add_argument("-o", "--output", required=True, help="output mesh (.stl, .3mf, .obj, .ply)")
    parser.add_argument("--text", required=True, help="the payload: a URL, a serial number...")
    parser.add_argument("--at", required=True, metavar="X,Y,Z|auto",
                        help="point on the surface (mm, after --scale) where the code is centred, "
                             "or 'auto' to search the surface for the best spot")
    add_code_args(parser)


def add_code_args(parser: argparse.ArgumentParser, single: bool = True) -> None:
    """Options shared by every command that makes a code, in three groups of ``--help``;
    ``single``: the outputs of one part (``--report``, ``--preview``, ``--verify``), which a
    batch refuses (it writes each part's report beside it and verifies a sample)."""
    defaults = Options()
    _add_symbol_args(parser.add_argument_group("the code and its light"), defaults)
    _add_print_args(parser.add_argument_group("the print"), defaults)
    _add_carving_args(parser.add_argument_group("the carving"), defaults)
    _add_output_args(parser.add_argument_group("outputs and checks"), single)


def _add_symbol_args(parser, defaults: Options) -> None:
    parser.add_argument("--module-size", default=str(defaults.module_size_mm), metavar="MM|auto",
                        help=f"module side in mm (default {defaults.module_size_mm}; "
                             "the paper's readability floor is 1.2), or 'auto': the largest "
                             "(1.2-4 mm, down to 0.8 mm where 1.2 does not fit) that fits the spot")
    parser.add_argument("--ecc", default=defaults.ecc, type=str.upper, choices=list("LMQH"),
                        help="error-correction level (default M)")
    parser.add_argument("--version", type=int, default=None, dest="qr_version", metavar="N",
                        help="QR version 1-40 (default: the smallest that fits)")
    parser.add_argument("--mask", type=int, default=None, metavar="N",
                        help="QR mask pattern 0-7 (default: automatic)")
    parser.add_argument("--light-elevation", default="auto", metavar="DEG|auto",
                        help="light angle above the surface in degrees, or 'auto' (the lowest that "
                             "lights every white module, plus a margin)")
    parser.add_argument("--light-margin", type=float, default=defaults.elevation_margin_deg,
                        metavar="DEG", help="with --light-elevation auto: degrees above the "
                        "lowest elevation that lights every white module (default %(default)s)")
    parser.add_argument("--light-azimuth", type=float, default=None, metavar="DEG",
                        help="in-plane light direction, counter-clockwise from the reference right "
                             "(90 = from above); default: the direction needing the lowest "
                             "elevation")
    parser.add_argument("--azimuth-tolerance", type=float,
                        default=defaults.azimuth_tolerance_deg, metavar="DEG",
                        help="the code must also read with the lamp turned this far about the "
                             "surface normal either way (default %(default)s: a hand-held "
                             "lamp); 0 carves shallowest")
    parser.add_argument("--tilt-tolerance", type=float,
                        default=defaults.tilt_tolerance_deg, metavar="DEG",
                        help="the code must also read with the phone tilted this far off the "
                             "code's normal, toward the lamp, away and sideways (default "
                             "%(default)s: the tilt window is predicted and reported, not "
                             "enforced)")
    parser.add_argument("--rotate", default="auto", metavar="DEG|auto",
                        help="turn the code by a multiple of 90 degrees relative to the light "
                             "(0: light from the code's top); default auto: the turn that needs "
                             "the least carving")
    parser.add_argument("--scale", type=float, default=1.0, metavar="F",
                        help="scale the input first (for models not in mm)")


def _add_print_args(parser, defaults: Options) -> None:
    parser.add_argument("--material", default=defaults.material, metavar="NAME|ALBEDO",
                        help=f"what the part is printed in: {', '.join(MATERIALS)}, or an "
                             "albedo 0-1 for a matte surface (default %(default)s)")
    parser.add_argument("--printer", default=defaults.printer, choices=list(PRINTERS),
                        help="what prints it: its layer height, line width and smallest "
                             "feature (default %(default)s)")
    parser.add_argument("--layer-height", type=float, default=None, metavar="MM",
                        help="layer height, if not the --printer's")
    parser.add_argument("--line-width", type=float, default=None, metavar="MM",
                        help="line width, if not the --printer's")
    parser.add_argument("--print-up", default=defaults.print_up, metavar="auto|+Z|X,Y,Z",
                        help="the model direction that points up on the bed (default "
                             "%(default)s)")


def _add_carving_args(parser, defaults: Options) -> None:
    parser.add_argument("--method", default=defaults.method,
                        choices=["optimized", "initial", "engrave", "pit"],
                        help="carving method (default %(default)s); 'initial' is the paper's "
                             "§4.1 carving, 'engrave' sinks every black module by --depth, "
                             "'pit' is the self-shadow baseline of Peng et al. 2019")
    parser.add_argument("--alpha", type=float, default=defaults.alpha, metavar="A",
                        help="weight of the visual disparity in the objective (eq. 5), 0-1 "
                             "(default %(default)s)")
    parser.add_argument("--beta", type=float, default=defaults.beta, metavar="B",
                        help="weight of the mean carving depth in the objective (eq. 5), 0-1 "
                             "(default %(default)s)")
    parser.add_argument("--ecc-budget", type=float, default=defaults.ecc_budget, metavar="F",
                        help="share of each Reed-Solomon block's correction capacity the module "
                             "flips may spend, 0-1 (default %(default)s: a camera keeps the rest)")
    parser.add_argument("--depth", type=float, default=defaults.depth_mm, metavar="MM",
                        help="engraving depth of --method engrave (default %(default)s mm)")
    parser.add_argument("--min-feature", type=float, default=defaults.min_feature_mm,
                        metavar="MM", help="smallest printable step, wall or ridge (default "
                        "%(default)s mm, a resin printer; FDM is about 0.8)")
    parser.add_argument("--min-wall", type=float, default=defaults.min_wall_mm, metavar="MM",
                        help="material the inward carving must leave behind it, for thin "
                             "shells (default %(default)s mm)")
    parser.add_argument("--max-height", type=float, default=defaults.max_height_mm,
                        metavar="MM", help="outward carving rises at most this far above the "
                        "surface (default %(default)s mm)")
    parser.add_argument("--max-depth", type=float, default=defaults.max_depth_mm, metavar="MM",
                        help="inward carving cuts at most this deep (default: only --min-wall "
                             "bounds it)")
    parser.add_argument("--mark", default=defaults.mark, choices=list(MARKS),
                        help="'arrow' also carves a small, shallow arrow beside the code, "
                             "outside its quiet zone, pointing toward the lamp (default "
                             "%(default)s)")
    parser.add_argument("--mark-depth", type=float, default=defaults.mark_depth_mm,
                        metavar="MM", help="engraving depth of --mark arrow (default "
                        "%(default)s mm)")


def _add_output_args(parser, single: bool) -> None:
    if single:
        parser.add_argument("--report", default=None, metavar="FILE",
                            help="report JSON (default: OUTPUT's name + .report.json, e.g. "
                                 "part.stl.report.json)")
        parser.add_argument("--preview", default=None, metavar="DIR",
                            help="write the previews (U.png, Qa.png, Qad.png, depth.png...) "
                                 "and scan_guide.png into DIR")
    else:
        for flag in ("--report", "--preview", "--verify"):
            parser.add_argument(flag, action=_BatchRefuses, nargs="?", help=argparse.SUPPRESS)
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--write-unreadable", action="store_true",
                        help="write the result even when the checks say it will not read")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace existing output files (mesh, report, previews)")
    parser.add_argument("--force", action=_Renamed, nargs=0, help=argparse.SUPPRESS)
    if not single:
        return
    parser.add_argument("--verify", action="store_true",
                        help="render the result with the independent physically based check "
                             "(design light and +-2.5 degrees, ambient only) and add its verdict "
                             "to the report; exit 1 when it fails")
    parser.add_argument("--printed", action="store_true",
                        help="with --verify: also check the part as printed (PrusaSlicer at the "
                             "report's printer, the G-code's lines path-traced; the report's "
                             "verification.printed; exit 1 when it does not read)")


class _BatchRefuses(argparse.Action):
    """A flag of ``embed`` given to ``batch``: say what the batch does instead."""

    def __call__(self, parser, namespace, values, option_string=None):
        parser.error(f"{option_string} is for shadowqr embed: a batch writes each part's "
                     "report beside it (NAME.report.json) and one scan_guide.png, and checks "
                     "a sample with --verify-sample K")


class _Renamed(argparse.Action):
    """``--force`` meant two things; it is now two flags, and saying which is the user's."""

    def __call__(self, parser, namespace, values, option_string=None):
        parser.error("--force is gone: use --write-unreadable to write a code the checks say "
                     "will not read, or --overwrite to replace existing files")


#: Options fields set by a command-line flag FLAGS does not list (not numbers).
_TEXT_FIELDS = {"ecc": "ecc", "method": "method", "mark": "mark",
                "write_unreadable": "write_unreadable", "material": "material",
                "printer": "printer", "print_up": "print_up"}
#: Where argparse keeps a flag whose name would clash (``--version`` is also the program's).
_DEST = {"--version": "qr_version"}


def options_from(args) -> Options:
    """The Options of the command line: every field whose flag the command has (``FLAGS``),
    so a setting added to ``Options`` and ``FLAGS`` reaches each command that adds its flag.
    ``--module-size auto`` stays AUTO: ``embed`` grows the code at its spot."""
    given = {name: getattr(args, dest) for name, dest in _TEXT_FIELDS.items()
             if hasattr(args, dest)}
    for name, flag in FLAGS.items():
        dest = _DEST.get(flag, flag[2:].replace("-", "_"))
        if flag.startswith("--") and hasattr(args, dest):
            given[name] = getattr(args, dest)
    if "module_size_mm" in given:
        given["module_size_mm"] = parse_module_size(given["module_size_mm"])
    for name, what in (("light_elevation_deg", "degrees"),
                       ("rotate_deg", "degrees (a multiple of 90)")):
        if name in given:
            given[name] = number_or_auto(given[name], FLAGS[name], what)
    return Options(**given)


def planned_outputs(output: Path, report_path: Path, preview_dir: Path | None) -> list[Path]:
    """Every file ``write_outputs`` may write (previews by name; stage depths vary)."""
    planned = [output, report_path]
    if preview_dir is not None:
        planned += [preview_dir / name for name in PREVIEW_NAMES]
        if preview_dir.is_dir():
            planned += sorted(preview_dir.glob("depth_*.png"))
    return planned


def summary(report: dict) -> str:
    m = report["metrics"]
    light = report["light"]
    return (f"QR version {report['qr']['version']}-{report['qr']['ecc']}, "
            f"{report['qr']['region_size_mm']:.1f} mm square; light at "
            f"{light['elevation_deg']:.1f}° elevation, {light['azimuth_deg']:.0f}° azimuth; "
            f"mean depth {m['mean_depth_mm']:.3f} mm (max in {m['max_inward_mm']:.2f}, "
            f"out {m['max_outward_mm']:.2f}); contrast {m['symbol_contrast']:.2f}; "
            f"decodes: {'yes' if m['decoded'] else 'NO'}" + scan_lines(report.get("scan"))
            + print_lines(report))


def print_lines(report: dict) -> str:
    """How to print it (printer, orientation) and the materials it is predicted to read in."""
    block, material = report.get("print"), report.get("material")
    if not block or not material:
        return ""
    up = block.get("up_words") or "as the model stands"
    reads = ", ".join(material.get("predicted_reads_in") or []) or "none of the table"
    return (f"\n  print: {block['words']}; {up}; in {material['words']}"
            f"\n  reads (predicted) in: {reads}")


def scan_lines(scan: dict | None) -> str:
    """The scan guidance as more lines (lamp; phone; room), or nothing for a report without
    it."""
    if not scan:
        return ""
    windows = window_words(scan)
    lamp = scan["lamp"]["words"] + (f" (reads {', '.join(windows)})" if windows else "")
    room = scan.get("room")
    return (f"\n  lamp: {lamp}; a separate lamp, not the phone's flash"
            f"\n  phone: {scan['phone']['words']}"
            + (f"\n  room: {room['words']}" if room else ""))


def run(args) -> int:
    options = options_from(args)
    output = check_output_path(args.output)
    report_path = Path(args.report) if args.report else results.default_report_path(output)
    preview_dir = Path(args.preview) if args.preview else None
    if preview_dir is not None and preview_dir.exists() and not preview_dir.is_dir():
        raise OptionError(f"--preview {preview_dir} exists and is not a folder")
    inputs = [Path(args.input)]
    check_outputs(planned_outputs(output, report_path, preview_dir), inputs=inputs,
                  overwrite=args.overwrite, creates=[] if preview_dir is None else [preview_dir])
    if getattr(args, "printed", False):
        from ..verify.slicer import slicer_path
        args.verify = bool(slicer_path())  # --printed implies --verify; no slicer: stop here
    verifier_missing = _verifier_missing() if getattr(args, "verify", False) else None
    at = AUTO if is_auto(args.at) else parse_point(args.at)
    with stage_progress("embedding") as progress:
        result = embed(args.input, args.text, at, options, progress=progress)
    passed = True
    if getattr(args, "verify", False) and verifier_missing is None:
        passed = _verify_into(result, args)
    elif verifier_missing is not None:
        result.report.setdefault("warnings", []).append(
            f"not verified: {verifier_missing}")
    for warning in result.report.get("warnings", []):
        if verifier_missing is None or not warning.startswith("not verified"):
            print(f"shadowqr: warning: {warning}", file=sys.stderr)
    results.write(result, output, report_path, preview_dir, overwrite=args.overwrite,
                  inputs=inputs, input_path=args.input)
    print(f"wrote {output}: {summary(result.report)}", file=sys.stderr)
    if verifier_missing is not None:
        raise MissingDependencyError(f"{verifier_missing}; {output} and {report_path} were "
                                     "written without it")
    if "verification" in result.report:
        print(f"verify: {'PASSED' if passed else 'FAILED'}: "
              f"{result.report['verification']['reason']}", file=sys.stderr)
    return 0 if passed else 1


def _verifier_missing() -> str | None:
    """Why the physically based check cannot run here, or None."""
    from ..verify.render import mitsuba_missing
    return mitsuba_missing()


def _verify_into(result, args) -> bool:
    """Run the physically based check on ``result`` and put its verdict into the report."""
    from ..verify import verify_result

    with stage_progress("verifying") as progress:
        progress("rendering")
        verdict = verify_result(result, seed=args.seed, original_mesh=result.model.mesh)
        if getattr(args, "printed", False):
            from ..verify.printed import check_printed, decided
            progress("slicing the printed part")
            printed = check_printed(result.mesh, result.report, seed=args.seed).verdict
            verdict = decided(verdict, printed, result.report)
    result.report["verification"] = verdict
    if not verdict["passed"]:
        result.report.setdefault("warnings", []).append(
            f"independent verification failed: {verdict['reason']}")
    return bool(verdict["passed"])
