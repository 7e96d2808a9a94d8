"""``shadowqr batch --executor dask --scheduler ADDRESS`` as users run it: a ``dask scheduler``
and a ``dask worker --nworkers 2`` started as separate processes (loopback only), the batch run
by the command line in a third, with another working directory than the workers'."""
from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import trimesh

pytest.importorskip("distributed", reason="distributed is not installed (shadowqr[dask])")

from shadowqr.batch import executors, manifest  # noqa: E402
from shadowqr.cli import main  # noqa: E402
from shadowqr.errors import OptionError  # noqa: E402

#: The batch's flags beside the input, OUTDIR and executor: four parts, the turn and azimuth
#: pinned to keep it short.
BATCH = ["--at", "0,0,10", "--text-template", "C-{n}", "--count", "4", "--version", "2",
         "--light-azimuth", "90", "--rotate", "0"]
#: Without a dashboard address, the processes' HTTP server listens on 0.0.0.0:8787 even with
#: ``--no-dashboard``: loopback only, and no clash with another cluster on the machine.
LOOPBACK = ("--no-dashboard", "--dashboard-address", "127.0.0.1:0")
#: Seconds any start-up or poll may take before the test gives up.
WAIT_S = 90.0


def _dask() -> str:
    found = Path(sys.executable).with_name("dask")
    if not found.exists() and shutil.which("dask") is None:
        pytest.skip("the dask command is not installed")
    return str(found) if found.exists() else shutil.which("dask")


@pytest.fixture
def cluster(tmp_path):
    """``start(workers=2, **env)`` starts a scheduler (and ``workers`` worker processes under
    one ``dask worker``) with ``env`` added to their environment; returns the address. Every
    process is killed when the test ends."""
    started: list[subprocess.Popen] = []
    here = tmp_path / "cluster"
    here.mkdir()

    def spawn(*args, env) -> subprocess.Popen:
        log = open(here / f"{args[0]}-{len(started)}.log", "wb")
        process = subprocess.Popen([_dask(), *args], cwd=here, stdout=log, stderr=log,
                                   env={**os.environ, **env}, start_new_session=True)
        log.close()
        started.append(process)
        return process

    def start(workers: int = 2, **env) -> str:
        file = here / "scheduler.json"
        spawn("scheduler", "--scheduler-file", str(file), "--host", "127.0.0.1", "--port", "0",
              *LOOPBACK, env=env)
        _until(lambda: file.exists() and "address" in file.read_text(), "the scheduler file")
        address = json.loads(file.read_text())["address"]
        if workers:
            spawn("worker", "--scheduler-file", str(file), "--nworkers", str(workers),
                  "--nthreads", "1", "--host", "127.0.0.1", *LOOPBACK,
                  "--local-directory", str(here), env=env)
            from distributed import Client

            with Client(address, timeout=WAIT_S, set_as_default=False) as client:
                client.wait_for_workers(workers, timeout=WAIT_S)
        return address

    yield start
    for process in started:
        try:
            os.killpg(process.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        process.wait(timeout=WAIT_S)


def _until(condition, what: str) -> None:
    deadline = time.monotonic() + WAIT_S
    while not condition():
        assert time.monotonic() < deadline, f"{what} did not come within {WAIT_S:g} s"
        time.sleep(0.1)


@pytest.fixture
def box_file(tmp_path) -> Path:
    path = tmp_path / "box.stl"
    trimesh.creation.box((80, 80, 20)).export(path)
    return path


def _cli(box_file: Path, out: Path, *flags, cwd: Path, **popen) -> subprocess.Popen:
    """``shadowqr batch`` as its own process, run in ``cwd``; its stderr is read by the test."""
    cwd.mkdir(exist_ok=True)
    return subprocess.Popen([sys.executable, "-m", "shadowqr", "batch", str(box_file), "-o",
                             str(out), *BATCH, *flags], cwd=cwd, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, **popen)


def _rows(out: Path) -> list[dict]:
    return json.loads((out / manifest.JSON_NAME).read_text())["rows"]


def _without_run_times(report: dict) -> dict:
    """A report but for the part's wall and CPU seconds, which no setting makes reproducible."""
    return {**report, "batch": {k: v for k, v in report["batch"].items()
                                if k not in ("seconds", "cpu_seconds")}}


@pytest.mark.slow
def test_a_cluster_of_separate_processes_makes_the_local_bytes(cluster, box_file, tmp_path,
                                                               monkeypatch):
    """With SOURCE_DATE_EPOCH set for the workers as for the client, the meshes are the local
    executor's byte for byte, and the reports too but for the seconds each part took."""
    address = cluster(SOURCE_DATE_EPOCH="0")
    remote = _cli(box_file, tmp_path / "dask", "--executor", "dask", "--scheduler", address,
                  cwd=tmp_path / "elsewhere", env={**os.environ, "SOURCE_DATE_EPOCH": "0"})
    monkeypatch.setenv("SOURCE_DATE_EPOCH", "0")
    assert main(["batch", str(box_file), "-o", str(tmp_path / "local"), *BATCH,
                 "--workers", "2"]) == 0
    _, err = remote.communicate(timeout=600)
    assert remote.returncode == 0, err
    assert "Traceback" not in err
    local, dask = _rows(tmp_path / "local"), _rows(tmp_path / "dask")
    assert [r["row"] for r in dask] == [1, 2, 3, 4]
    assert [{**r, "seconds": None} for r in dask] == [{**r, "seconds": None} for r in local]
    for rec in dask:
        assert rec["error"] == "" and rec["decoded"] is True
        assert (tmp_path / "dask" / rec["file"]).read_bytes() == \
            (tmp_path / "local" / rec["file"]).read_bytes()
        report, single = (json.loads((tmp_path / side / rec["report"]).read_text())
                          for side in ("dask", "local"))
        assert all(v is None for v in report["timings_s"].values())   # the workers' setting
        assert _without_run_times(report) == _without_run_times(single)


@pytest.mark.slow
def test_a_worker_killed_mid_batch_loses_no_row(cluster, box_file, tmp_path):
    """SIGKILL of the worker process carving a part. With no retries allowed (Dask's default
    retries would carve it again and never show the failed path), its parts are recorded as
    failed in one line, the others are made, the command ends with exit 1 and no traceback;
    ``--resume`` then finishes every row on the restarted worker."""
    from distributed import Client

    address = cluster(DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES="0")
    out = tmp_path / "out"
    run = _cli(box_file, out, "--executor", "dask", "--scheduler", address, cwd=tmp_path / "c")
    with Client(address, timeout=WAIT_S, set_as_default=False) as client:
        busy = []

        def carving():
            busy[:] = [w for w, keys in client.processing().items()
                       if any(str(k).startswith("shadowqr-part-") for k in keys)]
            return busy or run.poll() is not None

        _until(carving, "a part on a worker")
        assert run.poll() is None, "the batch ended before a worker could be killed"
        pid = client.run(os.getpid, workers=busy[:1])[busy[0]]
        os.kill(pid, signal.SIGKILL)
    _, err = run.communicate(timeout=600)
    assert "Traceback" not in err
    rows = _rows(out)
    assert [r["row"] for r in rows] == [1, 2, 3, 4]
    failed = [r for r in rows if r["error"]]
    assert run.returncode == 1 and failed, err
    for rec in failed:
        assert "\n" not in rec["error"] and "PartLost: the 1 worker(s) that ran it died" in \
            rec["error"] and rec["error"].endswith("run again with --resume")
        assert not (out / rec["file"]).exists()
    for rec in rows:
        if not rec["error"]:
            assert manifest.sha256_file(out / rec["file"]) == rec["sha256"]
    again = _cli(box_file, out, "--executor", "dask", "--scheduler", address, "--resume",
                 cwd=tmp_path / "c")
    _, err = again.communicate(timeout=600)
    assert again.returncode == 0, err
    assert [r["error"] for r in _rows(out)] == [""] * 4


# -- one-line errors, before any carving -------------------------------------------------------


def test_a_scheduler_without_workers_is_one_line(cluster, monkeypatch):
    address = cluster(workers=0)
    monkeypatch.setattr(executors, "WORKERS_TIMEOUT_S", 1.0)
    with pytest.raises(OptionError) as error:
        executors.connect(address)
    assert str(error.value) == (f"the Dask scheduler at {address} has no workers after 1 s; "
                                f"start them with 'dask worker {address} --nthreads 1'")


def test_a_server_that_is_not_a_scheduler_is_one_line_and_bounded(capsys, box_file, tmp_path,
                                                                 monkeypatch):
    """A port that accepts and never answers (as the dashboard's port does Dask's handshake):
    Dask's own timeout does not cover the handshake."""
    listener = socket.socket()
    listener.bind(("127.0.0.1", 0))
    listener.listen()
    accepted = []
    threading.Thread(target=lambda: accepted.append(listener.accept()), daemon=True).start()
    address = f"tcp://127.0.0.1:{listener.getsockname()[1]}"
    monkeypatch.setattr(executors, "DASK_TIMEOUT_S", 1.0)
    start = time.perf_counter()
    try:
        assert main(["batch", str(box_file), "-o", str(tmp_path / "out"), *BATCH,
                     "--executor", "dask", "--scheduler", address]) == 2
    finally:
        listener.close()
        for connection, _ in accepted:   # ends the handshake given up on
            connection.close()
    assert time.perf_counter() - start < 15
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"shadowqr: error: cannot reach the Dask scheduler at {address} "
                          "within 1 s (no answer)") and "\n" not in err
    assert accepted and not (tmp_path / "out").exists()


@pytest.mark.parametrize("address, says", [
    ("http://127.0.0.1:8787", "unknown address scheme 'http'"),
    ("127.0.0.1", "missing port number"),
])
def test_what_is_not_an_address_is_one_line(address, says):
    with pytest.raises(OptionError, match=f"--scheduler {address} is not a Dask scheduler "
                                          f"address \\({says}"):
        executors.connect(address)


def test_workers_with_another_shadowqr_are_refused():
    """The workers unpickle this process's Embedder: another version (or none) is refused."""
    from importlib.metadata import PackageNotFoundError, version

    class Client:                           # what ``connect`` asks of a caller's Client
        scheduler = type("Rpc", (), {"address": "tcp://127.0.0.1:8786"})()

        def __init__(self, versions):
            self.versions = versions

        def submit(self, *args, **kwargs):
            raise AssertionError("nothing is carved before the workers are checked")

        def wait_for_workers(self, n_workers, timeout):
            pass

        def run(self, function, *args, on_error):
            assert function is version and args == ("shadowqr",) and on_error == "return"
            return self.versions

    here = version("shadowqr")
    with pytest.raises(OptionError, match=f"the Dask worker tcp://w:2 has shadowqr 0.0.1, this "
                                          f"process has shadowqr {here}; install"):
        executors.connect(Client({"tcp://w:1": here, "tcp://w:2": "0.0.1"}))
    with pytest.raises(OptionError, match="the Dask worker tcp://w:1 has no shadowqr"):
        executors.connect(Client({"tcp://w:1": PackageNotFoundError("shadowqr")}))
    same = Client({"tcp://w:1": here})
    assert executors.connect(same) == (same, False)
