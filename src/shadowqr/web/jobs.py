"""Jobs: embeds and verifications run off the event loop in a pool of at most the core count,
each writing into its own temporary folder, with a stage and a 0-1 progress the page follows.

A job's files are named by the work it ran (``part.stl``, ``report.json``...), never by the
client. Files the page does not need to show a result (the 3MF, the scan guide) are made on
their first download, so a finished embed shows without waiting for them.

A job that fails (a user error or a bug) records its one-line error; the pool and the server
keep running. Finished jobs expire ``ttl_s`` seconds after they end.
"""
from __future__ import annotations

import json
import logging
import os
import secrets
import shutil
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path, PurePath
from typing import Callable

from ..config import FLAGS
from ..errors import (InputError, PayloadError, PlacementError, ShadowQRError,
                      UnreadableError, UserError)
from ..io.outputs import write_files

STATES = ("queued", "running", "done", "failed")
#: Relative time of each embed stage (the demo's timings) for the progress bar; a stage runs
#: again for every layout tried, and counts once.
STAGE_WEIGHTS = {"qr": 0.02, "load": 0.02, "search": 3.0, "place": 0.35, "sample": 0.1,
                 "initial_carve": 0.2, "shade": 0.05, "modules": 0.02, "modules_eval": 0.15,
                 "carve": 1.6, "carve_eval": 0.15, "post": 0.02, "check": 0.5,
                 "robustness": 0.05, "window": 0.8, "build": 0.6, "write": 0.6}
#: Form fields the page has for each command-line flag an error message may name.
_FIELD_OF_FLAG = {**{flag: name for name, flag in FLAGS.items() if flag.startswith("--")},
                  "--text": "text", "--at": "at", "--ecc": "ecc", "--method": "method"}
#: Mitsuba's variant and Dr.Jit's state are process-wide: one verification renders at a time.
_RENDER_LOCK = threading.Lock()

log = logging.getLogger("shadowqr.web")


class Cancelled(Exception):
    """Raised inside a job at its next stage once ``DELETE /api/jobs/{id}`` asked."""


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


@dataclass(eq=False)
class Job:
    """One job; ``snapshot()`` is what ``GET /api/jobs/{id}`` answers."""

    id: str
    kind: str
    folder: Path
    state: str = "queued"
    stage: str = "queued"
    progress: float = 0.0
    error: str | None = None
    control: str | None = None
    """The page control the error belongs to (``error_field``)."""
    report: dict | None = None
    files: dict = field(default_factory=dict)
    """name -> Path inside ``folder``."""
    later: dict = field(default_factory=dict)
    """name -> function making that file's bytes on its first download."""
    result: object = None
    """The EmbedResult of a finished embed (a verification reads it)."""
    finished: float | None = None
    version: int = 0
    cancel: threading.Event = field(default_factory=threading.Event)
    future: object = None
    lock: threading.Lock = field(default_factory=threading.Lock)

    def update(self, **changes) -> None:
        with self.lock:
            for name, value in changes.items():
                setattr(self, name, value)
            self.version += 1

    def snapshot(self) -> dict:
        with self.lock:
            return {"id": self.id, "kind": self.kind, "state": self.state,
                    "stage": self.stage, "progress": round(self.progress, 4),
                    "error": self.error, "field": self.control, "report": self.report,
                    "files": list(self.files), "version": self.version}


class Progress:
    """What a job's work calls as it goes: ``stage(name)`` (the pipeline's progress callback)
    and ``steps(what, done, total)`` (the verifier's); both raise Cancelled when asked to."""

    def __init__(self, job: Job, expected: tuple[str, ...] = ()):
        self.job = job
        self.expected = list(expected)
        self.seen: list[str] = []

    def stage(self, name: str) -> None:
        self._check()
        if name not in self.seen:
            self.seen.append(name)
        if name not in self.expected:
            self.expected.append(name)
        done = sum(STAGE_WEIGHTS.get(s, 0.1) for s in self.seen[:-1])
        total = sum(STAGE_WEIGHTS.get(s, 0.1) for s in self.expected)
        self._set(name, done / total)

    def steps(self, what: str, done: int, total: int) -> None:
        self._check()
        self._set(f"{what} {done}/{total}", done / max(total, 1))

    def _set(self, stage: str, fraction: float) -> None:
        # Never backwards (a stage met again for another layout) and never 1 before the end.
        self.job.update(stage=stage, progress=min(0.99, max(self.job.progress, fraction)))

    def _check(self) -> None:
        if self.job.cancel.is_set():
            raise Cancelled()


#: A job's work: given its Progress, returns (report, {file name: bytes}, result).
Work = Callable[[Progress], tuple]


class JobPool:
    """The jobs of one app, run by ``workers`` threads (at most the core count)."""

    def __init__(self, root: Path, workers: int | None = None, *, ttl_s: float = 3600.0,
                 max_finished: int = 64):
        cores = os.cpu_count() or 1
        self.workers = max(1, min(int(workers or cores), cores))
        self.root = Path(root) / "jobs"
        self.root.mkdir(parents=True, exist_ok=True)
        self.ttl_s = float(ttl_s)
        self.max_finished = int(max_finished)
        self._jobs: dict[str, Job] = {}
        self._lock = threading.Lock()
        self._executor = ThreadPoolExecutor(max_workers=self.workers,
                                            thread_name_prefix="shadowqr-job")

    def submit(self, kind: str, work: Work, expected: tuple[str, ...] = ()) -> Job:
        self.expire()
        job_id = secrets.token_hex(8)
        job = Job(id=job_id, kind=kind, folder=self.root / job_id)
        with self._lock:
            self._jobs[job_id] = job
        job.future = self._executor.submit(self._run, job, work, expected)
        return job

    def get(self, job_id: str) -> Job:
        from .store import NotFoundError

        with self._lock:
            job = self._jobs.get(job_id)
        if job is None:
            raise NotFoundError(f"no job with id {job_id!r} on this server (finished jobs "
                                "expire); start it again")
        return job

    def cancel(self, job_id: str) -> Job:
        """Cancel a queued or running job (a running one stops at its next stage); a
        finished one is deleted with its files."""
        job = self.get(job_id)
        if job.state in ("done", "failed"):
            self._remove(job)
            return job
        job.cancel.set()
        if job.future.cancel():
            job.update(state="failed", stage="cancelled", error="cancelled",
                       finished=time.monotonic())
        return job

    def expire(self, now: float | None = None) -> None:
        """Delete the jobs finished ``ttl_s`` ago, and the oldest beyond ``max_finished``."""
        now = time.monotonic() if now is None else now
        with self._lock:
            ended = sorted((j for j in self._jobs.values() if j.finished is not None),
                           key=lambda j: j.finished)
        old = [j for j in ended if now - j.finished >= self.ttl_s]
        old += ended[len(old):max(len(old), len(ended) - self.max_finished)]
        for job in old:
            self._remove(job)

    def shutdown(self) -> None:
        for job in list(self._jobs.values()):
            job.cancel.set()
        self._executor.shutdown(wait=True, cancel_futures=True)

    def _remove(self, job: Job) -> None:
        with self._lock:
            self._jobs.pop(job.id, None)
        shutil.rmtree(job.folder, ignore_errors=True)

    def _run(self, job: Job, work: Work, expected: tuple[str, ...]) -> None:
        if job.cancel.is_set():
            return
        job.update(state="running", stage="starting")
        try:
            report, files, result = work(Progress(job, expected))
            later = {name: make for name, make in files.items() if callable(make)}
            write_files({job.folder / name: data for name, data in files.items()
                         if name not in later}, overwrite=True, creates=[job.folder])
        except Cancelled:
            job.update(state="failed", stage="cancelled", error="cancelled",
                       finished=time.monotonic())
        except UserError as exc:
            job.update(state="failed", stage="failed", error=str(exc), control=error_field(exc),
                       finished=time.monotonic())
        except Exception as exc:  # a bug: report it and keep serving
            log.exception("job %s (%s) crashed", job.id, job.kind)
            job.update(state="failed", stage="failed", finished=time.monotonic(),
                       error=f"internal error: {type(exc).__name__}: {exc}; the server keeps "
                             "serving; please report this model and these settings")
        else:
            job.update(state="done", stage="done", progress=1.0, report=report, result=result,
                       files={name: job.folder / name for name in files}, later=later,
                       finished=time.monotonic())

    def file(self, job: Job, name: str) -> Path:
        """The path of the job's file ``name`` (one of ``job.files``), made now if it is made
        on demand; NotFoundError for any other name."""
        from .store import NotFoundError

        path = job.files.get(name)
        if path is None:
            raise NotFoundError(f"job {job.id} has no file {name!r}; its files are "
                                f"{', '.join(job.files) or 'none yet'}")
        with job.lock:
            make = job.later.get(name)
            if make is not None:
                try:
                    write_files({path: make()}, overwrite=True)
                except UserError:
                    raise
                except Exception as exc:  # a bug: say so, keep serving, let a retry try again
                    log.exception("job %s: making %s failed", job.id, name)
                    raise ShadowQRError(f"internal error making {name}: {type(exc).__name__}: "
                                        f"{exc}; the server keeps serving") from None
                del job.later[name]
        return path


def embed_work(model, text: str, at, options, name: str) -> Work:
    """An embed of ``text`` into the prepared ``model`` (``name``: the upload's file name)."""
    from ..pipeline import embed

    def work(progress: Progress):
        result = embed(model, text, at, options, progress=progress.stage)
        progress.stage("write")
        return result.report, embed_files(result, name), result

    return work


def embed_expected(at, options) -> tuple[str, ...]:
    """The stages an embed will run, for the progress bar's total."""
    search = ("search",) if at == "auto" or options.module_size_auto else ()
    return ("qr", "load", *search, "place", "sample", "initial_carve", "shade", "modules",
            "modules_eval", "carve", "carve_eval", "post", "check", "window", "build", "write")


def embed_files(result, name: str) -> dict:
    """The files of an embed, name -> bytes, or a function making them on demand: the part as
    STL and 3MF, the report, the grey previews the page shows (``shadowqr embed --preview``
    writes the depth and profile plots too) and, when this shadowqr has it, the scan guide."""
    from .. import results

    result.report["input"]["mesh"] = name
    made = results.files(result, PurePath("part.stl"), PurePath("report.json"), PurePath("."),
                         also=(".3mf",))
    return {str(path): content for path, content in made.items()}


def verify_work(embedded: Job, seed: int = 0) -> Work:
    """The independent physically based check of a finished embed job's part."""
    from ..verify import DEFAULT_ELEVATION_OFFSETS_DEG, DEFAULT_SPP, image_files
    from ..verify.render import require_mitsuba
    from ..verify.result import verify_with_progress

    require_mitsuba()
    result = embedded.result

    def work(progress: Progress):
        progress.steps("waiting for the renderer", 0, 1)
        with _RENDER_LOCK:
            verification = verify_with_progress(
                result.mesh, result.report, seed=seed, spp=DEFAULT_SPP,
                elevation_offsets_deg=DEFAULT_ELEVATION_OFFSETS_DEG,
                original_mesh=result.model.mesh, progress=progress.steps)
        images = image_files(verification.images)
        verdict = {**verification.verdict, "seed": seed, "images": list(images)}
        report = {**result.report, "verification": verdict}
        files = {**images, "verdict.json": (json.dumps(verdict, indent=2) + "\n").encode(),
                 "report.json": (json.dumps(report, indent=2) + "\n").encode()}
        return report, files, None

    return work
