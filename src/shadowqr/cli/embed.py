"""``shadowqr embed``: carve a QR code into a mesh file."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ..config import Options
from ..errors import OptionError
from ..meshfile import atomic_write_all, check_folder, check_output_path, mesh_bytes
from ..pipeline import embed
from ..preview import preview_files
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


def add_code_args(parser: argparse.ArgumentParser) -> None:
    """Options shared by every command that makes a code."""
    defaults = Options()
    parser.add_argument("--module-size", default=str(defaults.module_size_mm), metavar="MM|auto",
                        help=f"module side in mm (default {defaults.module_size_mm}; "
                             "the paper's readability floor is 1.2), or 'auto': the largest "
                             "(1.2-4 mm) that fits the spot")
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
    parser.add_argument("--rotate", default="auto", metavar="DEG|auto",
                        help="turn the code by a multiple of 90 degrees relative to the light "
                             "(0: light from the code's top); default auto: the turn that needs "
                             "the least carving")
    parser.add_argument("--scale", type=float, default=1.0, metavar="F",
                        help="scale the input first (for models not in mm)")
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
    parser.add_argument("--report", default=None, metavar="FILE",
                        help="report JSON (default: OUTPUT with .report.json)")
    parser.add_argument("--preview", default=None, metavar="DIR",
                        help="write U.png, Qa.png, Qad.png and depth.png into DIR")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--force", action="store_true",
                        help="write the result even when it would not decode")
    parser.add_argument("--verify", action="store_true",
                        help="render the result with the independent physically based check "
                             "(design light and +-2.5 degrees, ambient only) and add its verdict "
                             "to the report; exit 1 when it fails")


def parse_point(text: str) -> tuple[float, float, float]:
    parts = text.replace(" ", "").split(",")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        values = ()
    if len(values) != 3:
        raise OptionError(f"--at must be three numbers X,Y,Z in mm, got {text!r}")
    return values


def parse_module_size(text) -> float | None:
    """``--module-size``: millimetres, or None for 'auto'."""
    if isinstance(text, (int, float)):
        return float(text)
    if text.strip().lower() == "auto":
        return None
    try:
        return float(text)
    except ValueError:
        raise OptionError(f"--module-size must be millimetres or 'auto', got {text!r}") from None


def options_from(args) -> Options:
    """The Options of the command line; with ``--module-size auto`` the module size is the
    smallest that ``auto`` tries (``run`` resolves it, with ``placement.resolve_auto``)."""
    from ..placement import AUTO_MIN_MODULE_MM

    size = parse_module_size(args.module_size)
    elevation = args.light_elevation
    if isinstance(elevation, str):
        if elevation.strip().lower() == "auto":
            elevation = None
        else:
            try:
                elevation = float(elevation)
            except ValueError:
                raise OptionError(f"--light-elevation must be degrees or 'auto', got "
                                  f"{args.light_elevation!r}") from None
    rotate = args.rotate
    if isinstance(rotate, str):
        if rotate.strip().lower() == "auto":
            rotate = None
        else:
            try:
                rotate = float(rotate)
            except ValueError:
                raise OptionError(f"--rotate must be degrees (a multiple of 90) or 'auto', got "
                                  f"{args.rotate!r}") from None
    return Options(module_size_mm=AUTO_MIN_MODULE_MM if size is None else size, ecc=args.ecc,
                   version=args.qr_version, mask=args.mask, light_elevation_deg=elevation,
                   elevation_margin_deg=getattr(args, "light_margin",
                                                Options().elevation_margin_deg),
                   light_azimuth_deg=args.light_azimuth, rotate_deg=rotate, scale=args.scale,
                   method=args.method, force=args.force, seed=args.seed,
                   min_wall_mm=getattr(args, "min_wall", Options().min_wall_mm),
                   depth_mm=getattr(args, "depth", Options().depth_mm),
                   alpha=getattr(args, "alpha", Options().alpha),
                   beta=getattr(args, "beta", Options().beta),
                   ecc_budget=getattr(args, "ecc_budget", Options().ecc_budget),
                   min_feature_mm=getattr(args, "min_feature", Options().min_feature_mm)
                   ).validate()


def write_outputs(result, output: Path, report_path: Path, preview_dir: Path | None) -> None:
    """Mesh, report and previews, all or nothing (temporary files, then renames)."""
    report = result.report
    report["outputs"] = {"mesh": str(output), "report": str(report_path)}
    files = {}
    if preview_dir is not None:
        opts = report["options"]
        preview_dir.mkdir(parents=True, exist_ok=True)
        previews = preview_files(result.images, opts["module_size_mm"],
                                 opts["samples_per_module"],
                                 report.get("optimization", {}).get("history"))
        files.update({preview_dir / name: data for name, data in previews.items()})
        report["outputs"]["preview_dir"] = str(preview_dir)
        report["outputs"]["previews"] = list(previews)
    files[output] = mesh_bytes(result.mesh, output.suffix)
    files[report_path] = (json.dumps(report, indent=2) + "\n").encode()
    atomic_write_all(files)


def summary(report: dict) -> str:
    m = report["metrics"]
    light = report["light"]
    return (f"QR version {report['qr']['version']}-{report['qr']['ecc']}, "
            f"{report['qr']['region_size_mm']:.1f} mm square; light at "
            f"{light['elevation_deg']:.1f}° elevation, {light['azimuth_deg']:.0f}° azimuth; "
            f"mean depth {m['mean_depth_mm']:.3f} mm (max in {m['max_inward_mm']:.2f}, "
            f"out {m['max_outward_mm']:.2f}); contrast {m['symbol_contrast']:.2f}; "
            f"decodes: {'yes' if m['decoded'] else 'NO'}")


def run(args) -> int:
    options = options_from(args)
    output = check_output_path(args.output)
    report_path = Path(args.report) if args.report else output.with_suffix(".report.json")
    check_folder(report_path.parent)
    preview_dir = Path(args.preview) if args.preview else None
    if preview_dir is not None and preview_dir.exists() and not preview_dir.is_dir():
        raise OptionError(f"--preview {preview_dir} exists and is not a folder")
    if preview_dir is not None:
        check_folder(preview_dir.parent)
    auto_spot = auto_size = None
    size_auto = parse_module_size(args.module_size) is None
    at = None if args.at.strip().lower() == "auto" else parse_point(args.at)
    if at is None or size_auto:
        from ..placement import resolve_auto
        with stage_progress("searching the surface") as progress:
            progress("spot and size" if at is None and size_auto else
                     "candidates" if at is None else "module size")
            at, options, auto_spot, auto_size = resolve_auto(
                args.input, args.text, options, at, module_size_auto=size_auto)
    with stage_progress("embedding") as progress:
        result = embed(args.input, args.text, at, options, progress=progress)
    if auto_spot is not None:
        result.report["placement"] = {"auto": True, **{k: v for k, v in auto_spot.items()
                                                        if isinstance(v, (int, float, str, list))}}
    if auto_size is not None:
        result.report["qr"]["module_size_auto"] = auto_size
    result.report["input"]["path"] = str(args.input)
    passed = True
    if getattr(args, "verify", False):
        from .verify import verify_result
        from ..meshfile import load_mesh
        with stage_progress("verifying") as progress:
            progress("rendering")
            verdict = verify_result(result, seed=args.seed,
                                    original_mesh=load_mesh(args.input, scale=args.scale))
        result.report["verification"] = verdict
        passed = bool(verdict["passed"])
        if not passed:
            result.report.setdefault("warnings", []).append(
                f"independent verification failed: {verdict['reason']}")
    for warning in result.report.get("warnings", []):
        print(f"shadowqr: warning: {warning}", file=sys.stderr)
    write_outputs(result, output, report_path, preview_dir)
    print(f"wrote {output}: {summary(result.report)}", file=sys.stderr)
    if "verification" in result.report:
        print(f"verify: {'PASSED' if passed else 'FAILED'}: "
              f"{result.report['verification']['reason']}", file=sys.stderr)
    return 0 if passed else 1
