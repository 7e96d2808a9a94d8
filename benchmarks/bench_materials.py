"""Simulator and path tracer across materials: ``python -m benchmarks.bench_materials``.

For each model (the flat box, the demo bunny), a carving made for each material of
``MATERIALS`` (matte albedo 0.15-0.9 and the glossy white PLA), and the carving made for
resin-grey rendered in every material: does the simulator read the code with the light −2.5°,
0 and +2.5° off the design elevation, and does ``verify`` (Mitsuba, the report's material)?
Writes ``results/materials.md`` and ``results/materials.json``.
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np
import trimesh

from benchmarks.common import RESULTS, TEXT, load_average, machine, short_error, table
from shadowqr import embed
from shadowqr.errors import UserError
from shadowqr.fabrication.materials import material
from shadowqr.simulate.materials import reads_in_material
from shadowqr.verify import run_verification
from shadowqr.verify.grade import intended_symbol
from shadowqr.verify.render import RenderSettings, rotate_light
from benchmarks.bench_agreement import OFFSETS, mark, simulated, write_atomic

MATERIALS = ("0.15", "resin-grey", "0.6", "0.8", "0.9", "pla-white")
BASE = "resin-grey"
SETTINGS = RenderSettings(px_per_module=5.0, spp=32)
HEADER = ["model", "carved for", "rendered in", "mean depth (mm)", "simulated −2.5 / 0 / +2.5",
          "path-traced −2.5 / 0 / +2.5", "photo contrast 0", "agree"]


def models() -> dict:
    from shadowqr.data import DEMO_AT, DEMO_OPTIONS, bundled_model
    box = trimesh.creation.box((80.0, 80.0, 20.0))
    return {"box v2": (box, (0.0, 0.0, 10.0), {"version": 2}),
            "box v4": (box, (0.0, 0.0, 10.0), {"version": 4}),
            "demo": (bundled_model(), DEMO_AT, {k: v for k, v in DEMO_OPTIONS.items()
                                                 if k != "material"})}


def plan_dark(report: dict, grid) -> np.ndarray:
    """The carving's colours (the symbol's, with the optimiser's flips)."""
    dark = grid.dark.copy()
    for r, c in report.get("optimization", {}).get("flipped", []):
        dark[r, c] = ~dark[r, c]
    return dark


def simulated_in(result, rendered: str, flat: bool) -> dict:
    """{offset: reads} of the simulator on the carving's heights in another material (flat
    models only: the original heights are 0 there), None where unknown."""
    report = result.report
    if not flat:
        return {o: None for o in OFFSETS}
    frame, light = report["frame"], report["light"]
    axes = np.array([frame["u"], frame["v"], frame["normal"]], dtype=float)
    lights = [axes @ rotate_light(light["direction"], frame["normal"], o) for o in OFFSETS]
    grid = intended_symbol(report)
    depth = result.images["depth"]
    s = report["options"]["samples_per_module"]
    reads = reads_in_material(np.zeros_like(depth), depth, report["qr"]["module_size_mm"] / s,
                              s, lights, grid, material(rendered),
                              intended_dark=plan_dark(report, grid))
    return dict(zip(OFFSETS, reads))


def path_traced(result, rendered: str) -> dict:
    report = {**result.report, "material": material(rendered).to_dict()}
    verdict = run_verification(result.mesh, report, elevation_offsets_deg=OFFSETS,
                               with_ambient_check=False, spp=SETTINGS.spp,
                               settings=SETTINGS).verdict
    return {c["elevation_offset_deg"]: c for c in verdict["conditions"]}


def row(name: str, result, carved: str, rendered: str) -> dict:
    report = result.report
    e = report["light"]["elevation_deg"]
    if carved == rendered:
        sim = simulated(report["light"]["predicted_window_deg"], e)
    else:
        sim = simulated_in(result, rendered, name.startswith("box"))
    pbr = path_traced(result, rendered)
    return {"model": name, "carved": carved, "rendered": rendered, "elevation_deg": e,
            "mean_depth_mm": report["metrics"]["mean_depth_mm"],
            "simulated": {str(o): sim[o] for o in OFFSETS},
            "path_traced": {str(o): pbr[o]["ok"] for o in OFFSETS},
            "contrast": round(pbr[0.0]["contrast"], 3)}


def cells(r: dict) -> list:
    if "error" in r:
        return [r["model"], r["carved"], "—", "—", f"embed fails: {r['error']}", "", "", ""]
    keys = [str(o) for o in OFFSETS]
    sim, pbr = r["simulated"], r["path_traced"]
    agree = [mark(sim[k] == pbr[k]) if sim[k] is not None else "—" for k in keys]
    return [r["model"], r["carved"], r["rendered"], f"{r['mean_depth_mm']:.3f}",
            " ".join(mark(sim[k]) for k in keys), " ".join(mark(pbr[k]) for k in keys),
            f"{r['contrast']:.3f}", " ".join(agree)]


def write(rows: list, wall: float, load, out) -> None:
    pairs = [(r["simulated"][k], r["path_traced"][k]) for r in rows if "error" not in r
             for k in r["simulated"] if r["simulated"][k] is not None]
    agree = sum(a == b for a, b in pairs)
    text = ["# Simulator and path tracer across materials", "",
            f"`python -m benchmarks.bench_materials`; {machine(load, system=False)}; "
            f"{wall:.0f} s wall. Payload {TEXT!r}; verify at {SETTINGS.px_per_module:g} px "
            f"per module, {SETTINGS.spp} spp, the report's material (matte: Mitsuba diffuse; "
            "pla-white: roughplastic GGX α 0.15, IOR 1.46).", "",
            f"Agreement: {agree} of {len(pairs)} verdicts "
            f"({100.0 * agree / max(1, len(pairs)):.0f} %).", "",
            *table(HEADER, [cells(r) for r in rows]), ""]
    write_atomic(out / "materials.md", "\n".join(text))
    write_atomic(out / "materials.json", json.dumps(rows, indent=1) + "\n")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", nargs="+", default=["box v2", "demo"])
    parser.add_argument("--materials", nargs="+", default=list(MATERIALS))
    parser.add_argument("--out", type=__import__("pathlib").Path, default=RESULTS)
    args = parser.parse_args(argv)
    load, t0 = load_average(), time.perf_counter()
    rows = []
    for name in args.models:
        mesh, at, options = models()[name]
        for carved in args.materials:
            try:
                result = embed(mesh, TEXT, at, **{**options, "material": carved})
            except UserError as error:  # no plan reads in the simulator: a row of its own
                rows.append({"model": name, "carved": carved, "error": short_error(error)})
                print(json.dumps(rows[-1]), flush=True)
                continue
            rendered_in = args.materials if carved == BASE else [carved]
            for rendered in rendered_in:
                rows.append(row(name, result, carved, rendered))
                print(json.dumps(rows[-1]), flush=True)
                write(rows, time.perf_counter() - t0, load, args.out)
    write(rows, time.perf_counter() - t0, load, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
