"""The reported light windows by bisection against a walk: ``python -m benchmarks.bench_windows``.

The report's elevation and azimuth windows (``light.predicted_window_deg``,
``light.predicted_azimuth_window_deg``) are found by bisection over the 0.5° (elevation) and 2°
(azimuth) steps, which assumes a code that reads with the lamp further off reads with it nearer.
Each case is carved twice, once as shipped and once with the windows walked outward step by step
until the first failure (what the report did before); the carving is the same, so any difference
is the bisection passing a gap. The time is the report's ``window`` stage. About 4 min on 2 cores.
"""
from __future__ import annotations

import argparse
import time
from unittest import mock

import shadowqr
from benchmarks.bench_print import request
from benchmarks.common import load_average, machine, write_table_page
from shadowqr.carving import judge as judge_module
from shadowqr.errors import UserError

#: (model, light elevation or None for the automatic one)
CASES = (("demo", None), ("demo", 30.0), ("demo", 40.0), ("box", None), ("sphere", None),
         ("vase", None), ("bunny", None), ("thin vase", None))
HEADER = ["model", "lamp (°)", "elevation window, bisection / walk (°)",
          "azimuth window, bisection / walk (°)", "same", "window stage, bisection / walk (s)"]


def walked_window(decodes_at, elevation, step=judge_module.WINDOW_STEP_DEG,
                  reach=judge_module.WINDOW_REACH_DEG, limits=(0.5, 89.0)) -> list[float]:
    """The window walked outward step by step until the first failure each way."""
    bounds = []
    for sign in (-1.0, 1.0):
        last = elevation
        for k in range(1, int(round(reach / step)) + 1):
            e = elevation + sign * k * step
            if not limits[0] <= e <= limits[1] or not decodes_at(e):
                break
            last = e
        bounds.append(round(float(last), 4))
    return bounds


def windows_of(model: str, elevation: float | None, walk: bool) -> tuple:
    mesh, text, at, options = request(model)
    if elevation is not None:
        options = {**options, "light_elevation_deg": elevation}
    patch = mock.patch.object(judge_module, "decode_window", walked_window) if walk \
        else mock.patch.object(judge_module, "decode_window", judge_module.decode_window)
    with patch:
        report = shadowqr.embed(mesh, text, at=at, **options).report
    light = report["light"]
    return (light["elevation_deg"], light["predicted_window_deg"],
            light["predicted_azimuth_window_deg"], report["timings_s"].get("window", 0.0))


def row_for(model: str, elevation: float | None) -> tuple[list, bool]:
    try:
        lamp, e_bis, a_bis, t_bis = windows_of(model, elevation, walk=False)
        _, e_walk, a_walk, t_walk = windows_of(model, elevation, walk=True)
    except UserError as exc:
        return [model, "—" if elevation is None else f"{elevation:g}", "refused", "refused",
                "—", str(exc).split(";")[0][:60]], True
    same = e_bis == e_walk and a_bis == a_walk
    span = lambda w: "—" if w is None else f"{w[0]:g} to {w[1]:g}"
    return [model, f"{lamp:.1f}", f"{span(e_bis)} / {span(e_walk)}",
            f"{span(a_bis)} / {span(a_walk)}", "yes" if same else "**no**",
            f"{t_bis:.2f} / {t_walk:.2f}"], same


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.parse_args(argv)
    t0, load = time.perf_counter(), load_average()
    runs = [row_for(model, elevation) for model, elevation in CASES]
    wall = time.perf_counter() - t0
    same = sum(r[1] for r in runs)
    footer = (f"{same} of {len(runs)} cases give the same windows. {machine(load)}; "
              f"{wall / 60:.1f} min. Run: `python -m benchmarks.bench_windows`.")
    path = write_table_page("windows.md", "Light windows: bisection against a walk", __doc__,
                            HEADER, [r[0] for r in runs], footer)
    print(f"wrote {path}: {same}/{len(runs)} the same")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
