"""``shadowqr demo``: carve the bundled bunny with a default payload into out/demo/."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..config import Options
from ..data import DEMO_AT, DEMO_OPTIONS, DEMO_TEXT, bundled_model
from ..pipeline import embed
from ..io.outputs import check_outputs
from .. import results
from .embed import planned_outputs, summary
from .progress import stage_progress

HELP = "carve the bundled Stanford bunny (200 mm) and write mesh, report and previews"

def add_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="out/demo", metavar="DIR",
                        help="output folder (default out/demo)")
    parser.add_argument("--format", default="stl", choices=["stl", "3mf", "obj", "ply"],
                        help="mesh format (default stl)")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace the files of an earlier demo in DIR")


def run(args) -> int:
    out = Path(args.out)
    mesh_path = out / f"bunny_qr.{args.format}"
    out.mkdir(parents=True, exist_ok=True)
    check_outputs(planned_outputs(mesh_path, out / "report.json", out),
                  overwrite=args.overwrite)
    options = Options(**DEMO_OPTIONS)
    with stage_progress("demo") as progress:
        result = embed(bundled_model(), DEMO_TEXT, DEMO_AT, options, progress=progress)
    for warning in result.report.get("warnings", []):
        print(f"shadowqr: warning: {warning}", file=sys.stderr)
    results.write(result, mesh_path, out / "report.json", out, overwrite=args.overwrite)
    print(f"wrote {out}/: {summary(result.report)}", file=sys.stderr)
    return 0
