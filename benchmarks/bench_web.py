"""The browser app under load: a real ``shadowqr serve`` on loopback, 20 clients at once and
one sending bad requests, then a job's worker killed mid-job.

Run from the repository root::

    python -m benchmarks.bench_web [--clients 20]

Each client uploads its own small box (a different size each, so 20 meshes), ranks 3 spots,
embeds at the top face's centre (a fixed spot, to keep the run bounded), follows the job to
its end and downloads the part; a 429 (queue full) is retried after its Retry-After. The bad
client meanwhile sends text files as meshes, uploads over the size limit, unknown ids,
malformed JSON and bad options. Measured: per endpoint p50 / p95 latency and statuses, jobs
per minute, the count of 5xx answers (must be 0) and the server's RSS (and its workers').
Then one embed's worker process is sent SIGKILL mid-job: that job must end ``failed`` with a
message, and the next job ``done``. Stops by itself within ``--budget`` seconds (300).

Writes ``benchmarks/results/web.md``.
"""
from __future__ import annotations

import argparse
import os
import signal
import socket
import statistics
import subprocess
import sys
import threading
import time
from collections import defaultdict
from pathlib import Path

import httpx
import trimesh

from benchmarks.common import ROOT, load_average, machine, table, write_result

TEXT = "https://example.com/p/42"
#: The §4.1 carving only ('initial'): the whole embed path, a fraction of the optimizer's time,
#: so 20 embeds fit the run's budget on a small machine.
OPTIONS = {"version": 2, "ecc": "L", "module_size_mm": 1.5, "method": "initial"}
UPLOAD_MB = 1.0


class Log:
    """Every request's endpoint, status and latency, from all the clients' threads."""

    def __init__(self):
        self.lock = threading.Lock()
        self.rows: list[tuple[str, int, float]] = []

    def call(self, client: httpx.Client, method: str, url: str, endpoint: str, **kw):
        started = time.perf_counter()
        try:
            answer = client.request(method, url, **kw)
            status = answer.status_code
        except httpx.HTTPError:
            answer, status = None, 0          # no answer at all: counted as an error
        with self.lock:
            self.rows.append((endpoint, status, time.perf_counter() - started))
        return answer


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def start_server(port: int, workers: int) -> subprocess.Popen:
    command = [sys.executable, "-m", "shadowqr", "serve", "--port", str(port),
               "--workers", str(workers), "--max-queue", "8", "--job-timeout", "120",
               "--max-upload-mb", str(UPLOAD_MB)]
    server = subprocess.Popen(command, cwd=ROOT, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        try:
            if httpx.get(f"http://127.0.0.1:{port}/api/defaults", timeout=2).status_code == 200:
                return server
        except httpx.HTTPError:
            time.sleep(0.2)
    server.kill()
    raise SystemExit("shadowqr serve did not start within 60 s")


def children(pid: int) -> list[int]:
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                found.append(int(entry.name))
    return found


def rss_mb(pid: int) -> float:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return 0.0


def job_workers(server_pid: int) -> list[int]:
    """The job worker processes: the children of the server's forkserver."""
    for child in children(server_pid):
        cmdline = Path(f"/proc/{child}/cmdline").read_bytes()
        if b"forkserver" in cmdline:
            return children(child)
    return []


def sample_rss(server_pid: int, stop: threading.Event, peaks: dict) -> None:
    while not stop.wait(0.5):
        peaks["server"] = max(peaks.get("server", 0.0), rss_mb(server_pid))
        workers = sum(rss_mb(pid) for pid in job_workers(server_pid))
        peaks["workers"] = max(peaks.get("workers", 0.0), workers)


def follow(client, log: Log, job_id: str, deadline: float) -> dict:
    state = {"state": "unknown", "error": "no answer"}
    while time.monotonic() < deadline:
        answer = log.call(client, "GET", f"/api/jobs/{job_id}", "GET /api/jobs/{id}")
        if answer is not None and answer.status_code == 200:
            state = answer.json()
            if state["state"] in ("done", "failed"):
                return state
        time.sleep(0.5)
    return state


def client_run(base: str, index: int, log: Log, outcomes: list, deadline: float) -> None:
    """One user: upload a box, rank spots, embed at the top face, wait, download the part."""
    size = 70.0 + index                      # each client's own mesh
    box = trimesh.creation.box((size, size, 20.0)).export(file_type="stl")
    with httpx.Client(base_url=base, timeout=120) as client:
        answer = log.call(client, "POST", "/api/meshes", "POST /api/meshes",
                          files={"file": (f"box{index}.stl", box)})
        if answer is None or answer.status_code != 200:
            return outcomes.append(("upload", answer and answer.status_code))
        mesh_id = answer.json()["id"]
        log.call(client, "GET", f"/api/meshes/{mesh_id}/spots", "GET /api/meshes/{id}/spots",
                 params={"text": TEXT, "count": 3, "module_size": "1.5", "ecc": "L",
                         "version": 2})
        body = {"mesh_id": mesh_id, "text": TEXT, "at": [0.0, 0.0, 10.0], "options": OPTIONS}
        while time.monotonic() < deadline:
            answer = log.call(client, "POST", "/api/jobs", "POST /api/jobs", json=body)
            if answer is None or answer.status_code != 429:
                break
            time.sleep(min(float(answer.headers.get("Retry-After", 1)), 5.0))
        if answer is None or answer.status_code != 200:
            return outcomes.append(("submit", answer and answer.status_code))
        outcomes.append(("submitted", answer.json()["id"]))
        state = follow(client, log, answer.json()["id"], deadline)
        if state["state"] == "done":
            log.call(client, "GET", f"/api/jobs/{state['id']}/files/part.stl",
                     "GET /api/jobs/{id}/files/part.stl")
        outcomes.append((state["state"], state.get("error")))


def bad_client(base: str, log: Log, stop: threading.Event, limit: int = 300) -> None:
    """Malformed uploads, oversized files, unknown ids, malformed JSON, bad options."""
    big = b"solid x\n" + b"\0" * int((UPLOAD_MB + 1) * 2**20)
    cases = [
        ("POST", "/api/meshes", {"files": {"file": ("notes.stl", b"not a mesh\n" * 50)}}),
        ("POST", "/api/meshes", {"files": {"file": ("big.stl", big)}}),
        ("GET", "/api/meshes/0000000000000000/spots?text=x", {}),
        ("GET", "/api/jobs/nope", {}),
        ("GET", "/api/jobs/nope/files/part.stl", {}),
        ("DELETE", "/api/jobs/nope", {}),
        ("POST", "/api/jobs", {"content": b"{not json", "headers":
                               {"content-type": "application/json"}}),
        ("POST", "/api/jobs", {"json": {"mesh_id": "bunny", "text": "x", "at": [0, 0],
                                        "options": {"colour": "red"}}}),
    ]
    with httpx.Client(base_url=base, timeout=60) as client:
        for sent in range(limit):
            if stop.is_set():
                return
            method, url, kw = cases[sent % len(cases)]
            log.call(client, method, url, "bad requests", **kw)
            time.sleep(0.05)


def kill_mid_job(base: str, server_pid: int, log: Log) -> list[list]:
    """SIGKILL one job's worker mid-job: it fails with a message, the next job is done."""
    box = trimesh.creation.box((80.0, 80.0, 20.0)).export(file_type="stl")
    rows = []
    with httpx.Client(base_url=base, timeout=120) as client:
        mesh_id = client.post("/api/meshes", files={"file": ("box.stl", box)}).json()["id"]
        body = {"mesh_id": mesh_id, "text": TEXT, "at": [0.0, 0.0, 10.0],
                "options": {"version": 2}}
        job = submit(client, body)
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            state = client.get(f"/api/jobs/{job}").json()
            workers = job_workers(server_pid)
            if state["state"] == "running" and state["stage"] not in ("starting", "qr") \
                    and len(workers) == 1:        # ours alone: the one to kill
                break
            time.sleep(0.05)
        stage = state["stage"]
        os.kill(workers[0], signal.SIGKILL)
        killed = follow(client, log, job, time.monotonic() + 30)
        rows.append([f"SIGKILL of the worker (at stage `{stage}`)", killed["state"],
                     killed.get("error") or ""])
        after = submit(client, body)
        ended = follow(client, log, after, time.monotonic() + 120)
        rows.append(["the next job", ended["state"], ended.get("error") or ""])
    return rows


def submit(client: httpx.Client, body: dict, tries: int = 30) -> str:
    """A job's id, waiting out a full queue (429) as its Retry-After says."""
    for _ in range(tries):
        answer = client.post("/api/jobs", json=body)
        if answer.status_code != 429:
            return answer.json()["id"]
        time.sleep(min(float(answer.headers.get("Retry-After", 1)), 5.0))
    raise SystemExit("the queue stayed full for the kill test")


def percentile(values: list[float], share: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(round(share * (len(ordered) - 1))))]


def endpoint_rows(log: Log) -> list[list]:
    by = defaultdict(list)
    for endpoint, status, seconds in log.rows:
        by[endpoint].append((status, seconds))
    rows = []
    for endpoint, calls in sorted(by.items()):
        times = [1000 * s for _, s in calls]
        counts = defaultdict(int)
        for status, _ in calls:
            counts[status] += 1
        statuses = ", ".join(f"{code}×{n}" for code, n in sorted(counts.items()))
        rows.append([endpoint, len(calls), f"{percentile(times, 0.5):.0f}",
                     f"{percentile(times, 0.95):.0f}", f"{max(times):.0f}", statuses])
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--clients", type=int, default=20)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--budget", type=float, default=300.0, help="seconds for the whole run")
    args = parser.parse_args()
    load, started = load_average(), time.monotonic()
    deadline = started + args.budget - 60            # a minute left for the kill test
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    server = start_server(port, args.workers)
    log, outcomes, peaks, stop = Log(), [], {}, threading.Event()
    try:
        sampler = threading.Thread(target=sample_rss, args=(server.pid, stop, peaks))
        bad = threading.Thread(target=bad_client, args=(base, log, stop))
        users = [threading.Thread(target=client_run, args=(base, i, log, outcomes, deadline))
                 for i in range(args.clients)]
        load_started = time.monotonic()
        for thread in (sampler, bad, *users):
            thread.start()
        for thread in users:
            thread.join(max(1.0, deadline - time.monotonic() + 5))
        load_s = time.monotonic() - load_started
        stop.set()
        bad.join(30)
        with httpx.Client(base_url=base, timeout=60) as client:   # jobs the budget cut short
            for kind, job_id in list(outcomes):
                if kind == "submitted":
                    client.delete(f"/api/jobs/{job_id}")
        kills = kill_mid_job(base, server.pid, Log())
        sampler.join(5)
        final_rss = rss_mb(server.pid)
    finally:
        server.send_signal(signal.SIGINT)
        try:
            server.wait(30)
        except subprocess.TimeoutExpired:
            server.kill()
    total_s = time.monotonic() - started
    write_result("web.md", report(args, load, log, outcomes, peaks, final_rss, kills,
                                  load_s, total_s))
    print((Path(__file__).parent / "results" / "web.md").read_text())


def report(args, load, log, outcomes, peaks, final_rss, kills, load_s, total_s) -> str:
    outcomes = [o for o in outcomes if o[0] != "submitted"]
    done = sum(state == "done" for state, _ in outcomes)
    server_errors = sum(status >= 500 or status == 0 for _, status, _ in log.rows)
    throttled = sum(status == 429 for _, status, _ in log.rows)
    failed = [f"{state}: {error}" for state, error in outcomes if state != "done"]
    summary = [
        ["clients (each: upload, 3 spots, embed at a fixed spot, part download)",
         f"{args.clients} + 1 sending bad requests"],
        ["worker processes", args.workers],
        ["embeds done", f"{done} of {args.clients}" + (f" ({'; '.join(failed)})"
                                                      if failed else "")],
        ["throughput", f"{60 * done / load_s:.1f} embeds/min, "
                       f"{len(log.rows) / load_s:.1f} requests/s over {load_s:.0f} s"],
        ["5xx answers (or no answer)", server_errors],
        ["429 (queue full, retried after Retry-After)", throttled],
        ["server RSS: peak / at the end", f"{peaks.get('server', 0):.0f} / {final_rss:.0f} MB"],
        ["job workers' RSS, all at once: peak", f"{peaks.get('workers', 0):.0f} MB"],
        ["run time (start, load, kill test, stop)", f"{total_s:.0f} s"],
    ]
    lines = [
        "# The browser app under load",
        "",
        f"A real `shadowqr serve` on 127.0.0.1 (`--workers {args.workers} --max-queue 8 "
        f"--job-timeout 120 --max-upload-mb {UPLOAD_MB:g}`), {args.clients} client threads at "
        "once (httpx), each uploading its own box (70-89 mm), ranking 3 spots and embedding "
        f"`{TEXT}` (version 2-L, 1.5 mm modules, `method: initial`) at the top face's centre, while one more "
        "client sends text files as meshes, uploads over the limit, unknown ids, malformed "
        f"JSON and unknown options. {machine(load)}. `python -m benchmarks.bench_web`.",
        "",
        *table(["what", "measured"], summary),
        "",
        "Latency per endpoint (ms; `GET /api/jobs/{id}` is the clients' polling every 0.5 s):",
        "",
        *table(["endpoint", "requests", "p50", "p95", "max", "statuses"], endpoint_rows(log)),
        "",
        "A job's worker process killed mid-job (SIGKILL from outside, as the kernel's "
        "out-of-memory killer would):",
        "",
        *table(["job", "state", "error"], kills),
        "",
    ]
    return "\n".join(lines)


if __name__ == "__main__":
    main()
