"""Jobs: embeds and verifications, each run in a worker process of its own (``worker``),
at most ``workers`` at once (and at most the core count), with a stage and a 0-1 progress the
page follows, each writing into its own folder.

One process per job, started from a forkserver that has the pipeline imported: a job's
process starts in tens of milliseconds, a crash, a MemoryError, a timeout or a cancel ends
that process only (the server kills it), and its memory goes back to the system when it ends.
A thread of the server watches each running job's process. Jobs beyond the running ones wait
in a bounded queue: when it is full, ``submit`` refuses (``QueueFullError``: HTTP 429).

A job's files are named by the work it ran (``part.stl``, ``report.json``...), never by the
client. Files the page does not need to show a result (the 3MF, the scan guide) are made on
their first download, by a worker process too, from what the embed left in its folder.

Finished jobs and their folders are deleted ``ttl_s`` seconds after they end, or on DELETE.
"""
from __future__ import annotations

import logging
import math
import multiprocessing
import os
import secrets
import shutil
import signal
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import ShadowQRError, UserError
from . import worker
from .worker import error_field  # noqa: F401  (the app's error handler uses it)

STATES = ("queued", "running", "done", "failed")
#: Relative time of each embed stage (the demo's timings) for the progress bar; a stage runs
#: again for every layout tried, and counts once.
STAGE_WEIGHTS = {"qr": 0.02, "load": 0.02, "search": 3.0, "place": 0.35, "sample": 0.1,
                 "initial_carve": 0.2, "shade": 0.05, "modules": 0.02, "modules_eval": 0.15,
                 "carve": 1.6, "carve_eval": 0.15, "post": 0.02, "check": 0.5,
                 "robustness": 0.05, "window": 0.8, "build": 0.6, "write": 0.6}
#: How a worker process is started: forked from a clean server process that has the pipeline
#: imported (forking the multi-threaded web server itself is unsafe; 'spawn' re-imports it all).
START_METHOD = "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() \
    else "spawn"
#: How long a job's duration is assumed to be before one has finished (s), for Retry-After.
FIRST_JOB_S = 30.0
#: How often a watching thread looks for a cancel or the time limit between messages (s).
POLL_S = 0.1

log = logging.getLogger("shadowqr.web")


class QueueFullError(UserError):
    """Too many jobs waiting (HTTP 429); ``retry_after_s`` says when to try again."""

    def __init__(self, message: str, retry_after_s: int):
        super().__init__(message)
        self.retry_after_s = int(retry_after_s)


def _context():
    context = multiprocessing.get_context(START_METHOD)
    if START_METHOD == "forkserver":
        context.set_forkserver_preload(["shadowqr.web.worker"])
    return context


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
    later: set = field(default_factory=set)
    """Names of the files made on their first download."""
    source: dict = field(default_factory=dict)
    maker: object = None
    """The worker task making a file of ``later`` (``worker.later_task``)."""
    """What a later step needs besides the folder (the mesh id, its file and scale)."""
    started: float | None = None
    finished: float | None = None
    version: int = 0
    cancel: threading.Event = field(default_factory=threading.Event)
    future: object = None
    lock: threading.Lock = field(default_factory=threading.Lock)
    making: threading.Lock = field(default_factory=threading.Lock)
    """Held while a file is made on demand (one maker at a time; the state stays readable)."""

    def update(self, **changes) -> None:
        with self.lock:
            for name, value in changes.items():
                setattr(self, name, value)
            self.version += 1

    def fail(self, error: str, stage: str = "failed", control: str | None = None) -> None:
        self.update(state="failed", stage=stage, error=error, control=control,
                    finished=time.monotonic())

    def snapshot(self) -> dict:
        with self.lock:
            return {"id": self.id, "kind": self.kind, "state": self.state,
                    "stage": self.stage, "progress": round(self.progress, 4),
                    "error": self.error, "field": self.control, "report": self.report,
                    "files": list(self.files), "version": self.version}


class Progress:
    """A job's stage and 0-1 progress from its worker's messages: ``stage(name)`` (the
    pipeline's stages, weighted by ``STAGE_WEIGHTS``) and ``steps(what, done, total)``."""

    def __init__(self, job: Job, expected: tuple[str, ...] = ()):
        self.job = job
        self.expected = list(expected)
        self.seen: list[str] = []

    def stage(self, name: str) -> None:
        if name not in self.seen:
            self.seen.append(name)
        if name not in self.expected:
            self.expected.append(name)
        done = sum(STAGE_WEIGHTS.get(s, 0.1) for s in self.seen[:-1])
        total = sum(STAGE_WEIGHTS.get(s, 0.1) for s in self.expected)
        self._set(name, done / total)

    def steps(self, what: str, done: int, total: int) -> None:
        self._set(f"{what} {done}/{total}", done / max(total, 1))

    def _set(self, stage: str, fraction: float) -> None:
        # Never backwards (a stage met again for another layout) and never 1 before the end.
        self.job.update(stage=stage, progress=min(0.99, max(self.job.progress, fraction)))


def died_message(exitcode: int | None) -> str:
    """Why a worker that sent no result ended, in one line."""
    if exitcode is not None and exitcode < 0:
        try:
            name = signal.Signals(-exitcode).name
        except ValueError:
            name = f"signal {-exitcode}"
        how = f"was killed by {name}"
    else:
        how = f"exited with code {exitcode} before finishing"
    return (f"the job's worker process {how} (a crash, or the system ran out of memory); the "
            "server keeps serving; try a smaller mesh or fewer jobs at once, and report it if "
            "it happens again")


class JobPool:
    """The jobs of one app: at most ``workers`` worker processes at once (at most the core
    count), at most ``max_queue`` jobs waiting, each stopped after ``timeout_s``."""

    def __init__(self, root: Path, workers: int | None = None, *, ttl_s: float = 3600.0,
                 max_finished: int = 64, max_queue: int = 16, timeout_s: float = 900.0):
        cores = os.cpu_count() or 1
        self.workers = max(1, min(int(workers or cores), cores))
        self.root = Path(root) / "jobs"
        self.root.mkdir(parents=True, exist_ok=True)
        self.ttl_s = float(ttl_s)
        self.max_finished = int(max_finished)
        self.max_queue = int(max_queue)
        self.timeout_s = float(timeout_s)
        self._jobs: dict[str, Job] = {}
        self._lock = threading.Lock()
        # Mitsuba's variant and Dr.Jit's state are process-wide and a render takes every core:
        # one verification renders at a time (its worker starts once the one before ended).
        self._render_lock = threading.Lock()
        self._typical_s = FIRST_JOB_S
        self._context = _context()
        self._watchers = ThreadPoolExecutor(max_workers=self.workers,
                                            thread_name_prefix="shadowqr-job")

    def submit(self, kind: str, task, args: tuple = (), expected: tuple[str, ...] = (),
               source: dict | None = None, maker=worker.later_task) -> Job:
        """Queue ``task(reporter, *args)`` (a module-level function, as in ``worker``) to run
        in a worker process; ``maker(reporter, folder, name)`` makes its files left for their
        first download. QueueFullError when ``max_queue`` jobs already wait."""
        self.expire()
        job_id = secrets.token_hex(8)
        job = Job(id=job_id, kind=kind, folder=self.root / job_id, source=dict(source or {}),
                  maker=maker)
        with self._lock:
            # A job waits when every worker is taken; so many may be unfinished at once.
            unfinished = sum(j.finished is None for j in self._jobs.values())
            waiting = max(0, unfinished - self.workers)
            if unfinished >= self.workers + self.max_queue:
                retry = self._retry_after(waiting)
                raise QueueFullError(
                    f"this server's job queue is full ({waiting} jobs waiting); try again in "
                    f"{retry} s, or restart shadowqr serve with a larger --max-queue", retry)
            self._jobs[job_id] = job
        job.future = self._watchers.submit(self._watch, job, task, tuple(args), expected)
        return job

    def _retry_after(self, waiting: int) -> int:
        """Seconds until a place in the queue is likely free: a typical job's time for each
        round of ``workers`` jobs ahead."""
        rounds = math.ceil((waiting + 1) / self.workers)
        return int(min(600, max(1, math.ceil(rounds * self._typical_s))))

    def get(self, job_id: str) -> Job:
        from .store import NotFoundError

        with self._lock:
            job = self._jobs.get(job_id)
        if job is None:
            raise NotFoundError(f"no job with id {job_id!r} on this server (finished jobs "
                                "expire); start it again")
        return job

    def cancel(self, job_id: str) -> Job:
        """Cancel a queued job, or a running one (its worker process is killed at once); a
        finished one is deleted with its files."""
        job = self.get(job_id)
        if job.state in ("done", "failed"):
            self._remove(job)
            return job
        job.cancel.set()
        if job.future.cancel():
            job.fail("cancelled", stage="cancelled")
        else:
            job.future.result()      # the watcher kills the worker within POLL_S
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
        """Stop: queued jobs never start, running workers are killed."""
        for job in list(self._jobs.values()):
            job.cancel.set()
        self._watchers.shutdown(wait=True, cancel_futures=True)

    def _remove(self, job: Job) -> None:
        with self._lock:
            self._jobs.pop(job.id, None)
        shutil.rmtree(job.folder, ignore_errors=True)

    def _watch(self, job: Job, task, args: tuple, expected: tuple[str, ...]) -> None:
        """Run one job's worker process and follow it to its end (a watcher thread)."""
        verify = job.kind == "verify"
        if verify:
            job.update(stage="waiting for the renderer")
        if not self._take_turn(job, verify):
            return job.fail("cancelled", stage="cancelled")
        try:
            job.update(state="running", stage="starting", started=time.monotonic())
            outcome = self._run(job.folder, task, args, Progress(job, expected), job.cancel,
                                job.started + self.timeout_s)
        except Exception as exc:  # the worker could not start: this job fails, not the server
            log.exception("job %s (%s): its worker did not start", job.id, job.kind)
            outcome = ("failed", f"internal error: the job's worker process did not start "
                       f"({type(exc).__name__}: {exc}); the server keeps serving", None)
        finally:
            if verify:
                self._render_lock.release()
        self._finish(job, outcome)

    def _take_turn(self, job: Job, verify: bool) -> bool:
        """Wait for the renderer if ``verify``; False if the job was cancelled first."""
        while not job.cancel.is_set():
            if not verify or self._render_lock.acquire(timeout=POLL_S):
                return True
        return False

    def _run(self, folder: Path, task, args: tuple, progress: Progress | None,
             cancel: threading.Event | None, deadline: float) -> tuple:
        """Run ``task`` in a new worker process writing into ``folder``: its last message
        (``("done", report, names, later)`` or ``("failed", error, field)``), or a failure of
        our own when it died, ran past ``deadline`` or was cancelled (it is killed then)."""
        receive, send = self._context.Pipe(duplex=False)
        process = self._context.Process(target=worker.child_main, daemon=False,
                                        args=(send, Path(folder), task, args))
        process.start()
        send.close()         # ours: the worker's end closing is how its death shows
        outcome = None
        try:
            while outcome is None:
                if cancel is not None and cancel.is_set():
                    outcome = ("failed", "cancelled", None, "cancelled")
                elif time.monotonic() > deadline:
                    outcome = ("failed", self._late_message(), None)
                elif receive.poll(POLL_S):
                    try:
                        message = receive.recv()
                    except (EOFError, OSError):
                        process.join(5)
                        outcome = ("failed", died_message(process.exitcode), None)
                        continue
                    if message[0] in ("done", "failed"):
                        outcome = message
                    elif progress is not None:
                        getattr(progress, message[0])(*message[1:])
        finally:
            if process.is_alive() and (outcome is None or outcome[0] != "done"):
                process.kill()
            process.join(10)
            receive.close()
        return outcome

    def _late_message(self) -> str:
        return (f"the job ran past this server's {self.timeout_s:g} s time limit and was "
                "stopped; give a spot instead of 'auto', simplify the mesh, or restart "
                "shadowqr serve with a larger --job-timeout")

    def _finish(self, job: Job, outcome: tuple) -> None:
        if outcome[0] == "failed":
            if outcome[1] != "cancelled":
                log.warning("job %s (%s) failed: %s", job.id, job.kind, outcome[1])
            stage = outcome[3] if len(outcome) > 3 else "failed"
            return job.fail(outcome[1], stage=stage, control=outcome[2])
        _, report, names, later = outcome
        now = time.monotonic()
        self._typical_s = 0.7 * self._typical_s + 0.3 * (now - job.started)
        job.update(state="done", stage="done", progress=1.0, report=report,
                   files={name: job.folder / name for name in names}, later=set(later),
                   finished=now)

    def file(self, job: Job, name: str) -> Path:
        """The path of the job's file ``name`` (one of ``job.files``), made now by a worker
        process if it is made on demand; NotFoundError for any other name."""
        from .store import NotFoundError

        path = job.files.get(name)
        if path is None:
            raise NotFoundError(f"job {job.id} has no file {name!r}; its files are "
                                f"{', '.join(job.files) or 'none yet'}")
        with job.making:
            if name in job.later:
                outcome = self._run(job.folder, job.maker, (str(job.folder), name),
                                    None, None, time.monotonic() + self.timeout_s)
                if outcome[0] != "done":
                    raise ShadowQRError(f"making {name} failed: {outcome[1]}")
                job.later.discard(name)
        return path
