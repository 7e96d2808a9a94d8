"""Where a batch's parts are carved: this process, a local process pool, or a Dask cluster.

Each executor calls ``work(shared, task)`` for every task, sends ``shared`` (the prepared
model, spot, light and everything else the parts share) to each worker once, and yields
``(task, result)`` pairs as the parts finish; ``result`` is the exception when the machinery
(not the part) failed. One task function serves every executor.
"""
from __future__ import annotations

import os
import pickle
import signal
import uuid
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from typing import Callable, Iterable, Iterator

from ..errors import MissingDependencyError, OptionError

#: Seconds to wait for a Dask scheduler before giving up.
DASK_TIMEOUT_S = 5.0
#: The executors ``--executor`` names.
EXECUTORS = ("local", "dask")

#: The worker process's shared object, set once by the pool initializer.
_WORKER: dict = {}


def default_workers() -> int:
    """The cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def run_local(work: Callable, shared, tasks: Iterable, workers: int) -> Iterator[tuple]:
    """The tasks on ``workers`` processes (in this one for a single worker). Workers start
    fresh ('spawn': no inherited threads or locks) and unpickle ``shared`` once each."""
    tasks = list(tasks)
    if workers <= 1 or len(tasks) <= 1:
        for task in tasks:
            yield task, work(shared, task)
        return
    blob = pickle.dumps(shared, protocol=pickle.HIGHEST_PROTOCOL)
    pool = ProcessPoolExecutor(max_workers=min(workers, len(tasks)),
                               mp_context=get_context("spawn"), initializer=_install,
                               initargs=(work, blob))
    futures = {}
    try:
        futures = {pool.submit(_run, task): task for task in tasks}
        for future in as_completed(futures):
            # Dropped as consumed: a finished part holds its mesh's bytes.
            task = futures.pop(future)
            try:
                result = future.result()
            except Exception as exc:  # a worker process died (killed, out of memory)
                result = exc
            del future
            yield task, result
    finally:
        # A stopped batch ends its workers now rather than after the parts they are on, whose
        # results nobody reads (the pool has no public way to say so before Python 3.14).
        processes = list((getattr(pool, "_processes", None) or {}).values()) if futures else []
        pool.shutdown(wait=False, cancel_futures=True)
        for process in processes:
            process.terminate()


def _install(work: Callable, blob: bytes) -> None:
    # Ctrl-C is the parent's to handle: it records what finished and stops the pool.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _WORKER["work"], _WORKER["shared"] = work, pickle.loads(blob)


def _run(task):
    return _WORKER["work"](_WORKER["shared"], task)


def run_dask(work: Callable, shared, tasks: Iterable, client) -> Iterator[tuple]:
    """The tasks on the Dask cluster of ``client`` (see ``connect``): ``shared`` scattered once
    to every worker, the results streamed back as they finish."""
    from distributed import as_completed as finished

    futures = {}
    try:
        handle = client.scatter(shared, broadcast=True, hash=False)
        batch_id = uuid.uuid4().hex[:8]
        futures = {client.submit(work, handle, task, pure=False,
                                 key=f"shadowqr-part-{task.row}-{batch_id}"): task
                   for task in tasks}
        for future in finished(list(futures)):
            task = futures.pop(future)      # released as consumed: the cluster frees it
            try:
                result = future.result()
            except Exception as exc:  # the cluster lost the part (a worker died...)
                result = exc
            future.release()
            del future
            yield task, result
    finally:
        client.cancel(list(futures))


def connect(scheduler, timeout_s: float | None = None) -> tuple:
    """``(client, made_here)``: a ``distributed.Client`` of ``scheduler`` (an address, or a
    Client, returned as it is); one-line errors when Dask is missing or the scheduler does not
    answer within ``timeout_s``."""
    try:
        from distributed import Client
    except ImportError:
        raise MissingDependencyError("--executor dask needs Dask distributed: pip install "
                                     "'shadowqr[dask]'") from None
    if _is_client(scheduler):
        return scheduler, False
    if not scheduler:
        raise OptionError("--executor dask needs --scheduler tcp://HOST:8786, the address "
                          "'dask scheduler' prints")
    timeout_s = DASK_TIMEOUT_S if timeout_s is None else timeout_s
    try:
        return Client(scheduler, timeout=timeout_s, set_as_default=False), True
    except (OSError, ValueError, TypeError) as exc:
        raise OptionError(f"cannot reach the Dask scheduler at {scheduler} within "
                          f"{timeout_s:g} s ({type(exc).__name__}); start one with 'dask "
                          f"scheduler' and workers with 'dask worker {scheduler}', or check "
                          "the address") from None


def _is_client(scheduler) -> bool:
    return type(scheduler).__name__ == "Client" and hasattr(scheduler, "submit")
