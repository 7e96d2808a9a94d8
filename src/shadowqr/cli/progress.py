"""A progress display on a terminal that switches itself off elsewhere (pipes, CI)."""
from __future__ import annotations

import os
import sys
from contextlib import contextmanager


def interactive() -> bool:
    return sys.stderr.isatty() and not os.environ.get("CI")


@contextmanager
def stage_progress(title: str):
    """Yields a callable ``report(stage_name)``; shows a spinner with the stage on a terminal."""
    if not interactive():
        yield lambda name: None
        return
    from rich.console import Console
    from rich.progress import Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

    console = Console(stderr=True)
    with Progress(SpinnerColumn(), TextColumn("{task.description}"), TimeElapsedColumn(),
                  console=console, transient=True) as bar:
        task = bar.add_task(title, total=None)
        yield lambda name: bar.update(task, description=f"{title}: {name}")
