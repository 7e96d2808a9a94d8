"""Time the automatic placement search (``shadowqr place`` / ``placement.find_spots``) on the
bundled 200 mm bunny for version 2 and 3 codes with 1.2 and 1.5 mm modules, and check each best
spot with a real ``embed``.

Run from the repository root::

    python -m benchmarks.bench_place [--repeat 3] [--no-embed]

Prints a Markdown table and writes it to ``benchmarks/results/place.md``, with the candidate
preview of the version-2, 1.2 mm search in ``benchmarks/results/place_bunny.png``. Wall time is
what a user waits; CPU time is this process alone (the search is single-threaded), which is the
fairer number when other work shares the machine (see the load average).
"""
from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from pathlib import Path

from shadowqr.config import Options
from shadowqr.io.meshes import load_mesh
from shadowqr.pipeline import embed
from shadowqr.placement.search import (find_spots, largest_module_size, preview_spots,
                                       resolve_auto, resolve_auto_at)

RESULTS = Path(__file__).parent / "results"
#: The payload of the end-to-end tests (fits version 2 at ECC M).
TEXT = "https://example.com/p/42"
CONFIGS = [(2, 1.2), (2, 1.5), (3, 1.2), (3, 1.5)]
PREVIEW = (2, 1.2)


def _bunny():
    from importlib import resources
    return load_mesh(Path(str(resources.files("shadowqr") / "data" / "bunny.ply")))


def _timed(call, repeat: int):
    walls, cpus, out = [], [], None
    for _ in range(repeat):
        w, c = time.perf_counter(), time.process_time()
        out = call()
        walls.append(time.perf_counter() - w)
        cpus.append(time.process_time() - c)
    return out, walls, cpus


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=1, help="searches per case (default 1)")
    parser.add_argument("--no-embed", action="store_true",
                        help="skip embedding the best spots (timing only)")
    args = parser.parse_args(argv)
    load = os.getloadavg()[0]  # other work on the machine slows every number below
    bunny = _bunny()
    rows, previewed = [], None
    for version, module in CONFIGS:
        options = Options(version=version, module_size_mm=module)
        spots, walls, cpus = _timed(lambda: find_spots(bunny, TEXT, options=options),
                                    args.repeat)
        best = spots[0]
        if (version, module) == PREVIEW:
            previewed = spots
        checked = "-"
        if not args.no_embed:
            report = embed(bunny, TEXT, best["at"], options).report
            m = report["metrics"]
            checked = (f"{'yes' if m['decoded'] else 'NO'}; "
                       f"{report['light']['min_elevation_deg']:.1f}°, "
                       f"D̄ {m['stages']['initial']['mean_depth_mm']:.2f} / "
                       f"{m['mean_depth_mm']:.2f} mm")
        at = ", ".join(f"{c:.1f}" for c in best["at"])
        rows.append(f"| {version} | {module} | {best['region_size_mm']:.1f} | "
                    f"{min(walls):.2f} | {statistics.median(walls):.2f} | {min(cpus):.2f} | "
                    f"({at}) | {best['min_elevation_deg']:.1f} | {best['azimuth_deg']:.0f} | "
                    f"{best['predicted_mean_depth_mm']:.2f} | {best['score']:.1f} | {checked} |")
        print(rows[-1], flush=True)
    options = Options(**dict(zip(("version", "module_size_mm"), PREVIEW)))
    (at, spot), walls, cpus = _timed(lambda: resolve_auto_at(bunny, TEXT, options), 1)
    auto_row = (f"`resolve_auto_at` (the `--at auto` path, version {PREVIEW[0]}, "
                f"{PREVIEW[1]} mm): {walls[0]:.2f} s wall, {cpus[0]:.2f} s CPU; spot "
                f"({', '.join(f'{c:.1f}' for c in at)}), {spot['min_elevation_deg']:.1f}°.")
    (size, info), walls, cpus = _timed(
        lambda: largest_module_size(bunny, TEXT, at, Options(version=PREVIEW[0])), 1)
    size_row = (f"`largest_module_size` (`--module-size auto`) at that spot: {size:g} mm in "
                f"{walls[0]:.2f} s wall ({len(info['tried'])} sizes tried: "
                f"{', '.join(f'{t[0]:g}' for t in info['tried'])}); the next size up: "
                f"{info['limit']}.")
    (at2, chosen, _, _), walls, cpus = _timed(
        lambda: resolve_auto(bunny, TEXT, Options(version=PREVIEW[0]), module_size_auto=True),
        1)
    both_row = (f"`resolve_auto` (`--at auto --module-size auto`, version {PREVIEW[0]}): "
                f"{walls[0]:.2f} s wall, {cpus[0]:.2f} s CPU; spot "
                f"({', '.join(f'{c:.1f}' for c in at2)}), {chosen.module_size_mm:g} mm modules.")
    print(auto_row, size_row, both_row, sep="\n", flush=True)
    RESULTS.mkdir(parents=True, exist_ok=True)
    png = RESULTS / "place_bunny.png"
    preview_spots(bunny, previewed, png)
    lines = [
        "# Placement benchmark",
        "",
        f"`find_spots` on the bundled bunny (200 mm, {len(bunny.faces)} faces), payload "
        f"{TEXT!r}, ECC M, default options (300 candidates, 5 spots, local search on), "
        f"{args.repeat} run(s) a case. The last column embeds the best spot with the default "
        "(optimized) method: decoded; minimal elevation embed found; mean depth of the initial / "
        "final carving.",
        "",
        f"Machine: {platform.machine()}, {os.cpu_count()} CPUs (1-minute load average "
        f"{load:.1f} at the start), Python {platform.python_version()}, "
        f"{platform.system()} {platform.release()}.",
        "",
        "| version | module mm | region mm | wall s (min) | wall s (median) | CPU s | best at "
        "| min elev ° | azimuth ° | pred. D̄ mm | score | embed: decodes; elev; D̄ |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
        *rows,
        "",
        auto_row,
        "",
        size_row,
        "",
        both_row,
        "",
        f"Preview of the version {PREVIEW[0]}, {PREVIEW[1]} mm spots: `{png.name}`.",
    ]
    text = "\n".join(lines) + "\n"
    (RESULTS / "place.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
