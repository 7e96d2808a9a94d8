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
import statistics

from benchmarks.common import (BUNNY, RESULTS, TEXT, load_average, machine, render, table,
                               table_row, timed, write_result)
from shadowqr.config import Options
from shadowqr.io.meshes import load_mesh
from shadowqr.pipeline import embed
from shadowqr.placement import (find_spots, largest_module_size, preview_spots,
                                resolve_auto, resolve_auto_at)

CONFIGS = [(2, 1.2), (2, 1.5), (3, 1.2), (3, 1.5)]
PREVIEW = (2, 1.2)
HEADER = ["version", "module mm", "region mm", "wall s (min)", "wall s (median)", "CPU s",
          "best at", "min elev °", "azimuth °", "pred. D̄ mm", "score",
          "embed: decodes; elev; D̄"]


def _repeated(call, repeat: int):
    """The last result of ``repeat`` calls, with every wall and CPU time."""
    walls, cpus, out = [], [], None
    for _ in range(repeat):
        out, wall, cpu = timed(call)
        walls.append(wall)
        cpus.append(cpu)
    return out, walls, cpus


def _point(at) -> str:
    return f"({', '.join(f'{c:.1f}' for c in at)})"


def _check(bunny, at, options: Options) -> str:
    """Embed at the spot found: decoded; the minimal elevation; D̄ initial / final."""
    report = embed(bunny, TEXT, at, options).report
    m = report["metrics"]
    return (f"{'yes' if m['decoded'] else 'NO'}; "
            f"{report['light']['min_elevation_deg']:.1f}°, "
            f"D̄ {m['stages']['initial']['mean_depth_mm']:.2f} / "
            f"{m['mean_depth_mm']:.2f} mm")


def search_rows(bunny, repeat: int, check: bool) -> tuple[list[list], list]:
    """One row per (version, module size) of CONFIGS, and the spots of the PREVIEW search."""
    rows, previewed = [], None
    for version, module in CONFIGS:
        options = Options(version=version, module_size_mm=module)
        spots, walls, cpus = _repeated(lambda: find_spots(bunny, TEXT, options=options), repeat)
        best = spots[0]
        if (version, module) == PREVIEW:
            previewed = spots
        checked = _check(bunny, best["at"], options) if check else "-"
        rows.append([version, module, f"{best['region_size_mm']:.1f}",
                     f"{min(walls):.2f}", f"{statistics.median(walls):.2f}", f"{min(cpus):.2f}",
                     _point(best["at"]), f"{best['min_elevation_deg']:.1f}",
                     f"{best['azimuth_deg']:.0f}", f"{best['predicted_mean_depth_mm']:.2f}",
                     f"{best['score']:.1f}", checked])
        print(table_row(rows[-1]), flush=True)
    return rows, previewed


def auto_lines(bunny) -> dict:
    """The '--at auto' and '--module-size auto' paths, timed once each (template fields)."""
    options = Options(**dict(zip(("version", "module_size_mm"), PREVIEW)))
    (at, spot), wall, cpu = timed(lambda: resolve_auto_at(bunny, TEXT, options))
    auto_at = (f"`resolve_auto_at` (the `--at auto` path, version {PREVIEW[0]}, "
               f"{PREVIEW[1]} mm): {wall:.2f} s wall, {cpu:.2f} s CPU; spot "
               f"{_point(at)}, {spot['min_elevation_deg']:.1f}°.")
    (size, info), wall, cpu = timed(
        lambda: largest_module_size(bunny, TEXT, at, Options(version=PREVIEW[0])))
    auto_size = (f"`largest_module_size` (`--module-size auto`) at that spot: {size:g} mm in "
                 f"{wall:.2f} s wall ({len(info['tried'])} sizes tried: "
                 f"{', '.join(f'{t[0]:g}' for t in info['tried'])}); the next size up: "
                 f"{info['limit']}.")
    (at2, chosen, _, _), wall, cpu = timed(
        lambda: resolve_auto(bunny, TEXT, Options(version=PREVIEW[0]), module_size_auto=True))
    auto_both = (f"`resolve_auto` (`--at auto --module-size auto`, version {PREVIEW[0]}): "
                 f"{wall:.2f} s wall, {cpu:.2f} s CPU; spot "
                 f"{_point(at2)}, {chosen.module_size_mm:g} mm modules.")
    print(auto_at, auto_size, auto_both, sep="\n", flush=True)
    return {"auto_at": auto_at, "auto_size": auto_size, "auto_both": auto_both}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=1, help="searches per case (default 1)")
    parser.add_argument("--no-embed", action="store_true",
                        help="skip embedding the best spots (timing only)")
    args = parser.parse_args(argv)
    load = load_average()
    bunny = load_mesh(BUNNY)
    rows, previewed = search_rows(bunny, args.repeat, not args.no_embed)
    fields = auto_lines(bunny)
    RESULTS.mkdir(parents=True, exist_ok=True)
    png = RESULTS / "place_bunny.png"
    preview_spots(bunny, previewed, png)
    fields.update(faces=len(bunny.faces), text=repr(TEXT), repeat=args.repeat,
                  machine=machine(load), table=table(HEADER, rows), png=png.name,
                  preview_version=PREVIEW[0], preview_module=PREVIEW[1])
    text = render("place.md", fields)
    write_result("place.md", text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
