"""One part of a batch, as a worker carves it: the code, its checks and mesh, its report, and
the files to write (the client writes them, so workers need no access to OUTDIR)."""
from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import sys
import time
from dataclasses import dataclass
from pathlib import PurePath

import numpy as np

from .. import results
from ..errors import ShadowQRError
from ..io.previews import SCAN_GUIDE
from ..pipeline import Embedder
from ..report import measured
from . import manifest


@dataclass(frozen=True, eq=False)
class Shared:
    """What every worker receives once: the Embedder (model, spot, light, precomputed shared
    stages) and the batch's key (written into each part's report)."""

    carver: Embedder
    key: str
    input_path: str | None = None
    """The mesh file, for the reports' ``input.path`` (as ``shadowqr embed`` writes it)."""


@dataclass(frozen=True)
class Task:
    """One part to carve: its row, payload, file names and whether to path-trace it."""

    row: int
    payload: str
    name: str
    report_name: str
    verify: bool = False
    guide: bool = False
    """Also draw the batch's one ``scan_guide.png`` on this part."""


@dataclass(frozen=True, eq=False)
class Done:
    """A carved part: its manifest record and the files to write, the report first (see
    ``manifest.classify``), or a failed part's record and no files."""

    row: int
    record: dict
    files: tuple = ()
    scan: dict | None = None
    """The part's ``scan`` block (where the lamp and the phone go: the batch's, pinned)."""


def carve_part(shared: Shared, task: Task) -> Done:
    """Carve ``task`` with the shared Embedder; a failure becomes the row's error."""
    _tune_allocator()
    start, cpu = time.perf_counter(), time.process_time()
    try:
        result = shared.carver.embed(task.payload)
        if task.verify:
            _verify(result, shared.carver)

        def annotate(report: dict, mesh: bytes) -> None:
            report["batch"] = {"row": task.row, "key": shared.key,
                               "mesh_sha256": hashlib.sha256(mesh).hexdigest(),
                               "largest_step_mm": largest_step_mm(result.images["depth"]),
                               "seconds": measured(time.perf_counter() - start, 3),
                               "cpu_seconds": measured(time.process_time() - cpu, 3),
                               "manifest": manifest.CSV_NAME}

        made = results.files(result, PurePath(task.name), PurePath(task.report_name),
                             input_path=shared.input_path, annotate=annotate)
        files = [(task.report_name, made[PurePath(task.report_name)]),
                 (task.name, made[PurePath(task.name)])]
        if task.guide:
            files.append((SCAN_GUIDE, results.guide_png(result)))
        record = manifest.record(task.row, task.payload, task.name, task.report_name,
                                 result.report)
        return Done(task.row, record, tuple(files), result.report.get("scan"))
    except ShadowQRError as exc:
        error = str(exc)
    except Exception as exc:  # a bug in one part must not stop the other thousands
        error = f"internal error ({type(exc).__name__}: {exc}); please report this payload"
    return Done(task.row, manifest.failed(task.row, task.payload, task.name, error,
                                          measured(time.perf_counter() - start, 3)))


@functools.cache
def _tune_allocator() -> None:
    """Undo what ``MALLOC_TRIM_THRESHOLD_`` (set by Dask's nanny for its workers) does to glibc
    besides trimming: it pins the mmap threshold at 128 KiB, so every large array is mapped
    and faulted in anew, which doubles a part's time. A 32 MiB threshold and trimming above
    64 MiB give the default's speed back (measured in benchmarks/results/batch.md)."""
    if "MALLOC_TRIM_THRESHOLD_" not in os.environ or not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL("libc.so.6")
    except OSError:                # not glibc (musl...): nothing to undo
        return
    m_trim_threshold, m_mmap_threshold = -1, -3
    libc.mallopt(m_mmap_threshold, 32 * 1024 * 1024)
    libc.mallopt(m_trim_threshold, 64 * 1024 * 1024)


def largest_step_mm(displacement: np.ndarray) -> float:
    """The tallest step the carving makes between neighbouring samples (mm): the highest wall
    a printer must build."""
    d = np.asarray(displacement, dtype=np.float64)
    steps = [np.abs(np.diff(d, axis=axis)).max(initial=0.0) for axis in (0, 1)]
    return round(float(max(steps)), 4)


def _verify(result, carver: Embedder) -> None:
    """The path-traced check of ``shadowqr embed --verify``, its verdict in the report."""
    from ..verify import verify_result

    verdict = verify_result(result, seed=carver.options.seed, original_mesh=carver.model.mesh)
    result.report["verification"] = verdict
    if not verdict["passed"]:
        result.report.setdefault("warnings", []).append(
            f"independent verification failed: {verdict['reason']}")
