"""What every benchmark shares: paths, the test models, running and timing ``embed``, number
formats, Markdown tables, the machine line, templates and writing results files."""
from __future__ import annotations

import argparse

import csv
import io
import os
import platform
import re
import string
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import trimesh

from benchmarks.mesh_depth import mesh_mean_depth
from shadowqr.data import bundled_model
from shadowqr.errors import UserError
from shadowqr.io.meshes import load_mesh
from shadowqr.pipeline import embed
from shadowqr.verify import verify_result

ROOT = Path(__file__).resolve().parents[1]
RESULTS = Path(__file__).parent / "results"
TEMPLATES = Path(__file__).parent / "templates"
#: The benchmark meshes (see ``data/SOURCES.md``) and the bunny bundled with the package.
DATA = ROOT / "data"
VASE = DATA / "vase_solid_gcf.off"
BUNNY = bundled_model()
#: The payload of the end-to-end tests (fits version 2 at ECC M).
TEXT = "https://example.com/p/42"


# -- test models -------------------------------------------------------------------------------


@dataclass(frozen=True)
class BenchModel:
    """A test model: its mesh (or path), the spot of the code, embed options and a label.

    ``spots`` gives another spot for the QR versions that do not fit at ``at``.
    """

    make: Callable[[], object]
    at: tuple
    options: dict = field(default_factory=dict)
    label: str = ""
    spots: dict = field(default_factory=dict)

    def spot(self, version: int) -> tuple:
        """The spot used for QR ``version``."""
        return tuple(self.spots.get(version, self.at))


def vase() -> trimesh.Trimesh:
    """The solid vase of ``data/`` scaled ×150 (78 × 150 × 78 mm)."""
    mesh = trimesh.load(VASE, force="mesh")
    mesh.apply_scale(150)
    return mesh


def thin_vase() -> trimesh.Trimesh:
    """A thin-walled vase (wall 2 mm, r = 50 mm, h = 100 mm), built by the tests' generator."""
    sys.path.insert(0, str(ROOT / "tests"))
    try:
        from shell_mesh import thin_vase as make
    finally:
        sys.path.remove(str(ROOT / "tests"))
    return make(wall_mm=2.0, radius_mm=50, amplitude_mm=0.0, height_mm=100)


def box() -> trimesh.Trimesh:
    return trimesh.creation.box((120, 120, 20))


def sphere() -> trimesh.Trimesh:
    return trimesh.creation.icosphere(subdivisions=6, radius=40)


def bunny() -> str:
    return str(BUNNY)


#: The second bunny spot: versions 4-6 do not fit at the first (the ear hides the code).
BUNNY_V4_AT = (7.8, -33.1, 123.9)
#: The models of ``bench_optimize`` and ``bench_lowlight``. Larger codes do not fit at the first
#: bunny and vase spots (the ear hides it, it folds over the rim): hence bunny_b and vase_12.
MODELS = {
    "box": BenchModel(box, (0.0, 0.0, 10.0), {}, "box 120×120×20 mm, 1.5 mm modules"),
    "sphere": BenchModel(sphere, (0.0, 0.0, 40.0), {"module_size_mm": 1.0},
                         "icosphere r = 40 mm, 1.0 mm modules"),
    "vase": BenchModel(vase, (0.0, 0.0, 38.955), {}, "vase ×150, 1.5 mm modules"),
    "bunny": BenchModel(bunny, (1.6, -25.3, 123.8), {"module_size_mm": 1.2},
                        "bunny, 1.2 mm modules"),
    "bunny_b": BenchModel(bunny, BUNNY_V4_AT, {"module_size_mm": 1.2},
                          "bunny, 1.2 mm modules, second spot"),
    "vase_12": BenchModel(vase, (0.0, 0.0, 38.955), {"module_size_mm": 1.2},
                          "vase ×150, 1.2 mm modules"),
}
#: The models of ``bench_suite``: the same spots, the bunny moving to its second spot for v4.
SUITE_MODELS = {
    "box": BenchModel(box, MODELS["box"].at, MODELS["box"].options,
                      "box 120×120×20 mm (the paper's Cube), 1.5 mm modules"),
    "sphere": BenchModel(sphere, MODELS["sphere"].at, MODELS["sphere"].options,
                         "icosphere (6 subdivisions) r = 40 mm, 1.0 mm modules"),
    "vase": BenchModel(vase, MODELS["vase"].at, MODELS["vase"].options,
                       "solid vase ×150, 1.5 mm modules"),
    "bunny": BenchModel(bunny, MODELS["bunny"].at, MODELS["bunny"].options,
                        "bunny, 1.2 mm modules", {4: BUNNY_V4_AT}),
    "thin vase": BenchModel(thin_vase, (50.0, 0.0, 50.0), {"module_size_mm": 1.0},
                            "thin-walled vase (wall 2 mm, r = 50 mm, h = 100 mm), 1.0 mm modules"),
}


def spot_text(at) -> str:
    """``(x, y, z)`` with the shortest exact numbers."""
    return f"({', '.join(f'{c:g}' for c in at)})"


# -- running and timing embed ------------------------------------------------------------------


@dataclass(frozen=True)
class TimedEmbed:
    """One ``embed`` call: its result (None if it raised), the exception, wall and CPU s."""

    result: object
    exception: Exception | None
    wall_s: float
    cpu_s: float

    @property
    def error(self) -> str:
        """'ErrorType: message', or '' for a run that succeeded."""
        exc = self.exception
        return "" if exc is None else f"{type(exc).__name__}: {exc}"


def time_embed(mesh, at, options: dict, catch=UserError) -> TimedEmbed:
    """Run ``embed(mesh, TEXT, at, **options)``; an exception of type ``catch`` is kept."""
    wall, cpu = time.perf_counter(), time.process_time()
    try:
        result, exception = embed(mesh, TEXT, at, **options), None
    except catch as exc:
        result, exception = None, exc
    return TimedEmbed(result, exception, time.perf_counter() - wall, time.process_time() - cpu)


class Runner:
    """Runs ``embed`` once per distinct setting of a model of ``MODELS`` and keeps the results
    (and failures); ``rows`` holds one CSV row per request, shared runs included."""

    def __init__(self):
        self.meshes: dict[str, object] = {}
        self.originals: dict[str, trimesh.Trimesh] = {}
        self.cache: dict[tuple, dict] = {}
        self.rows: list[dict] = []

    def mesh(self, name: str):
        if name not in self.meshes:
            self.meshes[name] = MODELS[name].make()
            self.originals[name] = load_mesh(self.meshes[name])
        return self.meshes[name]

    def run(self, section: str, name: str, *, at=None, repeat: int | None = None,
            verify: bool = False, **overrides) -> dict:
        """{'ok', 'report', 'images' (depth maps), 'error', 'wall_s', 'mesh_depth'} of one run
        (+ 'verify', the physically based check at the design light and ±2.5° with the
        path-traced ambient disparity against the uncarved model, if asked);
        ``repeat`` distinguishes deliberate repetitions from shared runs."""
        at = tuple(at or MODELS[name].at)
        options = {**MODELS[name].options, **overrides}
        key = (name, at, tuple(sorted(options.items())), repeat)
        if key in self.cache:
            entry = self.cache[key]
            self.rows.append(csv_row(section, name, at, options, entry, shared=True))
            return entry
        mesh = self.mesh(name)
        timed = time_embed(mesh, at, options)
        if timed.result is None:
            entry = {"ok": False, "error": timed.error, "wall_s": timed.wall_s}
        else:
            result = timed.result
            entry = {"ok": True, "report": result.report, "wall_s": timed.wall_s,
                     "mesh_depth": mesh_mean_depth(self.originals[name], result),
                     "images": {k: v for k, v in result.images.items()
                                if k.startswith("depth")}}
            if verify:
                verdict = verify_result(result, original_mesh=result.model.mesh)
                entry["verify"] = {"passed": verdict["passed"], "decoded": {
                    c["elevation_offset_deg"]: c["ok"] for c in verdict["conditions"]},
                    "ambient_disparity_pbr": verdict["ambient_disparity_pbr"],
                    "ambient_noise_floor": verdict["ambient_noise_floor"]}
        self.cache[key] = entry
        self.rows.append(csv_row(section, name, at, options, entry, shared=False))
        return entry


def csv_row(section: str, name: str, at, options: dict, entry: dict, shared: bool) -> dict:
    """The CSV row of one ``Runner`` request (a run's report numbers and D̄ measured on its
    mesh)."""
    row = {"section": section, "model": name, "at": " ".join(f"{c:g}" for c in at),
           "version": options.get("version"), "module_mm": options.get("module_size_mm", 1.5),
           "elevation_requested": options.get("light_elevation_deg") or "auto",
           "method_requested": options.get("method", "optimized"),
           "alpha": options.get("alpha", 0.5), "beta": options.get("beta", 0.5),
           "shared_run": shared, "ok": entry["ok"], "error": entry.get("error", ""),
           "wall_s": round(entry["wall_s"], 3)}
    if entry["ok"]:
        rep = entry["report"]
        m = rep["metrics"]
        row.update({"method": m["method"], "elevation_deg": rep["light"]["elevation_deg"],
                    "min_elevation_deg": rep["light"]["min_elevation_deg"]})
        for k in ("mean_depth_mm", "max_inward_mm", "max_outward_mm", "visual_disparity",
                  "symbol_contrast", "decoded", "flipped_modules", "compensated_modules"):
            row[k] = m[k]
        md = entry["mesh_depth"]
        row.update({"rotate_deg": rep.get("rotate_deg"),
                    "stage_initial_mean_depth_mm": m["stages"]["initial"]["mean_depth_mm"],
                    "mesh_mean_depth_mm": round(md["mean"], 5),
                    "mesh_mean_depth_10um_mm": round(md["mean_coarse"], 5),
                    "mesh_mean_depth_on_report_carved_mm": round(md["mean_reported"], 5),
                    "mesh_max_abs_dh_on_report_uncarved_mm": round(md["max_off_reported"], 5),
                    "mesh_carved_samples": md["carved_samples"],
                    "mesh_carved_samples_10um": md["coarse_samples"],
                    "mesh_max_inward_mm": round(md["max_in"], 5),
                    "mesh_max_outward_mm": round(md["max_out"], 5),
                    "mesh_rays_missed": md["missed"]})
        for k, v in rep["timings_s"].items():
            row[f"t_{k}"] = v
    return row


def timed(call: Callable[[], object]) -> tuple[object, float, float]:
    """``call()``, its wall and its CPU seconds (this process)."""
    wall, cpu = time.perf_counter(), time.process_time()
    out = call()
    return out, time.perf_counter() - wall, time.process_time() - cpu


# -- formatting --------------------------------------------------------------------------------


def f3(x) -> str:
    return f"{x:.3f}"


def seconds(x) -> str:
    """Seconds with two decimals, '—' for a stage that did not run."""
    return "—" if x is None else f"{x:.2f}"


def yes_no(x) -> str:
    return "—" if x is None else ("yes" if x else "no")


def short_error(msg: str) -> str:
    """An error message made safe for a Markdown table cell."""
    return msg.replace("|", "/")


def table_row(cells: list) -> str:
    """One line of a Markdown table."""
    return "| " + " | ".join(str(c) for c in cells) + " |"


def table(header: list[str], rows: list[list]) -> list[str]:
    """The lines of a Markdown table."""
    return [table_row(header), "|" + "---|" * len(header), *(table_row(r) for r in rows)]


def load_average() -> float:
    """The 1-minute load average: other work on the machine slows every timing."""
    return os.getloadavg()[0]


def machine(load: float, system: bool = True) -> str:
    """'Machine: …' (architecture, CPUs, the load at the start, Python, OS), without a full
    stop."""
    text = (f"Machine: {platform.machine()}, {os.cpu_count()} CPUs (1-minute load average "
            f"{load:.1f} at the start), Python {platform.python_version()}")
    return text + (f", {platform.system()} {platform.release()}" if system else "")


# -- results files -----------------------------------------------------------------------------


def pyplot():
    """matplotlib's pyplot on the file-only Agg backend (imported when a figure is drawn)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


_WHOLE_LINE = re.compile(r"\$\{(\w+)\}")


def render(template: str, fields: dict) -> str:
    """Fill ``templates/<template>`` with ``fields`` (``string.Template`` placeholders).

    A placeholder alone on its line whose value is a list of lines stands for those lines (none:
    the line goes).
    """
    out = []
    for line in (TEMPLATES / template).read_text(encoding="utf-8").split("\n"):
        whole = _WHOLE_LINE.fullmatch(line)
        if whole and isinstance(fields[whole[1]], list):
            out += fields[whole[1]]
        else:
            out.append(string.Template(line).substitute(fields))
    return "\n".join(out)


def write_result(name: str, text: str) -> Path:
    """Write ``results/<name>`` whole or not at all (through a temporary file)."""
    path = RESULTS / name
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", encoding="utf-8", newline="") as handle:
        handle.write(text)
    tmp.replace(path)
    return path


def model_parser(doc: str, models, spp: int = 16) -> argparse.ArgumentParser:
    """The command line of a benchmark over named models rendered at ``--spp``."""
    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    parser.add_argument("--models", nargs="+", default=list(models))
    parser.add_argument("--spp", type=int, default=spp)
    return parser


def write_table_page(name: str, title: str, doc: str, header: list[str], rows: list[list],
                     footer: str) -> Path:
    """``results/<name>``: a title, the benchmark's docstring after its first line, the table
    and a footer (what the marks mean, the machine, the run time)."""
    text = [f"# {title}", "", doc.split("\n\n", 1)[1].strip(), "", *table(header, rows), "",
            footer, ""]
    return write_result(name, "\n".join(text))


def write_csv(name: str, rows: list[dict]) -> Path:
    """``results/<name>``: one line per row, the columns in order of first appearance."""
    fields: list[str] = []
    for row in rows:
        fields += [k for k in row if k not in fields]
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=fields)
    writer.writeheader()
    writer.writerows(rows)
    return write_result(name, buffer.getvalue())
