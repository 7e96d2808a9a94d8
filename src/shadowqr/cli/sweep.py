"""``shadowqr sweep``: decoding success rates while the light, the room and the phone change.

Writes ``sweep.json`` (every curve, the decode window) and ``sweep.png``, and with
``--azimuths`` the elevation x azimuth grid in ``sweep.json`` and ``sweep_grid.png``; the method
is :func:`shadowqr.verify.sweep.sweep`.
"""
from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from ..errors import InputError, OptionError
from ..io.meshes import load_mesh
from ..io.outputs import check_outputs, write_files
from ..verify.report_file import load_report
from .verify import accept_negative_lists, output_folder, parse_offsets, step_bar

HELP = ("measure decoding success rates over many noisy trials while light elevation, light "
        "azimuth, ambient level and scanning tilt vary (JSON + plots)")


def add_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("mesh", help="the carved mesh (STL, OBJ, PLY, OFF, 3MF)")
    parser.add_argument("--report", required=True, metavar="FILE",
                        help="the report.json shadowqr embed wrote for this mesh")
    parser.add_argument("--trials", type=int, default=50, metavar="N",
                        help="noisy captures per point (default 50, as in the paper)")
    parser.add_argument("--out", default=None, metavar="DIR",
                        help="folder for sweep.json and sweep.png "
                             "(default: next to MESH, <mesh name>.sweep/)")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace an earlier sweep.json and sweep.png in that folder")
    parser.add_argument("--seed", type=int, default=0,
                        help="seed of the renders and the camera noise (default 0)")
    parser.add_argument("--quick", action="store_true",
                        help="a few points, low spp and at most 8 trials (a first look, tests)")
    parser.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1), metavar="N",
                        help="decoding processes (default: min(2, CPU count); 1 = none)")
    parser.add_argument("--azimuths", default=None, metavar="DEG,DEG,...",
                        help="light azimuth offsets from the design one (counter-clockwise seen "
                             "from outside): the azimuth curve's points, and also sweep every "
                             "elevation x azimuth pair (sweep_grid.png)")
    accept_negative_lists(parser)


def summary(result: dict) -> str:
    from ..verify.sweep import describe_window

    window = result["decode_window"]
    design = result["design"]["elevation_deg"]
    if window["low_deg"] is None:
        text = (f"no decode window: the design elevation {design:.1f}° decodes in "
                f"{100 * result['curves']['elevation']['rates']['any'][_design_index(result)]:.0f} "
                f"% of trials")
    else:
        text = (f"decode window {describe_window(window)} around the design {design:.1f}° "
                f"(>= {100 * window['threshold']:.0f} % of {result['trials']} trials, any decoder)")
    alone = result["ambient_only"]["rates"]["any"]
    tilt = result["curves"]["tilt"]
    grid = result.get("grid")
    if grid is not None:
        text += (f"; elevation x azimuth grid: {grid['points_read']} of "
                 f"{sum(map(len, grid['read']))} light directions read")
    return (f"{text}; ambient light alone decodes {100 * alone:.0f} %; at {tilt['x'][-1]:.0f}° "
            f"tilt {100 * tilt['rates']['any'][-1]:.0f} % (2D code "
            f"{100 * tilt['reference_2d']['any'][-1]:.0f} %); {result['timings_s']['total']:.0f} s")


def _design_index(result: dict) -> int:
    offsets = result["curves"]["elevation"]["offset_deg"]
    return min(range(len(offsets)), key=lambda i: abs(offsets[i]))


def run(args) -> int:
    from ..verify.plots import grid_png, sweep_png
    from ..verify.render import require_mitsuba
    from ..verify.sweep import reference_code, sweep

    require_mitsuba()
    if args.trials < 1:
        raise OptionError(f"--trials must be at least 1, got {args.trials}")
    if args.seed < 0:
        raise OptionError(f"--seed must be 0 or more, got {args.seed}")
    if args.workers < 1:
        raise OptionError(f"--workers must be at least 1, got {args.workers}")
    azimuths = (None if args.azimuths is None
                else parse_offsets(args.azimuths, "--azimuths", limit=180.0))
    mesh_path = Path(args.mesh)
    report = load_report(args.report, sweep=True)
    try:
        reference_code(report)
    except Exception as exc:  # segno's errors for a version / mask / payload that do not fit
        raise InputError(f"report {args.report}: cannot rebuild its QR symbol from payload, "
                         f"qr.version, qr.ecc and qr.mask ({exc})") from None
    mesh = load_mesh(mesh_path)
    folder = output_folder(args.out, mesh_path, ".sweep")
    inputs = [mesh_path, Path(args.report)]
    targets = [folder / "sweep.json", folder / "sweep.png"]
    if azimuths is not None:
        targets.append(folder / "sweep_grid.png")
    check_outputs(targets, inputs=inputs, overwrite=args.overwrite, creates=[folder])
    with step_bar("sweeping") as progress:
        result = sweep(mesh, report, trials=args.trials, seed=args.seed, quick=args.quick,
                       progress=progress, workers=args.workers, azimuths_deg=azimuths)
    result["mesh"] = str(mesh_path)
    result["report"] = str(args.report)
    files = {targets[1]: sweep_png(result)}
    if azimuths is not None:
        files[targets[2]] = grid_png(result)
    result["plots"] = [path.name for path in files]
    files[targets[0]] = (json.dumps(result, indent=2) + "\n").encode()
    write_files(files, overwrite=args.overwrite, inputs=inputs, creates=[folder])
    print(f"sweep: {summary(result)} [{', '.join(str(path) for path in targets)}]")
    return 0
