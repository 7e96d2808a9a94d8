"""``shadowqr batch``: a unique code on every part, from CSV rows or a numbered template."""
from __future__ import annotations

import argparse
import signal
import sys
from contextlib import contextmanager
from pathlib import Path

from ..batch import Interrupted, batch
from ..batch import manifest, payloads
from ..batch.executors import EXECUTORS
from ..config import AUTO, is_auto, parse_point
from ..errors import OptionError
from ..io.previews import SCAN_GUIDE
from .embed import add_code_args, options_from, scan_lines
from .progress import interactive

HELP = ("carve a unique QR code into each of many copies of a mesh (payloads from a CSV or a "
        "numbered template), on local processes or a Dask cluster")


def add_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("input", help="input mesh file")
    parser.add_argument("--at", required=True, metavar="X,Y,Z|auto",
                        help="the spot of every part's code (mm, after --scale), or 'auto'")
    parser.add_argument("-o", "--out", required=True, metavar="OUTDIR",
                        help="folder for the parts, their reports and manifest.csv/.json "
                             "(created if missing)")
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--csv", metavar="FILE",
                        help="payloads from a UTF-8 CSV file with a header, one line a part")
    source.add_argument("--text-template", metavar="TEXT",
                        help="payloads numbered with {n}, e.g. 'https://example.com/p/{n:06d}'")
    parser.add_argument("--column", metavar="NAME",
                        help="the CSV column holding the payload (default: the first)")
    parser.add_argument("--count", type=int, metavar="N", help="with --text-template: parts")
    parser.add_argument("--start", type=int, default=None, metavar="S",
                        help="with --text-template: the first n (default 1)")
    parser.add_argument("--name-template", default=payloads.DEFAULT_NAMES, metavar="NAME",
                        help="each part's file name from {n}, {row}, {payload} and the CSV "
                             "columns; the extension picks the format (default %(default)s)")
    parser.add_argument("--workers", type=int, default=None, metavar="N",
                        help="local worker processes (default: the cores; 1 works here)")
    parser.add_argument("--executor", default="local", choices=list(EXECUTORS),
                        help="where the parts are carved (default %(default)s)")
    parser.add_argument("--scheduler", default=None, metavar="tcp://HOST:8786",
                        help="with --executor dask: the scheduler's address")
    parser.add_argument("--resume", action="store_true",
                        help="keep the parts an interrupted run of this batch finished")
    parser.add_argument("--allow-duplicates", action="store_true",
                        help="carve payloads that appear more than once")
    parser.add_argument("--verify-sample", type=int, default=0, metavar="K",
                        help="path-trace K parts spread over the batch (shadowqr[verify])")
    add_code_args(parser, single=False)


def _rows(args) -> list:
    """The payload rows the flags describe; one-line errors for flags of the other source."""
    if args.csv is not None:
        for flag, value in (("--count", args.count), ("--start", args.start)):
            if value is not None:
                raise OptionError(f"{flag} goes with --text-template; a CSV has a part a line")
        return payloads.from_csv(args.csv, args.column)
    if args.column is not None:
        raise OptionError("--column goes with --csv")
    if args.count is None:
        raise OptionError("--text-template needs --count N, the number of parts")
    return payloads.from_template(args.text_template, args.count,
                                  1 if args.start is None else args.start)


def run(args) -> int:
    options = options_from(args)
    rows = _rows(args)
    at = AUTO if is_auto(args.at) else parse_point(args.at)
    out = Path(args.out)
    try:
        with _progress(len(rows)) as progress, _terminate_as_interrupt():
            records = batch(args.input, rows, at, out, options, names=args.name_template,
                            workers=args.workers, executor=args.executor,
                            scheduler=args.scheduler, resume=args.resume,
                            overwrite=args.overwrite, allow_duplicates=args.allow_duplicates,
                            verify_sample=args.verify_sample, progress=progress)
    except Interrupted as stop:
        made = sum(1 for r in stop.records if not r["error"])
        print(f"shadowqr: interrupted: {made} of {len(rows)} parts are in {out}/ and its "
              f"{manifest.CSV_NAME}; run the same command with --resume to finish", file=sys.stderr)
        return 130
    failures = [r for r in records if manifest.is_failure(r)]
    made = sum(1 for r in records if not r["error"])
    print(f"{made} of {len(records)} parts are in {out}/ ({out / manifest.CSV_NAME})"
          f"{_run_words(out, args.resume)}", file=sys.stderr)
    if failures:
        rows_text = ", ".join(str(r["row"]) for r in failures[:10])
        more = ", ..." if len(failures) > 10 else ""
        print(f"shadowqr: {len(failures)} part(s) failed (rows {rows_text}{more}): see the "
              f"error and verify columns of {out / manifest.CSV_NAME}", file=sys.stderr)
        return 1
    return 0


def _run_words(out: Path, resumed: bool) -> str:
    """What this run kept and carved (resumed), and the lamp and phone lines of the batch's
    one scan guide, from the manifest ``batch`` wrote."""
    written = manifest.read(out)
    document = written[0] if written else {}
    counts, words = document.get("run") or {}, ""
    if resumed and counts:
        words = (f"; kept {counts['kept']} from the earlier run, carved {counts['recarved']} "
                 f"again and {counts['new']} new")
    guide = out / SCAN_GUIDE
    if document.get("scan"):
        words += scan_lines(document["scan"])
        if guide.exists():
            words += f"\n  guide: {guide} (one for every part)"
    return words


@contextmanager
def _terminate_as_interrupt():
    """``kill`` (SIGTERM) stops the batch as Ctrl-C does: the manifest records what finished."""
    def stop(signum, frame):
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, stop)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


@contextmanager
def _progress(total: int):
    """``progress(done, total, record)`` for ``batch``: a bar with the rate and the time left
    on a terminal; elsewhere one line per failed part."""
    if not interactive():
        yield _report_failure(lambda line: print(line, file=sys.stderr))
        return
    from rich.console import Console
    from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn,
                               TimeElapsedColumn, TimeRemainingColumn)

    console = Console(stderr=True)
    columns = (TextColumn("batch"), BarColumn(), MofNCompleteColumn(),
               TextColumn("{task.fields[rate]}"), TimeElapsedColumn(), TextColumn("left"),
               TimeRemainingColumn())
    with Progress(*columns, console=console, transient=True) as bar:
        task = bar.add_task("batch", total=total, rate="")
        failure = _report_failure(lambda line: console.print(line, markup=False,
                                                              highlight=False))

        def update(done, total_, record):
            if record is None:           # the parts an earlier run finished: not this rate
                bar.reset(task, completed=done)
            bar.update(task, completed=done)
            speed = bar.tasks[0].speed
            bar.update(task, rate=f"{speed:.2f} parts/s" if speed else "")
            failure(done, total_, record)

        yield update


def _report_failure(emit):
    def update(done, total, record):
        if record is not None and record["error"]:
            emit(f"shadowqr: row {record['row']} failed: {record['error']}")
    return update
