"""Time the independent verifier (``shadowqr verify`` at its default settings) on a version-4
code carved into a box with 1.5 mm modules.

Run from the repository root::

    python -m benchmarks.bench_verify [--repeat 3] [--sweep]

Prints a Markdown table and writes it to ``benchmarks/results/verify.md``. The first run pays
for Mitsuba's start-up and JIT compilation; later runs show the steady state. ``--sweep`` also
times the full default robustness sweep (``shadowqr sweep``, 50 trials).
"""
from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

import trimesh

from shadowqr.cli.demo import DEMO_TEXT
from shadowqr.cli.verify import DEFAULT_SPP, verify_result
from shadowqr.pipeline import embed

RESULTS = Path(__file__).parent / "results" / "verify.md"
BOX_MM = (80.0, 80.0, 20.0)


def carved_box():
    return embed(trimesh.creation.box(BOX_MM), DEMO_TEXT, (0.0, 0.0, BOX_MM[2] / 2), version=4,
                 module_size_mm=1.5)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3, help="verify runs (default 3)")
    parser.add_argument("--sweep", action="store_true", help="also time the default sweep")
    args = parser.parse_args(argv)
    load = os.getloadavg()[0]  # other work on the machine slows every number below

    t = time.perf_counter()
    result = carved_box()
    embed_s = time.perf_counter() - t
    qr = result.report["qr"]
    rows = []
    for run in range(1, args.repeat + 1):
        t = time.perf_counter()
        verdict = verify_result(result, seed=0)
        wall = time.perf_counter() - t
        times = verdict["timings_s"]
        render = verdict["render"]
        rows.append(f"| verify #{run} | {render['variant']} | {render['spp']} | "
                    f"{render['resolution_px']}² | {render['faces']} | {times['setup']:.2f} | "
                    f"{times['render']:.2f} | {times['capture']:.2f} | {times['decode']:.2f} | "
                    f"{wall:.2f} | {'yes' if verdict['passed'] else 'NO'} |")
    lines = [
        "# Verify benchmark",
        "",
        f"Box {BOX_MM[0]:g} x {BOX_MM[1]:g} x {BOX_MM[2]:g} mm, QR version {qr['version']}-"
        f"{qr['ecc']}, {qr['module_size_mm']} mm modules, payload {DEMO_TEXT!r}; "
        f"`shadowqr verify` defaults: {DEFAULT_SPP} spp, light elevations design -2.5/0/+2.5°, "
        "ambient-only check, no original. "
        f"Embedding took {embed_s:.1f} s (not counted).",
        "",
        f"Machine: {platform.machine()}, {os.cpu_count()} CPUs (1-minute load average "
        f"{load:.1f} at the start), Python {platform.python_version()}, "
        f"{platform.system()} {platform.release()}.",
        "",
        "| run | Mitsuba variant | spp | image | faces | setup s | render s | capture s | "
        "decode s | total s | passed |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
        *rows,
    ]
    if args.sweep:
        from shadowqr.verify.sweep import describe_window, sweep

        t = time.perf_counter()
        swept = sweep(result.mesh, result.report, workers=min(2, os.cpu_count() or 1))
        wall = time.perf_counter() - t
        times = swept["timings_s"]
        window = swept["decode_window"]
        lines += ["", "Default robustness sweep (`shadowqr sweep`, 2 decoding workers); "
                      "'<=' / '>=' mark a decode window reaching the end of the swept +-6°.", "",
                  "| sweep | renders | trials | render s | decode s (CPU) | total s | "
                      "decode window |", "|---|---|---|---|---|---|---|",
                  f"| default | {swept['render']['renders']} | {swept['trials']} | "
                  f"{times['render']:.1f} | {times['decode']:.1f} | {wall:.1f} | "
                  f"{describe_window(window)} |"]
    text = "\n".join(lines) + "\n"
    print(text)
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(text, encoding="utf-8")
    print(f"wrote {RESULTS}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
