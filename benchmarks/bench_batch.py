"""Batches: the marginal time of a part, the workers' memory, where a part's time goes, and a
long batch killed half way and resumed.

    python -m benchmarks.bench_batch [--count 100] [--configs local:1,local:2,dask:1,dask:2]
                                     [--separate 2] [--resume-count 1000]

(a config may give its own part count: ``local:1:30``).

``--count`` version-2 codes (the demo's payload numbered) on the demo spot, for each executor
and worker count: marginal seconds a part (the slope of the finishing times once every worker
has finished its first part), parts a second, the peak RSS of each worker process, and the mean
per-stage split of a part (its report's timings, plus the batch's serialisation). ``--separate``
times that many parts as separate ``shadowqr embed`` processes, the way without a batch.
``--resume-count`` runs a template batch of that many parts in a fresh process, kills it
(SIGKILL, the whole process group) once half of them are in the manifest, resumes it and counts
files and manifest rows. Writes ``benchmarks/results/batch.md``.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from benchmarks.common import BUNNY, RESULTS, load_average, machine, table, write_result
from shadowqr.batch import batch, manifest, payloads
from shadowqr.data import DEMO_AT, DEMO_OPTIONS

TEMPLATE = "https://example.com/p/{n:06d}"
CLI_OPTIONS = ["--module-size", str(DEMO_OPTIONS["module_size_mm"]), "--ecc",
               DEMO_OPTIONS["ecc"], "--version", str(DEMO_OPTIONS["version"])]
AT = ",".join(str(c) for c in DEMO_AT)


class PeakMemory:
    """Polls this process's descendants (the workers) for their peak RSS (VmHWM, MB)."""

    def __init__(self, every_s: float = 0.5):
        import psutil

        self.psutil, self.every_s = psutil, every_s
        self.peaks: dict[int, float] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._poll, daemon=True)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()

    def _poll(self):
        me = self.psutil.Process()
        while not self._stop.wait(self.every_s):
            for child in me.children(recursive=True):
                try:
                    with open(f"/proc/{child.pid}/status") as handle:
                        status = handle.read()
                except OSError:
                    continue
                for line in status.splitlines():
                    if line.startswith("VmHWM:"):
                        mb = int(line.split()[1]) / 1024
                        self.peaks[child.pid] = max(self.peaks.get(child.pid, 0.0), mb)

    def workers_mb(self) -> list[float]:
        """Peaks of the processes that did the work (the ones above 150 MB: a Dask nanny or a
        resource tracker is not a worker)."""
        return sorted(mb for mb in self.peaks.values() if mb > 150)


def self_peak_mb() -> float:
    import resource
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def run_config(executor: str, workers: int, count: int, folder: Path) -> dict:
    """One batch of ``count`` parts; its finishing times, memory and per-part stage times."""
    finished: list[float] = []
    rows = payloads.from_template(TEMPLATE, count)
    kwargs = {"workers": workers} if executor == "local" else {}
    cluster = client = None
    if executor == "dask":
        from distributed import Client, LocalCluster
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               host="127.0.0.1", dashboard_address=None)
        client = Client(cluster)
        kwargs = {"executor": "dask", "scheduler": client}
    start = time.perf_counter()
    try:
        with PeakMemory() as memory:
            records = batch(str(BUNNY), rows, DEMO_AT, folder, **DEMO_OPTIONS, **kwargs,
                            progress=lambda done, total, rec: rec is not None and
                            finished.append(time.perf_counter() - start))
    finally:
        if client is not None:
            client.close()
            cluster.close()
    wall = time.perf_counter() - start
    made = [r for r in records if not r["error"]]
    reports = [json.loads((folder / r["report"]).read_text()) for r in made]
    skip = max(workers, 1)
    marginal = (finished[-1] - finished[skip - 1]) / (len(finished) - skip) \
        if len(finished) > skip else float("nan")
    peaks = memory.workers_mb() if (executor == "dask" or workers > 1) else [self_peak_mb()]
    return {"executor": executor, "workers": workers, "count": count, "made": len(made),
            "wall_s": wall, "first_s": finished[0] if finished else float("nan"),
            "marginal_s": marginal, "peaks_mb": peaks, "reports": reports,
            "failed": [r["error"] for r in records if r["error"]][:3]}


def stage_split(reports: list[dict]) -> list[tuple[str, float]]:
    """Mean seconds a part per stage (its report's timings), and the batch's own share."""
    stages: dict[str, list[float]] = {}
    for report in reports:
        for stage, seconds in report["timings_s"].items():
            stages.setdefault(stage, []).append(seconds or 0.0)
    out = [(k, statistics.mean(v)) for k, v in stages.items() if k != "total"]
    total = statistics.mean(stages["total"])
    part = statistics.mean(r["batch"]["seconds"] for r in reports)
    cpu = statistics.mean(r["batch"]["cpu_seconds"] for r in reports)
    out.sort(key=lambda item: -item[1])
    return out + [("(embed total)", total), ("serialise mesh + report, hash", part - total),
                  ("(part in its worker, wall)", part), ("(part in its worker, CPU)", cpu)]


def separate_processes(count: int, folder: Path) -> list[float]:
    """Wall seconds of ``count`` parts, each a separate ``shadowqr embed`` process."""
    times = []
    for n in range(1, count + 1):
        out = folder / f"single_{n}.stl"
        start = time.perf_counter()
        subprocess.run([sys.executable, "-m", "shadowqr", "embed", str(BUNNY), "-o", str(out),
                        "--text", TEMPLATE.format(n=n), "--at", AT, *CLI_OPTIONS],
                       check=True, capture_output=True)
        times.append(time.perf_counter() - start)
    return times


def kill_and_resume(count: int, folder: Path, workers: int = 2) -> dict:
    """A ``count``-part template batch killed (SIGKILL to its process group) once half its
    parts are in the manifest, then resumed; what the folder holds after each."""
    command = [sys.executable, "-m", "shadowqr", "batch", str(BUNNY), "--at", AT, "-o",
               str(folder), "--text-template", TEMPLATE, "--count", str(count), "--workers",
               str(workers), *CLI_OPTIONS]
    start = time.perf_counter()
    first = subprocess.Popen(command, start_new_session=True, stdout=subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL)
    while first.poll() is None and _recorded(folder) < count // 2:
        time.sleep(2.0)
    os.killpg(first.pid, signal.SIGKILL)
    first.wait()
    killed_s = time.perf_counter() - start
    at_kill = {"rows": _recorded(folder), "meshes": len(list(folder.glob("*.stl"))),
               "reports": len(list(folder.glob("*.report.json"))),
               "temporaries": len(list(folder.glob(".*.tmp")))}
    start = time.perf_counter()
    resumed = subprocess.run(command + ["--resume"], capture_output=True, text=True)
    resumed_s = time.perf_counter() - start
    rows = json.loads((folder / manifest.JSON_NAME).read_text())["rows"]
    hashes_ok = all(manifest.sha256_file(folder / r["file"]) == r["sha256"] for r in rows
                    if not r["error"])
    shown = " ".join(command[2:]).replace(str(BUNNY), "bunny.ply").replace(str(folder), "OUTDIR")
    return {"command": shown, "count": count, "killed_s": killed_s,
            "at_kill": at_kill, "resumed_s": resumed_s, "exit": resumed.returncode,
            "rows": len(rows), "unique_rows": len({r["row"] for r in rows}),
            "errors": sum(1 for r in rows if r["error"]),
            "meshes": len(list(folder.glob("*.stl"))),
            "reports": len(list(folder.glob("*.report.json"))),
            "temporaries": len(list(folder.glob(".*.tmp"))), "hashes_ok": hashes_ok}


def _recorded(folder: Path) -> int:
    try:
        return len(json.loads((folder / manifest.JSON_NAME).read_text())["rows"])
    except (OSError, ValueError, KeyError):
        return 0


def report(runs: list[dict], separate: list[float], resumed: dict | None, load: tuple,
           count: int) -> str:
    head = ["executor", "workers", "parts made", "marginal s / part", "parts / s (marginal)",
            "CPU s / part (in its worker)", "first part s", "wall s (all, start-up included)",
            "peak RSS per worker, MB"]
    rows = [[r["executor"], r["workers"], f"{r['made']} / {r['count']}", f"{r['marginal_s']:.2f}",
             f"{1 / r['marginal_s']:.2f}",
             f"{statistics.mean(x['batch']['cpu_seconds'] for x in r['reports']):.2f}",
             f"{r['first_s']:.1f}", f"{r['wall_s']:.0f}",
             ", ".join(f"{mb:.0f}" for mb in r["peaks_mb"])
             + (" (this process)" if r["executor"] == "local" and r["workers"] == 1 else "")]
            for r in runs]
    lines = [f"# Batches\n\nVersion-{DEMO_OPTIONS['version']} codes "
             f"(`{TEMPLATE}`, n from 1; 'parts made' says how many) on the demo spot: the bundled bunny at "
             f"{DEMO_AT}, {DEMO_OPTIONS['module_size_mm']} mm modules, ECC "
             f"{DEMO_OPTIONS['ecc']}; light and turn settled by the first part. "
             f"{machine(load[0])}; load average {load[1]:.1f} at the end (the machine is "
             "shared: every figure is a wall time under that load).", "",
             "**Marginal s / part**: the slope of the parts' finishing times once every worker "
             "has finished its first part (start-up, the first part's settling run and the "
             "workers' first part left out). Dask runs on a `LocalCluster` of that many "
             "single-threaded worker processes on this machine.", "", *table(head, rows)]
    if separate:
        lines += ["", f"Without a batch, {len(separate)} parts as separate `shadowqr embed` "
                  f"processes: {statistics.mean(separate):.1f} s a part (median "
                  f"{statistics.median(separate):.1f} s)."]
    best = min(runs, key=lambda r: r["marginal_s"])
    lines += ["", f"## Where a part's time goes\n\nMean seconds a part ({best['executor']}, "
              f"{best['workers']} worker(s), from the parts' reports; 'serialise' is the "
              "batch's own work in the worker):", "",
              *table(["stage", "s / part"], [[k, f"{v:.3f}"] for k, v in
                                             stage_split(best["reports"])])]
    failures = [f for r in runs for f in r["failed"]]
    if failures:
        lines += ["", "Failed parts (first ones): " + "; ".join(failures)]
    configs = ",".join(f"{r['executor']}:{r['workers']}:{r['count']}" for r in runs)
    lines += ["", _resume_section(resumed), "",
              f"Run: `python -m benchmarks.bench_batch --count {count} --configs {configs} "
              f"--separate {len(separate)}" +
              (f" --resume-count {resumed['count']}`." if resumed else "`.")]
    return "\n".join(lines) + "\n"


def _resume_section(resumed: dict | None) -> str:
    if resumed is None:
        return ("## Killed and resumed\n\nNot run here (`--resume-count 0`). The run: "
                "`python -m benchmarks.bench_batch --configs '' --separate 0 --resume-count "
                "1000`.")
    k = resumed["at_kill"]
    return (f"## Killed and resumed\n\n`python -m {resumed['command']}`, killed with SIGKILL "
            f"(its whole process group) after {resumed['killed_s']:.0f} s, when "
            f"{k['rows']} rows were in the manifest: the folder then held {k['meshes']} meshes, "
            f"{k['reports']} reports and {k['temporaries']} temporary files. The same command "
            f"with `--resume` took {resumed['resumed_s']:.0f} s (exit {resumed['exit']}) and "
            f"left {resumed['meshes']} meshes, {resumed['reports']} reports, "
            f"{resumed['temporaries']} temporary files and {resumed['rows']} manifest rows "
            f"({resumed['unique_rows']} distinct, {resumed['errors']} with an error); every "
            f"mesh's SHA-256 matches its row: {'yes' if resumed['hashes_ok'] else 'NO'}.")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=100)
    parser.add_argument("--configs", default="local:1,local:2,dask:1,dask:2",
                        help="executor:workers[:parts], comma-separated ('' for none)")
    parser.add_argument("--separate", type=int, default=2)
    parser.add_argument("--resume-count", type=int, default=0)
    args = parser.parse_args(argv)
    start_load = load_average()
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for n, config in enumerate(c for c in args.configs.split(",") if c):
            executor, workers, *count = config.split(":")
            runs.append(run_config(executor, int(workers), int(count[0]) if count else args.count,
                                   tmp / f"run{n}"))
            print(f"{config}: {runs[-1]['marginal_s']:.2f} s / part, peaks "
                  f"{runs[-1]['peaks_mb']}", flush=True)
        separate = separate_processes(args.separate, tmp)
        resumed = kill_and_resume(args.resume_count, tmp / "resume") \
            if args.resume_count else None
    if runs:
        text = report(runs, separate, resumed, (start_load, load_average()), args.count)
    else:
        text = _with_resume_section(resumed, (start_load, load_average()))
    write_result("batch.md", text)
    print(text)
    return 0


def _with_resume_section(resumed: dict | None, load: tuple) -> str:
    """``results/batch.md`` with its killed-and-resumed section replaced (a run of that part
    alone: ``--configs ''``)."""
    old = (RESULTS / "batch.md").read_text(encoding="utf-8")
    head, _, rest = old.partition("## Killed and resumed")
    run_line = rest[rest.index("\nRun: "):] if "\nRun: " in rest else "\n"
    section = _resume_section(resumed) + (f" ({machine(load[0], system=False)}; load average "
                                         f"{load[1]:.1f} at the end.)" if resumed else "")
    count = resumed["count"] if resumed else 0
    return (head + section + "\n" + run_line.rstrip("\n") +
            f"\nResumed run: `python -m benchmarks.bench_batch --configs '' --separate 0 "
            f"--resume-count {count}`.\n")


if __name__ == "__main__":
    sys.exit(main())
