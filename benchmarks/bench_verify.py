"""Time the independent verifier (``shadowqr verify`` at its default settings) on a version-4
code carved into a box with 1.5 mm modules.

Run from the repository root::

    python -m benchmarks.bench_verify [--repeat 3] [--sweep]

Prints Markdown tables and writes them to ``benchmarks/results/verify.md``: ``verify_result``
as ``embed --verify`` runs it, then with the extra conditions ``shadowqr verify`` adds by
default (the lamp turned by the azimuth tolerance, the phone tilted). The first run pays for
Mitsuba's start-up and JIT compilation; later runs show the steady state. ``--sweep`` also
times the full default robustness sweep (``shadowqr sweep``, 50 trials).
"""
from __future__ import annotations

import argparse
import os
import time

import trimesh

from benchmarks.common import load_average, machine, render, table, write_result
from shadowqr.data import DEMO_TEXT
from shadowqr.verify import DEFAULT_SPP, verify_result
from shadowqr.pipeline import embed

BOX_MM = (80.0, 80.0, 20.0)
HEADER = ["run", "Mitsuba variant", "spp", "image", "faces", "setup s", "render s", "capture s",
          "decode s", "total s", "passed"]
CLI_HEADER = ["run", "renders", "render s", "total s", "azimuth offsets read", "tilts read",
              "passed"]
SWEEP_HEADER = ["sweep", "renders", "trials", "render s", "decode s (CPU)", "total s",
                "decode window"]


def carved_box():
    return embed(trimesh.creation.box(BOX_MM), DEMO_TEXT, (0.0, 0.0, BOX_MM[2] / 2), version=4,
                 module_size_mm=1.5)


def verify_rows(result, repeat: int) -> list[list]:
    """``verify_result`` ``repeat`` times: its stage times and verdict, one row a run."""
    rows = []
    for run in range(1, repeat + 1):
        t = time.perf_counter()
        verdict = verify_result(result, seed=0)
        wall = time.perf_counter() - t
        times = verdict["timings_s"]
        render_info = verdict["render"]
        rows.append([f"verify #{run}", render_info["variant"], render_info["spp"],
                     f"{render_info['resolution_px']}²", render_info["faces"],
                     f"{times['setup']:.2f}", f"{times['render']:.2f}",
                     f"{times['capture']:.2f}", f"{times['decode']:.2f}", f"{wall:.2f}",
                     "yes" if verdict["passed"] else "NO"])
    return rows


def cli_default_rows(result, repeat: int) -> list[list]:
    """``verify_result`` with ``shadowqr verify``'s default azimuth offsets and camera tilts,
    ``repeat`` times: renders, times and which of the extra conditions read."""
    from shadowqr.cli.verify import default_azimuth_offsets
    from shadowqr.verify.tilt import DEFAULT_TILTS_DEG

    azimuths = default_azimuth_offsets(result.report)
    rows = []
    for run in range(1, repeat + 1):
        t = time.perf_counter()
        verdict = verify_result(result, seed=0, azimuth_offsets_deg=azimuths,
                                tilts_deg=DEFAULT_TILTS_DEG)
        wall = time.perf_counter() - t
        renders = 1 + len(verdict["conditions"]) + 2 * len(verdict["tilts"])
        read = verdict["window"]["azimuth_offsets_read"]
        tilts = [t["tilt_deg"] for t in verdict["tilts"] if t["ok"]]
        rows.append([f"verify + extras #{run}", renders,
                     f"{verdict['timings_s']['render']:.2f}", f"{wall:.2f}",
                     ", ".join(f"{a:+g}°" for a in read) or "none",
                     ", ".join(f"{t:+g}°" for t in tilts) or "none",
                     "yes" if verdict["passed"] else "NO"])
    return rows


def sweep_section(result) -> str:
    """The default robustness sweep, timed (two decoding workers at most)."""
    from shadowqr.verify.sweep import describe_window, sweep

    t = time.perf_counter()
    swept = sweep(result.mesh, result.report, workers=min(2, os.cpu_count() or 1))
    wall = time.perf_counter() - t
    times = swept["timings_s"]
    row = ["default", swept["render"]["renders"], swept["trials"], f"{times['render']:.1f}",
           f"{times['decode']:.1f}", f"{wall:.1f}", describe_window(swept["decode_window"])]
    return render("verify_sweep.md", {"table": table(SWEEP_HEADER, [row])})


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3, help="verify runs (default 3)")
    parser.add_argument("--sweep", action="store_true", help="also time the default sweep")
    args = parser.parse_args(argv)
    load = load_average()
    t = time.perf_counter()
    result = carved_box()
    embed_s = time.perf_counter() - t
    qr = result.report["qr"]
    text = render("verify.md", {
        "box": " x ".join(f"{c:g}" for c in BOX_MM), "version": qr["version"], "ecc": qr["ecc"],
        "module": qr["module_size_mm"], "text": repr(DEMO_TEXT), "spp": DEFAULT_SPP,
        "embed_s": f"{embed_s:.1f}", "machine": machine(load),
        "table": table(HEADER, verify_rows(result, args.repeat)),
        "cli_table": table(CLI_HEADER, cli_default_rows(result, args.repeat))})
    if args.sweep:
        text += sweep_section(result)
    print(text)
    path = write_result("verify.md", text)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
