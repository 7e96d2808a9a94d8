"""The browser app's jobs in worker processes: a job whose worker crashes, runs out of
memory, runs too long or is cancelled fails alone, with a one-line message, while the others
finish; the queue is bounded (429 with Retry-After); finished jobs go with their files.

The work functions are module-level so a worker process can import them by name."""
from __future__ import annotations

import os
import signal
import time

import pytest

pytest.importorskip("fastapi")

from shadowqr.config import Options  # noqa: E402
from shadowqr.web.jobs import JobPool, QueueFullError  # noqa: E402
from shadowqr.web.store import NotFoundError  # noqa: E402


def fine(reporter, value: bytes = b"{}"):
    reporter.stage("qr")
    return {"ok": True}, {"report.json": value}


def killed(reporter):
    reporter.stage("carve")
    os.kill(os.getpid(), signal.SIGKILL)


def exits(reporter):
    os._exit(3)


def out_of_memory(reporter):
    raise MemoryError()


def crash(reporter):
    raise RuntimeError("boom")


def sleeps(reporter, seconds: float = 60.0):
    reporter.stage("qr")
    reporter.stage("carve")
    time.sleep(seconds)
    return {}, {}


def later(reporter):
    return {}, {"report.json": b"{}", "late.bin": lambda: b"never sent"}


def make_late(reporter, folder: str, name: str):
    made = os.path.join(folder, "made.txt")
    count = int(open(made).read()) + 1 if os.path.exists(made) else 1
    with open(made, "w") as counter:
        counter.write(str(count))
    return None, {name: f"late {count}".encode()}


@pytest.fixture
def pool(tmp_path):
    made = JobPool(tmp_path, workers=2, max_queue=2, timeout_s=20.0)
    yield made
    made.shutdown()


def ended(job, timeout_s: float = 60.0):
    job.future.result(timeout=timeout_s)
    return job.snapshot()


@pytest.mark.parametrize("work, words", [
    (killed, "was killed by SIGKILL"),
    (exits, "exited with code 3"),
    (out_of_memory, "ran out of memory"),
    (crash, "internal error: RuntimeError: boom"),
])
def test_a_dying_worker_fails_its_job_alone(pool, work, words):
    doomed = pool.submit("embed", work)
    other = pool.submit("embed", fine)
    state = ended(doomed)
    assert state["state"] == "failed" and words in state["error"], state["error"]
    assert "\n" not in state["error"] and state["files"] == []
    assert ended(other)["state"] == "done"
    assert (other.folder / "report.json").read_bytes() == b"{}"
    # The pool goes on: the next job runs too.
    assert ended(pool.submit("embed", fine, (b"[]",)))["state"] == "done"


def test_a_job_over_the_time_limit_is_stopped(tmp_path):
    pool = JobPool(tmp_path, workers=1, timeout_s=1.0)
    started = time.monotonic()
    state = ended(pool.submit("embed", sleeps))
    assert time.monotonic() - started < 15
    assert state["state"] == "failed" and "1 s time limit" in state["error"]
    assert "--job-timeout" in state["error"] and "\n" not in state["error"]
    pool.shutdown()


def test_progress_reaches_the_job(pool):
    job = pool.submit("embed", sleeps, (60.0,), ("qr", "carve", "write"))
    deadline = time.monotonic() + 20
    while job.snapshot()["stage"] != "carve" and time.monotonic() < deadline:
        time.sleep(0.05)
    state = job.snapshot()
    assert state["state"] == "running" and state["stage"] == "carve"
    assert 0 < state["progress"] < 1
    pool.cancel(job.id)


def test_cancel_kills_a_running_worker_and_drops_a_queued_job(tmp_path):
    pool = JobPool(tmp_path, workers=1, max_queue=4)
    running = pool.submit("embed", sleeps)
    queued = pool.submit("embed", sleeps)
    deadline = time.monotonic() + 20
    while running.state != "running" and time.monotonic() < deadline:
        time.sleep(0.05)
    started = time.monotonic()
    assert pool.cancel(queued.id).error == "cancelled" and queued.state == "failed"
    assert pool.cancel(running.id).error == "cancelled"
    assert running.state == "failed" and time.monotonic() - started < 5
    pool.shutdown()


def test_a_full_queue_refuses_with_a_retry_time(pool):
    running = [pool.submit("embed", sleeps) for _ in range(2)]
    deadline = time.monotonic() + 20
    while any(j.state != "running" for j in running) and time.monotonic() < deadline:
        time.sleep(0.05)
    waiting = [pool.submit("embed", sleeps) for _ in range(2)]
    with pytest.raises(QueueFullError, match="--max-queue") as refused:
        pool.submit("embed", fine)
    assert refused.value.retry_after_s >= 1
    for job in running + waiting:
        pool.cancel(job.id)


def test_delete_and_expiry_remove_the_files(pool):
    job = pool.submit("embed", fine)
    ended(job)
    assert (job.folder / "report.json").is_file()
    pool.cancel(job.id)                         # DELETE of a finished job
    assert not job.folder.exists()
    with pytest.raises(NotFoundError):
        pool.get(job.id)
    old = pool.submit("embed", fine)
    ended(old)
    pool.expire(now=old.finished + pool.ttl_s - 1)
    assert pool.get(old.id) is old
    pool.expire(now=old.finished + pool.ttl_s + 1)
    assert not old.folder.exists()
    with pytest.raises(NotFoundError):
        pool.get(old.id)


def test_files_made_on_demand_are_made_once_by_a_worker(pool):
    job = pool.submit("embed", later, maker=make_late)
    assert sorted(ended(job)["files"]) == ["late.bin", "report.json"]
    assert not (job.folder / "late.bin").exists()
    assert pool.file(job, "late.bin").read_bytes() == b"late 1"
    assert pool.file(job, "late.bin").read_bytes() == b"late 1"      # made once
    with pytest.raises(NotFoundError):
        pool.file(job, "../report.json")


def test_workers_are_at_most_the_core_count(tmp_path):
    pool = JobPool(tmp_path, workers=1000)
    assert pool.workers == (os.cpu_count() or 1)
    pool.shutdown()


def test_the_options_are_the_library_defaults():
    from shadowqr.web.app import default_options

    served = default_options()
    assert Options(**served) == Options()
    assert served["module_size_mm"] == Options().module_size_mm and served["ecc"] == "M"
