"""Placement coverage: ``shadowqr embed MESH --at auto --module-size auto`` on every closed
model of 60 mm or more in a mesh folder and on the benchmark set, then ``shadowqr verify``
(design light only) on each part that was carved.

Run from the repository root::

    python -m benchmarks.bench_coverage [--meshes DIR] [--label after] [--out DIR]

Which files: every closed mesh in ``--meshes`` (default ``/work/shared/meshes``) whose longest
side is at least 60 mm; a unit-scale file (longest side under 10 units: not drawn in mm) is
given the ``--scale`` that makes its longest side 100 mm; smaller mm parts and open meshes are
skipped (the table says which and why). The benchmark set is the bundled bunny and the meshes
of ``benchmarks.common.MODELS``.

Each run goes through the command line in a fresh process of the same ``shadowqr`` this
benchmark imported (so a checkout of older code can be measured with ``PYTHONPATH``). Its rows
are stored under ``--label`` in ``coverage.json`` (other labels' rows are kept) and
``coverage.md`` is rendered from every label.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import shadowqr
from benchmarks import common
from benchmarks.common import BUNNY, MODELS, load_average, machine, table
from shadowqr.io.meshes import load_mesh

MESHES = Path("/work/shared/meshes")
PAYLOAD = "https://example.com/p/000042"
MIN_SIDE_MM = 60.0
UNIT_SCALE_BELOW = 10.0
UNIT_TARGET_MM = 100.0
SUFFIXES = (".stl", ".obj", ".off", ".ply", ".3mf")
VERIFY_ARGS = ["--elevation-offsets", "0", "--azimuth-offsets", "none", "--tilts", "none",
               "--side-tilts", "none"]
HEADER = ["model", "label", "result", "spot (mm)", "module mm", "version", "elev °",
          "D̄ mm", "embed s", "verify (design light)"]


def choose(folder: Path) -> tuple[list[dict], list[str]]:
    """The meshes to run, ``{'name', 'path', 'scale', 'note'}``, and one line per skipped file."""
    cases, skipped = [], []
    for path in sorted(p for p in folder.iterdir() if p.suffix.lower() in SUFFIXES):
        mesh = load_mesh(path)
        longest = float(mesh.extents.max())
        if not mesh.is_watertight:
            skipped.append(f"{path.name}: not closed")
            continue
        scale = 1.0
        if longest < UNIT_SCALE_BELOW:
            scale = UNIT_TARGET_MM / longest
        elif longest < MIN_SIDE_MM:
            skipped.append(f"{path.name}: {longest:.0f} mm, below {MIN_SIDE_MM:.0f} mm")
            continue
        note = f"{longest * scale:.0f} mm" + (f", --scale {scale:.4g}" if scale != 1 else "")
        cases.append({"name": path.name, "path": str(path), "scale": scale, "note": note})
    return cases, skipped


def benchmark_set(work: Path) -> list[dict]:
    """The bundled bunny and each distinct mesh of ``MODELS``, exported to ``work``."""
    cases = [{"name": "bench: bundled bunny", "path": str(BUNNY), "scale": 1.0,
              "note": "src/shadowqr/data/bunny.ply"}]
    seen = {common.bunny}
    for name, model in MODELS.items():
        if model.make in seen:
            continue
        seen.add(model.make)
        path = work / f"{name}.stl"
        mesh = model.make()
        mesh.export(path)
        cases.append({"name": f"bench: {name}", "path": str(path), "scale": 1.0,
                      "note": f"{mesh.extents.max():.0f} mm ({model.make.__name__}())"})
    return cases


def _cli(args: list[str]) -> tuple[int, str, float]:
    """Run ``python -m shadowqr ARGS`` with this process's shadowqr: exit code, stderr,
    wall seconds."""
    env = dict(os.environ, PYTHONPATH=str(Path(shadowqr.__file__).resolve().parents[1]))
    start = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "shadowqr", *args], env=env,
                          capture_output=True, text=True)
    return done.returncode, done.stderr, time.perf_counter() - start


def _error_line(code: int, stderr: str) -> str:
    lines = [line for line in stderr.strip().splitlines() if line.strip()]
    errors = [line for line in lines if line.startswith("shadowqr: ")
              and "error" in line.split(":")[1]]
    last = (errors or lines or ["(no message)"])[-1]
    return f"exit {code}: {last}" + (f" [{len(lines)} stderr lines]" if not errors else "")


def run_case(case: dict, work: Path, verify: bool) -> dict:
    """One model: embed at auto/auto, then verify at the design light."""
    out = work / (Path(case["name"].replace("bench: ", "bench_")).stem + ".stl")
    args = ["embed", case["path"], "-o", str(out), "--text", PAYLOAD, "--at", "auto",
            "--module-size", "auto", "--overwrite"]
    if case["scale"] != 1.0:
        args += ["--scale", repr(case["scale"])]
    code, stderr, seconds = _cli(args)
    row = {"model": case["name"], "note": case["note"], "exit": code,
           "embed_s": round(seconds, 1)}
    if code != 0:
        row["error"] = _error_line(code, stderr)
        return row
    report = json.loads(Path(str(out) + ".report.json").read_text())
    placement = report.get("placement", {})
    row.update(at=[round(c, 1) for c in placement.get("at", report["frame"]["origin"])],
               module_size_mm=report["qr"]["module_size_mm"],
               version=f"{report['qr']['version']}-{report['qr']['ecc']}",
               elevation_deg=round(report["light"]["elevation_deg"], 1),
               mean_depth_mm=round(report["metrics"]["mean_depth_mm"], 3),
               decoded=report["metrics"]["decoded"],
               warnings=[w for w in report.get("warnings", []) if "module size" in w])
    if verify:
        code, stderr, seconds = _cli(["verify", str(out), "--report", str(out) + ".report.json",
                                      "--out", str(work / (out.stem + ".verify")), "--overwrite",
                                      *VERIFY_ARGS])
        verdict_path = work / (out.stem + ".verify") / "verdict.json"
        if verdict_path.exists():
            verdict = json.loads(verdict_path.read_text())
            row["verify"] = "PASSED" if verdict["passed"] else f"FAILED: {verdict['reason']}"
        else:
            row["verify"] = _error_line(code, stderr)
        row["verify_s"] = round(seconds, 1)
    return row


def cells(row: dict, label: str) -> list:
    name = f"{row['model']} ({row['note']})"
    if "error" in row:
        return [name, label, row["error"], "-", "-", "-", "-", "-", f"{row['embed_s']:.1f}", "-"]
    at = "(" + ", ".join(f"{c:.1f}" for c in row["at"]) + ")"
    return [name, label, "spot", at, f"{row['module_size_mm']:g}", row["version"],
            f"{row['elevation_deg']:.1f}", f"{row['mean_depth_mm']:.3f}",
            f"{row['embed_s']:.1f}", row.get("verify", "-")]


def render(results: dict) -> str:
    """coverage.md from every label's rows, each model's labels together."""
    labels = list(results)
    order = []
    for label in labels:
        order += [r["model"] for r in results[label]["rows"] if r["model"] not in order]
    rows = [cells(r, label) for model in order for label in labels
            for r in results[label]["rows"] if r["model"] == model]
    lines = ["# Placement coverage", "",
             f"`shadowqr embed MESH --at auto --module-size auto --text {PAYLOAD}`, then "
             "`shadowqr verify` at the design light only (the light that decides). "
             "`python -m benchmarks.bench_coverage` (`--meshes DIR`, `--label NAME`).", ""]
    for label in labels:
        run = results[label]
        found = [r for r in run["rows"] if "error" not in r]
        passed = [r for r in found if r.get("verify") == "PASSED"]
        lines += [f"- **{label}**: {len(found)} of {len(run['rows'])} models got a spot, "
                  f"{len(passed)} passed verify; shadowqr from `{run['shadowqr']}`; meshes "
                  f"from `{run['meshes']}`: {', '.join(run['used'])}; skipped: "
                  f"{'; '.join(run['skipped']) or 'none'}. {run['machine']}."]
    lines += ["", *table(HEADER, rows), "",
              "D̄ is the report's mean carving depth; embed s is the wall time of the whole "
              "command (process start, search, carving, checks, writing) on a shared 2-core "
              "machine."]
    return "\n".join(lines) + "\n"


def _write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(path)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--meshes", type=Path, default=MESHES, help=f"default {MESHES}")
    parser.add_argument("--label", default="after")
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results")
    parser.add_argument("--only", default=None, help="run only models whose name has this")
    parser.add_argument("--no-verify", action="store_true")
    args = parser.parse_args(argv)
    print(f"shadowqr from {shadowqr.__file__}", flush=True)
    load = load_average()
    with tempfile.TemporaryDirectory(prefix="coverage-") as tmp:
        work = Path(tmp)
        cases, skipped = choose(args.meshes)
        cases += benchmark_set(work)
        if args.only:
            cases = [c for c in cases if args.only in c["name"]]
        rows = []
        for case in cases:
            rows.append(run_case(case, work, not args.no_verify))
            print(rows[-1], flush=True)
    json_path = args.out / "coverage.json"
    results = json.loads(json_path.read_text()) if json_path.exists() else {}
    results[args.label] = {"shadowqr": str(Path(shadowqr.__file__).resolve().parent),
                           "meshes": str(args.meshes), "used": [c["name"] for c in cases],
                           "skipped": skipped, "machine": machine(load), "rows": rows}
    args.out.mkdir(parents=True, exist_ok=True)
    _write(json_path, json.dumps(results, indent=1, ensure_ascii=False) + "\n")
    _write(args.out / "coverage.md", render(results))
    print(render(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
