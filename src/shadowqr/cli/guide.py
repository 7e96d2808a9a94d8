"""``shadowqr guide``: draw the scan guide (scan_guide.png) of a carved mesh and its report."""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

from ..errors import InputError, OptionError
from ..guide.figure import scan_guide_png
from ..io.meshes import load_mesh
from ..io.outputs import check_outputs, write_files
from ..verify.report_file import load_report

HELP = ("draw how to scan a printed part: the model with the code outlined, the lamp, the "
        "phone and the numbers, as a PNG to print")

#: Report keys the guide reads besides those every report check asks for (section -> keys).
_NEEDED = {"light": ("elevation_deg",), "qr": ("region_size_mm",)}


def add_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("mesh", help="the carved mesh (STL, OBJ, PLY, OFF, 3MF)")
    parser.add_argument("--report", required=True, metavar="FILE",
                        help="the report.json shadowqr embed wrote for this mesh")
    parser.add_argument("-o", "--output", required=True, metavar="FILE.png",
                        help="the guide image to write (PNG)")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace an existing output file")


def check_guide_report(report: dict, path) -> None:
    """Raise InputError for a report lacking a number the guide draws."""
    for section, keys in _NEEDED.items():
        for key in keys:
            value = report.get(section, {}).get(key)
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise InputError(f"report {path} lacks '{section}.{key}' (write it with "
                                 "shadowqr embed, or add the key)")


def check_code_on_mesh(mesh, report: dict, mesh_path) -> None:
    """The report's code centre must lie on the mesh (looked for along the code's normal): a
    guide drawn for another mesh would point the user at the wrong place."""
    origin = np.asarray(report["frame"]["origin"], dtype=np.float64)
    normal = np.asarray(report["frame"]["normal"], dtype=np.float64)
    reach = 0.25 * float(report["qr"]["region_size_mm"])
    where, _, _ = mesh.ray.intersects_location([origin + reach * normal], [-normal],
                                               multiple_hits=False)
    if len(where) == 0 or np.linalg.norm(where[0] - origin) > reach:
        raise InputError(f"the report's code centre {tuple(round(float(c), 1) for c in origin)}"
                         f" is not on the surface of {mesh_path}; give the mesh this report "
                         "was written for")


def run(args) -> int:
    output = Path(args.output)
    if output.suffix.lower() != ".png":
        raise OptionError(f"-o {output} must end in .png (the guide is a PNG image)")
    mesh_path, report_path = Path(args.mesh), Path(args.report)
    inputs = [mesh_path, report_path]
    check_outputs([output], inputs=inputs, overwrite=args.overwrite)
    report = load_report(report_path)
    check_guide_report(report, report_path)
    mesh = load_mesh(mesh_path)
    check_code_on_mesh(mesh, report, mesh_path)
    write_files({output: scan_guide_png(mesh, report)}, overwrite=args.overwrite,
                inputs=inputs)
    print(f"wrote {output}", file=sys.stderr)
    return 0
