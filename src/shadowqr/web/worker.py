"""The work of a job, run in a worker process of its own (``jobs.JobPool`` starts one per job):
an embed, a verification, or one file made on its first download.

A worker writes its files into its job's folder and tells the server its progress and its end
through a pipe, so whatever happens to it (a crash, a MemoryError, a kill on cancel or on
timeout) happens to that job only. What a later step needs of a finished embed is kept on disk
in the embed's folder: ``report.json`` and ``result.pickle`` (the carved mesh's arrays and the
simulated images, written by this module for this module), never in a process's memory.

This module is preloaded by the forkserver, so a worker starts with the pipeline imported.
"""
from __future__ import annotations

import json
import logging
import pickle
import sys
import traceback
from pathlib import Path, PurePath
from types import SimpleNamespace

import numpy as np

from .. import results
from ..config import FLAGS
from ..errors import InputError, PayloadError, PlacementError, UnreadableError, UserError
from ..io.outputs import write_files
from ..pipeline import embed
from ..surface.model import prepare

#: What a finished embed keeps for the steps after it (never served: not in the job's files).
RESULT_FILE = "result.pickle"
#: Form fields the page has for each command-line flag an error message may name.
_FIELD_OF_FLAG = {**{flag: name for name, flag in FLAGS.items() if flag.startswith("--")},
                  "--text": "text", "--at": "at", "--ecc": "ecc", "--method": "method",
                  "--material": "material", "--printer": "printer", "--print-up": "print_up"}

log = logging.getLogger("shadowqr.web")


def error_field(exc: Exception) -> str | None:
    """The control of the page an error belongs to: ``file``, ``text``, ``at``, an option
    name, ``embed`` (the result would not read), or None."""
    if isinstance(exc, InputError):
        return "file"
    if isinstance(exc, PayloadError):
        return "text"
    if isinstance(exc, PlacementError):
        return "at"
    if isinstance(exc, UnreadableError):
        return "embed"
    message = str(exc)
    found = [(message.find(flag), -len(flag), name) for flag, name in _FIELD_OF_FLAG.items()
             if flag in message]
    return min(found)[2] if found else None


def one_line(text: str) -> str:
    return " ".join(str(text).split())


class Reporter:
    """The worker's end of the pipe: ``stage(name)`` (the pipeline's progress callback) and
    ``steps(what, done, total)`` (the verifier's)."""

    def __init__(self, conn):
        self.conn = conn

    def stage(self, name: str) -> None:
        self.conn.send(("stage", str(name)))

    def steps(self, what: str, done: int, total: int) -> None:
        self.conn.send(("steps", str(what), int(done), int(total)))


def child_main(conn, folder: Path, task, args: tuple) -> None:
    """A worker process: ``task(reporter, *args)`` returns (report, {name: bytes or a function
    making them}); the bytes are written into ``folder`` and ``("done", report, names, later
    names)`` is sent, or ``("failed", one-line error, page field)``."""
    try:
        report, files = task(Reporter(conn), *args)
        later = [name for name, made in files.items() if callable(made)]
        write_files({Path(folder) / name: made for name, made in files.items()
                     if name not in later}, overwrite=True, creates=[Path(folder)])
        public = [name for name in files if name != RESULT_FILE]
        conn.send(("done", report, public, later))
    except UserError as exc:
        conn.send(("failed", one_line(exc), error_field(exc)))
    except MemoryError:
        conn.send(("failed", "the job ran out of memory and was stopped; the server keeps "
                   "serving; simplify the mesh, or restart shadowqr serve with fewer "
                   "--workers", None))
    except Exception as exc:  # a bug: its traceback on the server's stderr, one line here
        traceback.print_exc(file=sys.stderr)
        conn.send(("failed", one_line(f"internal error: {type(exc).__name__}: {exc}; the "
                                      "server keeps serving; please report this model and "
                                      "these settings"), None))
    finally:
        conn.close()


# ---- the tasks -----------------------------------------------------------------------------

def embed_task(reporter: Reporter, mesh_path: str, text: str, at, options, name: str):
    """An embed of ``text`` into the mesh at ``mesh_path`` (``name``: the upload's file name)."""
    # Preparing again here (0.1 s for the bunny) is cheaper than sending the server's Model.
    model = prepare(mesh_path, options.scale)
    result = embed(model, text, at, options, progress=reporter.stage)
    reporter.stage("write")
    files = embed_files(result, name)
    files[RESULT_FILE] = pickle.dumps({"vertices": np.asarray(result.mesh.vertices),
                                       "faces": np.asarray(result.mesh.faces),
                                       "images": result.images})
    return result.report, files


def embed_files(result, name: str) -> dict:
    """The files of an embed, name -> bytes, or a function making them on demand: the part as
    STL and 3MF, the report, the grey previews the page shows (``shadowqr embed --preview``
    writes the depth and profile plots too) and, when this shadowqr has it, the scan guide."""
    result.report["input"]["mesh"] = name
    made = results.files(result, PurePath("part.stl"), PurePath("report.json"), PurePath("."),
                         also=(".3mf",))
    return {str(path): content for path, content in made.items()}


def kept_result(folder: Path):
    """The finished embed in ``folder`` as the result the file makers and the verifier read:
    ``mesh`` (the carved part, exactly as carved), ``report``, ``images``."""
    import trimesh

    kept = pickle.loads((Path(folder) / RESULT_FILE).read_bytes())
    mesh = trimesh.Trimesh(kept["vertices"], kept["faces"], process=False)
    report = json.loads((Path(folder) / "report.json").read_text())
    return SimpleNamespace(mesh=mesh, report=report, images=kept["images"], model=None)


def later_task(reporter: Reporter, folder: str, name: str):
    """The embed's file ``name`` that is made on its first download (the 3MF, the guide...)."""
    result = kept_result(Path(folder))
    make = embed_files(result, result.report["input"]["mesh"])[name]
    return None, {name: make() if callable(make) else make}


def _as_printed(result, verdict: dict, seed: int) -> tuple[dict, dict]:
    """The verdict with the check on PrusaSlicer's toolpaths deciding, or saying why it could
    not run (no slicer here: the ideal mesh decides)."""
    from ..errors import MissingDependencyError
    from ..verify.printed import check_printed, decided
    from ..verify.slicer import slicer_path

    try:
        slicer_path()
    except MissingDependencyError as exc:
        return {**verdict, "decision": {"passed": bool(verdict["passed"]),
                                        "by": f"the ideal mesh ({exc})"}}, {}
    printed = check_printed(result.mesh, result.report, seed=seed)
    return decided(verdict, printed.verdict, result.report), printed.images


def verify_task(reporter: Reporter, folder: str, original_path: str, scale: float,
                seed: int = 0):
    """The independent physically based check of the finished embed in ``folder``."""
    from ..verify import DEFAULT_ELEVATION_OFFSETS_DEG, DEFAULT_SPP, image_files
    from ..verify.printed import layered
    from ..verify.result import verify_with_progress

    result = kept_result(Path(folder))
    original = prepare(original_path, scale).mesh
    verification = verify_with_progress(
        result.mesh, result.report, seed=seed, spp=DEFAULT_SPP,
        elevation_offsets_deg=DEFAULT_ELEVATION_OFFSETS_DEG, original_mesh=original,
        progress=reporter.steps)
    verdict, images = verification.verdict, dict(verification.images)
    if layered(result.report):  # an FDM print: the part as printed decides (verify.printed)
        verdict, printed_images = _as_printed(result, verdict, seed)
        images.update(printed_images)
    images = image_files(images)
    verdict = {**verdict, "seed": seed, "images": list(images)}
    report = {**result.report, "verification": verdict}
    files = {**images, "verdict.json": (json.dumps(verdict, indent=2) + "\n").encode(),
             "report.json": results.report_bytes(report)}
    return report, files
