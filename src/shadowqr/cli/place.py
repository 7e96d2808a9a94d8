"""``shadowqr place``: list the best spots on a mesh for a code (see :mod:`shadowqr.placement.search`)."""
from __future__ import annotations

import argparse
import json
import re
import sys
import time
from pathlib import Path

from ..config import AUTO, AUTO_MIN_MODULE_MM, METHODS, Options, parse_module_size
from ..errors import OptionError
from ..io.outputs import atomic_write_bytes, check_folder, check_outputs

HELP = ("find the spots on a mesh where a code needs the lowest light and the shallowest "
        "carving; prints a table (and a preview image) to choose --at from")

#: Options whose value may start with '-' ("--prefer-side -z", "--avoid -10,0,0,10,10,10").
_NEGATIVE_VALUES = ("--prefer-side", "--avoid")
_BOX = re.compile(r"^[-+0-9.eE]+(,[-+0-9.eE]+){5}$")


class _Parser(argparse.ArgumentParser):
    """Binds values that start with '-' to ``--prefer-side`` / ``--avoid`` before argparse
    takes them for options (``--avoid`` takes every box that follows it)."""

    def parse_known_args(self, args=None, namespace=None):
        args = sys.argv[1:] if args is None else list(args)
        return super().parse_known_args(_bind_values(args), namespace)


def _bind_values(args: list[str]) -> list[str]:
    out, i = [], 0
    while i < len(args):
        arg = args[i]
        if arg in _NEGATIVE_VALUES and i + 1 < len(args):
            out.append(f"{arg}={args[i + 1]}")
            i += 2
            while arg == "--avoid" and i < len(args) and _BOX.match(args[i]):
                out.append(f"--avoid={args[i]}")
                i += 1
            continue
        out.append(arg)
        i += 1
    return out


def add_args(parser: argparse.ArgumentParser) -> None:
    parser.__class__ = _Parser
    defaults = Options()
    parser.add_argument("input", help="input mesh file (STL, OBJ, PLY, OFF, 3MF)")
    parser.add_argument("--text", required=True, help="the payload (it fixes the code's size)")
    parser.add_argument("--module-size", default=str(defaults.module_size_mm), metavar="MM|auto",
                        help=f"module side in mm (default {defaults.module_size_mm}), or 'auto': "
                             "rank the spots for 1.2 mm modules and grow the best spot's code "
                             "to the largest size that fits there")
    parser.add_argument("--light-margin", type=float, default=defaults.elevation_margin_deg,
                        metavar="DEG", help="degrees added to the lowest elevation lighting "
                        "every white module, for the design elevation (default %(default)s)")
    parser.add_argument("--ecc", default=defaults.ecc, type=str.upper, choices=list("LMQH"),
                        help="error-correction level (default M)")
    parser.add_argument("--version", type=int, default=None, dest="qr_version", metavar="N",
                        help="QR version 1-40 (default: the smallest that fits)")
    parser.add_argument("--method", default=defaults.method, choices=list(METHODS),
                        help="carving method embed will use (it decides the code's turn; "
                             "default %(default)s)")
    parser.add_argument("--prefer-side", default=None, metavar="AXIS",
                        help="only spots facing within 60 degrees of this direction: -z (the "
                             "underside), +x, ... or X,Y,Z")
    parser.add_argument("--avoid", action="append", default=[], metavar="X0,Y0,Z0,X1,Y1,Z1",
                        help="a box (two opposite corners, mm) the code must keep clear of; "
                             "repeat or list several")
    parser.add_argument("--print-up", default=defaults.print_up, metavar="auto|+Z|X,Y,Z",
                        help="the model direction that points up on the bed (default auto: the "
                             "pose it rests in); the face it stands on takes no code")
    parser.add_argument("--count", type=int, default=5, metavar="N",
                        help="spots to list (default 5)")
    parser.add_argument("--candidates", type=int, default=300, metavar="N",
                        help="surface points tried (default 300)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--scale", type=float, default=1.0, metavar="F",
                        help="scale the input first (for models not in mm)")
    parser.add_argument("--preview", default=None, metavar="FILE.png",
                        help="also write a picture of the model with the spots marked")
    parser.add_argument("--json", default=None, metavar="FILE",
                        help="also write the spots as JSON")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace existing --preview / --json files")


def table(spots: list[dict]) -> str:
    """The spots as a fixed-width text table."""
    head = (f"{'rank':>4}  {'at X,Y,Z (mm)':<26} {'normal':<20} {'min elev':>8} {'azimuth':>7} "
            f"{'depth':>6} {'max cut':>7} {'wall':>6} {'score':>6}")
    units = (f"{'':>4}  {'':<26} {'':<20} {'deg':>8} {'deg':>7} {'mm':>6} {'mm':>7} "
             f"{'mm':>6} {'':>6}")
    lines = [head, units]
    for spot in spots:
        at = ",".join(f"{c:.2f}" for c in spot["at"])
        normal = ",".join(f"{c:+.2f}" for c in spot["normal"])
        wall = "-" if spot["wall_mm"] is None else f"{spot['wall_mm']:.1f}"
        lines.append(f"{spot['rank']:>4}  {at:<26} {normal:<20} "
                     f"{spot['min_elevation_deg']:>8.1f} {spot['azimuth_deg']:>7.0f} "
                     f"{spot['predicted_mean_depth_mm']:>6.2f} "
                     f"{spot['predicted_max_depth_mm']:>7.2f} {wall:>6} {spot['score']:>6.1f}")
    return "\n".join(lines)


def run(args) -> int:
    from ..placement import find_spots, largest_module_size, preview_spots
    from ..surface.model import prepare

    if args.count < 1:
        raise OptionError(f"--count must be at least 1, got {args.count}")
    size = parse_module_size(args.module_size)
    options = Options(module_size_mm=AUTO_MIN_MODULE_MM if size == AUTO else size, ecc=args.ecc,
                      version=args.qr_version, scale=args.scale, method=args.method,
                      seed=args.seed, elevation_margin_deg=args.light_margin,
                      print_up=args.print_up)
    preview = Path(args.preview) if args.preview else None
    if preview is not None:
        if preview.suffix.lower() != ".png":
            raise OptionError(f"--preview must name a .png file, got {preview}")
        check_folder(preview.parent)
    json_path = Path(args.json) if args.json else None
    if json_path is not None:
        check_folder(json_path.parent)
    check_outputs([p for p in (preview, json_path) if p is not None], inputs=[args.input],
                  overwrite=args.overwrite)
    started = time.perf_counter()
    model = prepare(args.input, args.scale)
    spots = find_spots(model, args.text, options=options, prefer_side=args.prefer_side,
                       avoid=args.avoid or None, count=args.count, seed=args.seed,
                       candidates=args.candidates)
    print(table(spots))
    if spots.left_out:
        print(spots.left_out)
    best = spots[0]
    chosen = options.module_size_mm
    if size == AUTO:
        chosen, info = largest_module_size(model, args.text, best["at"], options)
        print(f"\nmodule size auto: {chosen:g} mm fits the best spot (a "
              f"{info['spot']['region_size_mm']:.1f} mm code needing "
              f"{info['spot']['min_elevation_deg']:.1f}° of light elevation); larger: "
              f"{'the 4 mm cap' if info['limit'] == 'cap' else info['limit']}")
    elapsed = time.perf_counter() - started
    at = ",".join(f"{c:.2f}" for c in best["at"])
    print(f"\nbest: shadowqr embed {args.input} -o OUT.stl --text {_quote(args.text)} "
          f"--at={at} --module-size {chosen:g}"
          + (f" --version {args.qr_version}" if args.qr_version else "")
          + (f" --scale {args.scale:g}" if args.scale != 1.0 else "")
          + (f" --print-up={args.print_up}" if args.print_up != Options().print_up else "")
          + (f" --light-margin {args.light_margin:g}"
             if args.light_margin != Options().elevation_margin_deg else ""))
    print(f"searched {args.candidates} candidates in {elapsed:.1f} s. min elev: the lowest light "
          "(degrees above the surface) reaching every white module; depth: predicted mean depth "
          "of the initial carving (the optimized one is typically about half); wall: material "
          "behind the region", file=sys.stderr)
    if preview is not None:
        preview_spots(model, spots, preview, scale=args.scale)
        print(f"wrote {preview}", file=sys.stderr)
    if json_path is not None:
        atomic_write_bytes(json_path, (json.dumps(spots, indent=2) + "\n").encode())
        print(f"wrote {json_path}", file=sys.stderr)
    return 0


def _quote(text: str) -> str:
    import shlex
    return shlex.quote(text)
