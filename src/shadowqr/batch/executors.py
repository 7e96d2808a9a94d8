"""Where a batch's parts are carved: this process, a local process pool, or a Dask cluster.

Each executor calls ``work(shared, task)`` for every task, sends ``shared`` (the prepared
model, spot, light and everything else the parts share) to each worker once, and yields
``(task, result)`` pairs as the parts finish; ``result`` is the exception when the machinery
(not the part) failed. One task function serves every executor.
"""
from __future__ import annotations

import gc
import logging
import os
import pickle
import signal
import threading
import uuid
import weakref
from concurrent.futures import ProcessPoolExecutor, as_completed
from contextlib import contextmanager
from importlib.metadata import PackageNotFoundError, version
from multiprocessing import get_context
from typing import Callable, Iterable, Iterator

from ..errors import MissingDependencyError, OptionError

#: Seconds to wait for a Dask scheduler before giving up.
DASK_TIMEOUT_S = 5.0
#: Seconds to wait for a scheduler's first worker before giving up.
WORKERS_TIMEOUT_S = 10.0
#: The executors ``--executor`` names.
EXECUTORS = ("local", "dask")

#: The Dask clients ``connect`` made (and ``batch`` closes), as opposed to a caller's own.
_MADE: weakref.WeakSet = weakref.WeakSet()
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
    to every worker, the results streamed back as they finish. A part whose workers died
    (after Dask's retries) or that the cluster dropped comes back as a one-line ``PartLost``."""
    from distributed import as_completed as finished

    futures = {}
    try:
        try:
            handle = client.scatter(shared, broadcast=True, hash=False)
        except OSError as exc:  # TimeoutError: the workers left since ``connect``
            raise OptionError(f"the Dask scheduler at {client.scheduler.address} has no "
                              f"worker to take the batch ({type(exc).__name__}); start some "
                              f"with 'dask worker {client.scheduler.address}'") from None
        batch_id = uuid.uuid4().hex[:8]
        futures = {client.submit(work, handle, task, pure=False,
                                 key=f"shadowqr-part-{task.row}-{batch_id}"): task
                   for task in tasks}
        # ``connect``'s client is not the process-wide default: without its loop,
        # ``as_completed`` looks for a default client and finds none.
        for future in finished(list(futures), loop=client.loop):
            task = futures.pop(future)      # released as consumed: the cluster frees it
            try:
                result = future.result()
            except Exception as exc:  # the cluster lost the part (a worker died...)
                result = _lost(exc)
            future.release()
            del future
            yield task, result
    finally:
        if client.status == "running":
            if futures:
                client.cancel(list(futures))
        elif client in _MADE:
            # The scheduler went away: closing the client cancels its reconnection, which
            # Dask logs as an error with a traceback. The parts are recorded already.
            with _quiet_dask():
                client.close()


@contextmanager
def _quiet_dask():
    """Dask's client-side log handlers (stderr) silenced for the block."""
    from distributed.utils import silence_logging_cmgr

    with silence_logging_cmgr(logging.CRITICAL + 1, "distributed"), \
            silence_logging_cmgr(logging.CRITICAL + 1, "distributed.client"):
        yield


class PartLost(RuntimeError):
    """The cluster could not carve a part: every worker that took it died, or the cluster
    dropped it. The message is one line, for the manifest."""


def _lost(exc: Exception) -> PartLost:
    """``exc`` as a one-line ``PartLost``: Dask's messages run over several lines or name
    internals (task keys) that mean nothing to the person reading the manifest."""
    from distributed import KilledWorker
    from distributed.client import FutureCancelledError

    if isinstance(exc, KilledWorker):
        return PartLost(f"the {exc.allowed_failures + 1} worker(s) that ran it died, the last at "
                        f"{exc.last_worker.address}; see its log")
    if isinstance(exc, FutureCancelledError):
        if exc.reason == "scheduler-connection-lost":
            return PartLost("the connection to the Dask scheduler was lost")
        if exc.reason == "already forgotten":   # its input, the scattered Shared, was lost
            return PartLost("the Dask cluster dropped it: every worker holding the batch's "
                            "shared data died")
        return PartLost(f"the Dask cluster dropped it ({exc.reason})")
    return PartLost(f"{type(exc).__name__}: {' '.join(str(exc).split())}")


def connect(scheduler, timeout_s: float | None = None) -> tuple:
    """``(client, made_here)``: a ``distributed.Client`` of ``scheduler`` (an address, or a
    Client, returned as it is) that has workers running this shadowqr; one-line errors when
    Dask is missing, the address is not one, or the scheduler does not answer within
    ``timeout_s``."""
    try:
        from distributed import Client
        from distributed.comm import get_address_host_port
    except ImportError:
        raise MissingDependencyError("--executor dask needs Dask distributed: pip install "
                                     "'shadowqr[dask]'") from None
    if _is_client(scheduler):
        _check_workers(scheduler, WORKERS_TIMEOUT_S)
        return scheduler, False
    if not scheduler:
        raise OptionError("--executor dask needs --scheduler tcp://HOST:8786, the address "
                          "'dask scheduler' prints")
    try:
        get_address_host_port(str(scheduler))
    except ValueError as exc:
        raise OptionError(f"--scheduler {scheduler} is not a Dask scheduler address ({exc}); "
                          "give it as 'dask scheduler' prints it, e.g. tcp://HOST:8786") from None
    timeout_s = DASK_TIMEOUT_S if timeout_s is None else timeout_s
    client, failure = _bounded_client(Client, str(scheduler), timeout_s)
    if client is None:
        raise OptionError(f"cannot reach the Dask scheduler at {scheduler} within "
                          f"{timeout_s:g} s ({failure}); start one with 'dask scheduler' and "
                          f"workers with 'dask worker {scheduler}', or check the address (the "
                          "scheduler's port, 8786 by default, not the dashboard's)")
    try:
        _check_workers(client, WORKERS_TIMEOUT_S)
    except BaseException:
        client.close()
        raise
    _MADE.add(client)
    return client, True


def _bounded_client(Client, address: str, timeout_s: float) -> tuple:
    """``(client, None)``, or ``(None, why)`` when none is made within ``timeout_s``. Made in a
    helper thread: Dask's timeout does not cover its handshake, which a server that is not a
    Dask scheduler (the dashboard's port) never answers."""
    made: dict = {}
    lock = threading.Lock()

    def make():
        try:
            client = Client(address, timeout=timeout_s, set_as_default=False)
        except Exception as exc:  # refused, timed out, or a peer that is not Dask's
            made["why"] = type(exc).__name__
            return
        with lock:
            late = made.setdefault("client", client) is not client
        if late:
            client.close()            # given up on already: nobody else will close it

    thread = threading.Thread(target=make, name="shadowqr-dask-connect", daemon=True)
    thread.start()
    thread.join(timeout_s + 1.0)
    with lock:
        if thread.is_alive() and "client" not in made:
            made["client"] = None     # tells the thread it was given up on
            return None, "no answer"
    thread.join()
    if "why" in made:
        # The failed Client's __del__ closes it: now, while Dask's event loop runs, and not at
        # exit, where it waits twice the timeout on a stopped loop and prints a traceback.
        gc.collect()
    return made.get("client"), made.get("why")


def _check_workers(client, timeout_s: float) -> None:
    """One-line errors, before any carving, when the cluster has no worker within
    ``timeout_s`` or its workers have another shadowqr (or none): they unpickle this one's
    ``Embedder``."""
    address = client.scheduler.address
    try:
        client.wait_for_workers(1, timeout=timeout_s)
    except (OSError, ValueError):  # TimeoutError, or the scheduler went away
        raise OptionError(f"the Dask scheduler at {address} has no workers after "
                          f"{timeout_s:g} s; start them with 'dask worker {address} "
                          "--nthreads 1'") from None
    try:
        here = version("shadowqr")
    except PackageNotFoundError:  # run from a source tree: no installed version to compare
        return
    try:
        # importlib's own function, so that a worker without shadowqr can still answer.
        theirs = client.run(version, "shadowqr", on_error="return")
    except OSError as exc:  # the connection closed: the scheduler or a worker went away
        raise OptionError(f"the Dask cluster at {address} stopped answering "
                          f"({type(exc).__name__}); check 'dask scheduler' and its workers, "
                          "then run again") from None
    other = {w: v for w, v in theirs.items() if v != here}
    if other:
        worker, found = sorted(other.items(), key=str)[0]
        found = f"shadowqr {found}" if isinstance(found, str) else "no shadowqr"
        raise OptionError(f"the Dask worker {worker} has {found}, this process has shadowqr "
                          f"{here}; install shadowqr[dask] {here} on every worker")


def _is_client(scheduler) -> bool:
    return type(scheduler).__name__ == "Client" and hasattr(scheduler, "submit")
