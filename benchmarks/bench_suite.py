"""The evaluation suite: the paper's method against its baselines on every test model.

Run from the repository root::

    python -m benchmarks.bench_suite            # also run by ``python -m benchmarks``

Writes ``benchmarks/results/suite.md`` (also printed), ``suite.csv`` (one row per embed run and
per scaling case) and the figures ``suite_ambient_lit.png`` (paper Figs. 1/23) and
``suite_depth_bars.png`` (Fig. 22): every model at QR versions 3-6 with the methods optimized,
initial, pit and engrave (``suite_matrix``), the independent verifier on version 4, the
comparison with the baselines (``suite_tables``, ``suite_observations``) and the scaling of
``embed`` (``suite_scaling``). The matrix runs on ``--workers`` processes, the verifier and the
scaling cases alone, so their times and memory are undisturbed. About 7.5 minutes on 2 idle
cores.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import time

from benchmarks.common import (RESULTS, SUITE_MODELS, TEXT, load_average, machine, render,
                               write_csv, write_result)
from benchmarks.suite_figures import figure_ambient_lit, figure_depth_bars
from benchmarks.suite_matrix import VERIFY_VERSION, Suite, run_matrix, verify_pending
from benchmarks.suite_observations import observations
from benchmarks.suite_scaling import run_child, run_scaling, scaling_tables
from benchmarks.suite_tables import comparison, method_tables, verify_table
from shadowqr.verify import DEFAULT_SPP

#: Samples per pixel of the verifier: its CLI default. Fewer (``--verify-spp 32`` halves the
#: verifier's time) make the photos noisier, and noise hides a faint code, so the 'unreadable
#: under ambient light' half of the verdict gets easier to pass.
VERIFY_SPP = DEFAULT_SPP


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--child", default=None, help=argparse.SUPPRESS)
    parser.add_argument("--no-scaling", action="store_true", help="skip the scaling section")
    parser.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1), metavar="N",
                        help="processes for the method matrix (default: 2, or 1 on one core); "
                             "1 runs it in this process, one embed at a time")
    parser.add_argument("--verify-spp", type=int, default=VERIFY_SPP, metavar="N",
                        help=f"samples per pixel of the verifier (default {VERIFY_SPP}; the "
                             f"CLI's default is {DEFAULT_SPP})")
    return parser


def csv_rows(suite: Suite, scaling: list[dict]) -> list[dict]:
    """One flat row per run record and per scaling case."""
    rows = []
    for rec in suite.records:
        row = {"section": "methods"}
        for k, v in rec.items():
            if k in ("timings", "verify_conditions", "warnings", "verify_ambient_readers"):
                continue
            row[k] = " ".join(f"{c:g}" for c in v) if k == "at" else v
        for k, v in (rec.get("timings") or {}).items():
            row[f"t_{k}"] = v
        for o, ok in (rec.get("verify_conditions") or {}).items():
            row[f"verify_decoded_{o:+g}deg"] = ok
        if rec.get("warnings"):
            row["warnings"] = " | ".join(rec["warnings"])
        if rec.get("verify_ambient_readers"):
            row["verify_ambient_readers"] = " ".join(rec["verify_ambient_readers"])
        rows.append(row)
    for r in scaling:
        row = {"section": f"scaling_{r['kind']}"}
        for k, v in r.items():
            if k == "timings":
                for kk, vv in v.items():
                    row[f"t_{kk}"] = vv
            elif k != "kind":
                row[k] = v
        rows.append(row)
    return rows


def render_suite(suite: Suite, scaling: list[dict], spp: int, times: dict) -> str:
    """``suite.md`` from the records, the scaling rows and the phase ``times`` (s, load)."""
    methods, failures = method_tables(suite)
    compare, compare_fails, stats = comparison(suite)
    fields = {
        "text": repr(TEXT), "machine": machine(times["load"]),
        "models": "; ".join(f"**{k}**: {v.label}" for k, v in SUITE_MODELS.items()),
        "computed": sum(1 for r in suite.records if "wall_s" in r), "workers": suite.workers,
        "embed_s": f"{suite.embed_s:.0f}", "embed_cpu_s": f"{suite.embed_cpu_s:.0f}",
        "verify_runs": sum("verify_s" in r for r in suite.records),
        "verify_cpu_s": f"{suite.verify_cpu_s:.0f}",
        **{k: f"{times[k]:.0f}" for k in ("matrix_s", "verify_s", "scaling_s",
                                           "scaling_cpu_s", "wall")},
        "load_end": f"{times['load_end']:.1f}",
        "methods": methods, "failures": failures or ["- none"],
        "verify_version": VERIFY_VERSION, "verified": verify_table(suite),
        "spp": f"{spp} spp" + ("" if spp == DEFAULT_SPP else f"; the CLI default is {DEFAULT_SPP}"),
        "compare": compare, **stats,
        "compare_fails": [f"- {f}" for f in compare_fails or ["none"]],
        "observations": observations(suite), "scaling": scaling_tables(scaling),
    }
    return render("suite.md", fields)


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    if args.child:
        run_child(json.loads(args.child))
        return 0
    RESULTS.mkdir(parents=True, exist_ok=True)
    times = {"load": load_average()}
    t0 = time.perf_counter()
    suite = run_matrix(args.workers)
    times["matrix_s"] = time.perf_counter() - t0
    t = time.perf_counter()
    verify_pending(suite, args.verify_spp)
    times["verify_s"] = time.perf_counter() - t
    t = time.perf_counter()
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    scaling = [] if args.no_scaling else run_scaling()
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    times["scaling_cpu_s"] = (after.ru_utime + after.ru_stime) - (before.ru_utime
                                                                  + before.ru_stime)
    times["scaling_s"] = time.perf_counter() - t
    figure_ambient_lit(suite, RESULTS / "suite_ambient_lit.png")
    figure_depth_bars(suite, RESULTS / "suite_depth_bars.png")
    times["wall"] = time.perf_counter() - t0
    times["load_end"] = load_average()
    text = render_suite(suite, scaling, args.verify_spp, times)
    print(text)
    path = write_result("suite.md", text)
    write_csv("suite.csv", csv_rows(suite, scaling))
    print(f"wrote {path}, suite.csv, suite_ambient_lit.png, "
          f"suite_depth_bars.png ({times['wall']:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
