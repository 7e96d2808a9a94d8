"""The files of an embed result: the mesh, its report, the previews and the scan guide,
assembled here for every face (``shadowqr embed`` and ``demo``, ``shadowqr.batch``, the browser
app), so that they write the same bytes for the same request.

``files`` says what there is to write, each file's bytes or a function making them (a face
that shows a result before every picture is drawn makes the rest on demand); ``write`` writes
them all or nothing (``io.outputs.write_files``). The scan guide is drawn on the carved mesh:
under the lamp the code shows in the guide's views as it will on the print.
"""
from __future__ import annotations

import json
from functools import partial
from pathlib import Path, PurePath
from typing import Callable, Iterable

from .guide.figure import scan_guide_png
from .io.meshes import mesh_bytes
from .io.outputs import write_files
from .io.previews import SCAN_GUIDE, preview_makers

#: The previews a face that shows only the pictures (the browser app) needs at once.
GREY_PREVIEWS = ("U.png", "Qa.png", "Qad.png")


def report_bytes(report: dict) -> bytes:
    """The report as report.json holds it."""
    return (json.dumps(report, indent=2) + "\n").encode()


def guide_png(result) -> bytes:
    """``scan_guide.png`` of ``result``: drawn on the carved mesh."""
    return scan_guide_png(result.mesh, result.report)


def files(result, mesh: PurePath, report: PurePath, preview_dir: PurePath | None = None, *,
          also: Iterable[str] = (), input_path: str | None = None,
          annotate: Callable[[dict, bytes], None] | None = None) -> dict:
    """Every output of ``result``, path -> bytes or a function making them: the mesh in the
    format of ``mesh``'s extension (and in each of ``also``, e.g. ``('.3mf',)``, beside it,
    made on demand), the report at ``report`` and, with ``preview_dir``, the previews and the
    scan guide there (the grey ones at once, the plots on demand). The report's ``outputs``
    (and ``input.path``, when given) are filled in first, so the report lists them;
    ``annotate(report, mesh_bytes)`` adds a face's own keys (a batch's ``batch`` block)."""
    mesh, report_path = PurePath(mesh), PurePath(report)
    out = {mesh: mesh_bytes(result.mesh, mesh.suffix)}
    for suffix in also:
        out[mesh.with_suffix(suffix)] = partial(mesh_bytes, result.mesh, suffix)
    previews = {} if preview_dir is None else _previews(result)
    document = result.report
    if input_path is not None:
        document["input"]["path"] = str(input_path)
    document["outputs"] = {"mesh": str(mesh), "report": str(report_path)}
    if preview_dir is not None:
        out.update({PurePath(preview_dir) / name: make for name, make in previews.items()})
        document["outputs"]["preview_dir"] = str(preview_dir)
        document["outputs"]["previews"] = list(previews)
    if annotate is not None:
        annotate(document, out[mesh])
    out[report_path] = report_bytes(document)
    return out


def write(result, mesh, report=None, preview_dir=None, *, overwrite: bool = False,
          inputs: Iterable = (), input_path: str | None = None) -> dict:
    """Write ``result``'s files (``files``) all or nothing, through temporary files and
    renames; ``report`` defaults to ``MESH.report.json``. Returns path -> bytes written."""
    mesh = Path(mesh)
    report = default_report_path(mesh) if report is None else Path(report)
    preview_dir = None if preview_dir is None else Path(preview_dir)
    made = {Path(p): (c() if callable(c) else c)
            for p, c in files(result, mesh, report, preview_dir, input_path=input_path).items()}
    write_files(made, overwrite=overwrite, inputs=inputs,
                creates=[] if preview_dir is None else [preview_dir])
    return made


def default_report_path(mesh: Path) -> Path:
    """``part.stl`` -> ``part.stl.report.json``: from the whole name, so part.stl and
    part.3mf keep their own reports."""
    mesh = Path(mesh)
    return mesh.with_name(mesh.name + ".report.json")


def _previews(result) -> dict:
    """name -> bytes (the grey previews) or a function making them (the plots, the guide)."""
    opts = result.report["options"]
    makers = preview_makers(result.images, opts["module_size_mm"], opts["samples_per_module"],
                            result.report.get("optimization", {}).get("history"))
    made = {name: makers[name]() if name in GREY_PREVIEWS else makers[name] for name in makers}
    return {**made, SCAN_GUIDE: partial(guide_png, result)}
