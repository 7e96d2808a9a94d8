"""Wall time of whole commands, this checkout against an earlier commit.

    python -m benchmarks.bench_speed [--before REV ...] [--runs N]

Each case runs as a fresh process (``python -c`` calling the CLI, or the library for an
in-memory mesh), alternating before and after, ``--runs`` times each; the table gives the
median and the range. Each ``--before`` commit is checked out into a temporary git worktree
whose ``src`` goes first on ``PYTHONPATH``, so every side uses this checkout's installed
packages.
Writes ``benchmarks/results/speed.md``.
"""
from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks.common import BUNNY, ROOT, load_average, machine, table, write_result

TEXT = "https://example.com/p/42"
#: What ``results/speed.md`` compares against when no ``--before`` is given: the manifold3d 4
#: fix on the old layout, and the install issue's end (before the redesign).
DEFAULT_BEFORE = ("41343c3", "540e546")
#: (name, what it does, Python run in a fresh process; {out} is a scratch folder, {n} the run's
#: number: each run writes a new file, so no side needs an overwrite flag).
CASES = (
    ("demo", "`shadowqr demo` (CLI, whole process: the embed, the previews and the scan guide)",
     "from shadowqr.cli import main; import sys; sys.exit(main(['demo', '--out', "
     "'{out}/demo{n}']))"),
    ("bunny --at auto --module-size auto",
     "`shadowqr embed bunny.ply --at auto --module-size auto` (CLI, whole process)",
     "from shadowqr.cli import main; import sys; sys.exit(main(['embed', {bunny!r}, '-o', "
     "'{out}/{n}.stl', '--text', {text!r}, '--at', 'auto', '--module-size', 'auto']))"),
    ("sphere 1.3M faces at a point",
     "icosphere (8 subdivisions, 1,310,720 faces) r = 100 mm, version 3, 1.5 mm modules, "
     "at (0, 0, 100): the suite's largest scaling case",
     "import trimesh, shadowqr; m = trimesh.creation.icosphere(subdivisions=8, radius=100.0); "
     "shadowqr.embed(m, {text!r}, at=(0, 0, 100.0), version=3, module_size_mm=1.5)"),
)


def run_once(code: str, src: Path, out: Path) -> float:
    """Seconds of wall time for one fresh process running ``code`` with ``src`` on the path."""
    return run_printing(code, src, out)[0]


def run_printing(code: str, src: Path, out: Path) -> tuple[float, str]:
    """``run_once``'s seconds and what the process printed."""
    env = {"PYTHONPATH": str(src), "PATH": "/usr/bin:/bin", "HOME": str(out)}
    start = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", code], env=env, cwd=out,
                          capture_output=True, text=True, timeout=900)
    wall = time.perf_counter() - start
    if proc.returncode != 0:
        tail = (proc.stderr.strip().splitlines() or ["(no output)"])[-1]
        raise RuntimeError(f"{code[:60]}...: exit {proc.returncode}: {tail}")
    return wall, proc.stdout


#: optimize.md's timing case (bunny v4-M, 1.2 mm modules, its second spot): whole process, and
#: the report's modules + carve + post stages, printed by the run.
STAGES = ("modules", "carve", "post")
STAGE_CASE = ("bunny v4 second spot", "`shadowqr.embed` of the bunny, version 4-M, 1.2 mm "
              "modules at (7.8, -33.1, 123.9), optimize.md's timing case (library, whole "
              "process; its report's modules + carve + post stages in the second table)",
              "import json, shadowqr; r = shadowqr.embed({bunny!r}, {text!r}, "
              "at=(7.8, -33.1, 123.9), version=4, ecc='M', module_size_mm=1.2); "
              "print(json.dumps(r.report['timings_s']))")

#: The browser app's demo embed: the bundled bunny at the demo's spot and settings, from the
#: job's POST to its end, on a real ``shadowqr serve`` started for each run.
WEB_CASE = ("web demo embed", "the browser app's demo embed on a real `shadowqr serve` (from "
            "the job's POST to its end: the embed and its files, server start-up left out)")


#: Every case in run order (the web case has no Python of its own: ``web_demo_once``).
ALL_CASES = (*CASES, STAGE_CASE, (*WEB_CASE, None))


def web_demo_once(src: Path, out: Path, port: int = 8799) -> float:
    """Seconds from posting the demo's embed job to its end, on a fresh server."""
    import httpx

    from shadowqr.data import DEMO_AT, DEMO_OPTIONS, DEMO_TEXT

    env = {"PYTHONPATH": str(src), "PATH": "/usr/bin:/bin", "HOME": str(out)}
    server = subprocess.Popen([sys.executable, "-m", "shadowqr", "serve", "--port", str(port)],
                              env=env, cwd=out, stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)
    base = f"http://127.0.0.1:{port}"
    try:
        with httpx.Client(base_url=base, timeout=30.0) as client:
            for _ in range(300):
                try:
                    client.get("/api/defaults")
                    break
                except httpx.TransportError:
                    time.sleep(0.1)
            mesh = client.post("/api/meshes/bundled").json()["id"]
            start = time.perf_counter()
            job = client.post("/api/jobs", json={"mesh_id": mesh, "text": DEMO_TEXT,
                                                 "at": list(DEMO_AT),
                                                 "options": DEMO_OPTIONS}).json()["id"]
            while (state := client.get(f"/api/jobs/{job}").json())["state"] not in \
                    ("done", "failed"):
                time.sleep(0.1)
            wall = time.perf_counter() - start
            if state["state"] != "done":
                raise RuntimeError(f"web demo job failed: {state.get('error')}")
            return wall
    finally:
        server.terminate()
        server.wait(timeout=30)


def worktree(rev: str, where: Path) -> Path:
    subprocess.run(["git", "worktree", "add", "--detach", "-f", str(where), rev], cwd=ROOT,
                   check=True, capture_output=True)
    return where


def measure(sides: dict[str, Path], runs: int, out: Path) -> tuple[dict, dict]:
    """({case: {side: [seconds, ...]}}, {side: [modules + carve + post seconds, ...]}), the
    sides alternating run by run."""
    times: dict = {name: {side: [] for side in sides} for name, _, _ in ALL_CASES}
    stages: dict = {side: [] for side in sides}
    n = 0
    for name, _, template in ALL_CASES:
        for _ in range(runs):
            for side, src in sides.items():
                n += 1
                if template is None:
                    wall = web_demo_once(src, out)
                else:
                    code = template.format(bunny=str(BUNNY), text=TEXT, out=out, n=n)
                    wall, printed = run_printing(code, src, out)
                    if name == STAGE_CASE[0]:
                        timings = json.loads(printed.strip().splitlines()[-1])
                        stages[side].append(sum(timings.get(k, 0.0) for k in STAGES))
                times[name][side].append(wall)
                print(f"{name} [{side}]: {wall:.1f} s", flush=True)
    return times, stages


def spread(values: list[float]) -> str:
    return f"{statistics.median(values):.1f} ({min(values):.1f}–{max(values):.1f})"


def ratio_row(name: str, values: dict, sides: dict, before: list[str], fmt=spread) -> list:
    after = statistics.median(values["after"])
    return [name] + [fmt(values[side]) for side in sides] + \
        [f"{after / statistics.median(values[rev]):.2f}" for rev in before]


def report(times: dict, stages: dict, sides: dict, runs: int, before: list[str],
           load: tuple) -> str:
    head = ["case"] + [f"{side} median (min–max), s" for side in sides]
    head += [f"after / {rev}" for rev in before]
    rows = [ratio_row(name, times[name], sides, before) for name, _, _ in ALL_CASES]
    fine = lambda v: f"{statistics.median(v):.2f} ({min(v):.2f}–{max(v):.2f})"
    stage_rows = [ratio_row("modules + carve + post (report stages)", stages, sides, before,
                            fine)]
    cases = "\n".join(f"- **{name}**: {what}" for name, what, _ in ALL_CASES)
    compared = (", ".join(f"`{rev}`" for rev in before) + " against this checkout (after)") \
        if before else "this checkout"
    return (f"# Speed of whole commands\n\n{compared}, {runs} runs each, alternating, each a "
            f"fresh process (Python start-up, imports and mesh loading included). "
            f"{machine(load[0])}; load average {load[1]:.1f} at the end.\n\n{cases}\n\n" +
            "\n".join(table(head, rows)) + f"\n\n{STAGE_CASE[0]}, the optimization's own "
            "stages from the same runs' reports:\n\n" + "\n".join(table(head, stage_rows)) +
            "\n\nRun: `python -m benchmarks.bench_speed" +
            "".join(f" --before {rev}" for rev in before) + f" --runs {runs}`.\n")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--before", metavar="REV", action="append",
                        help="also time this git revision (repeatable; default: "
                             f"{' '.join(DEFAULT_BEFORE)})")
    parser.add_argument("--runs", type=int, default=3)
    args = parser.parse_args(argv)
    args.before = args.before or list(DEFAULT_BEFORE)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        (tmp / "out").mkdir()
        sides = {rev: worktree(rev, tmp / f"before{i}") / "src"
                 for i, rev in enumerate(args.before)}
        sides["after"] = ROOT / "src"
        try:
            start = load_average()
            times, stages = measure(sides, args.runs, tmp / "out")
            text = report(times, stages, sides, args.runs, args.before,
                          (start, load_average()))
        finally:
            for i, _ in enumerate(args.before):
                subprocess.run(["git", "worktree", "remove", "--force", str(tmp / f"before{i}")],
                               cwd=ROOT, capture_output=True)
    write_result("speed.md", text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
