"""How fast bad input is refused: each case as a fresh ``shadowqr`` process, wall time.

Run from the repository root::

    python -m benchmarks.bench_errors [--repeat 3]

Writes ``benchmarks/results/errors.md``: per case the median, minimum and maximum wall time
(interpreter start-up and imports included, as a user waits for them), the exit code and the
message. The oversized-code cases must answer within 3 s.
"""
from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import trimesh

from benchmarks.common import load_average, render, table, table_row, write_result

HEADER = ["case", "median s", "min–max s", "exit", "lines", "message"]


def _cases(folder: Path) -> list[tuple[str, list[str]]]:
    box = folder / "box.stl"
    trimesh.creation.box((80.0, 80.0, 20.0)).export(box)
    cube = folder / "cube.stl"
    trimesh.creation.box((20.0, 20.0, 20.0)).export(cube)
    notes = folder / "notes.stl"
    notes.write_text("shopping list\nmilk\n")
    out = str(folder / "o.stl")
    long_text = "x" * 2000
    return [
        ("module far too large (50 mm on an 80 mm box)",
         [str(box), "-o", out, "--text", "hello", "--at", "0,0,10", "--module-size", "50"]),
        ("2000-character payload at a point", [str(box), "-o", out, "--text", long_text,
                                               "--at", "0,0,10"]),
        ("2000-character payload, --at auto", [str(box), "-o", out, "--text", long_text,
                                               "--at", "auto"]),
        ("3000-character payload (no version holds it)",
         [str(box), "-o", out, "--text", "x" * 3000, "--at", "0,0,10"]),
        ("centre of a flat 20 mm cube face", [str(cube), "-o", out, "--text", "hello",
                                              "--at", "0,0,10"]),
        ("text file named .stl", [str(notes), "-o", out, "--text", "hello", "--at", "0,0,0"]),
        ("--light-elevation 95", [str(box), "-o", out, "--text", "hello", "--at", "0,0,10",
                                  "--light-elevation", "95"]),
    ]


def _time(argv: list[str], repeat: int) -> tuple[list[float], int, str]:
    times, code, message = [], None, ""
    for _ in range(repeat):
        start = time.perf_counter()
        done = subprocess.run([sys.executable, "-m", "shadowqr", "embed", *argv],
                              capture_output=True, text=True)
        times.append(time.perf_counter() - start)
        code, message = done.returncode, done.stderr.strip()
    return times, code, message


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3, help="runs per case (default 3)")
    args = parser.parse_args(argv)
    load = load_average()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for label, case in _cases(Path(tmp)):
            times, code, message = _time(case, args.repeat)
            lines = message.splitlines()
            shown = lines[-1].replace(tmp, "…").replace("|", "\\|") if lines else ""
            rows.append([label, f"{statistics.median(times):.2f}",
                         f"{min(times):.2f}–{max(times):.2f}", code, len(lines), shown])
            print(table_row(rows[-1]), flush=True)
    text = render("errors.md", {"repeat": args.repeat, "arch": platform.machine(),
                                "cpus": os.cpu_count(), "load": f"{load:.1f}",
                                "table": table(HEADER, rows)})
    path = write_result("errors.md", text)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
