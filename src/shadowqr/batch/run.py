"""``shadowqr.batch``: a unique code on every part, the shared work done once.

The spot, the light, the turn and the QR version are settled once for the whole batch (one
scan guide serves every part): the point and module size as ``embed --at auto`` chooses them,
the turn and the light as ``embed`` chooses them, for the first row that can be carved at the
batch's version; every part is then ``embed`` with those pinned, carved by one shared
``Embedder`` (masks stay each payload's own). Parts run on an executor, and this process
writes their files and the manifest as they finish.
"""
from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np

from ..config import FLAGS, Options, is_auto, options_with, parse_point
from ..errors import MissingDependencyError, OptionError, OutputError, UserError
from ..io.outputs import check_folder, write_files
from ..io.previews import SCAN_GUIDE
from ..pipeline import Embedder, placement_summary, resolve
from ..report import jsonable
from ..surface.model import prepare
from . import executors, manifest
from .payloads import (DEFAULT_NAMES, Part, Row, check_duplicates, from_texts, name_parts,
                       plan_version)
from .work import Shared, Task, carve_part

#: The settings the first row settles for the whole batch.
PINNED = ("module_size_mm", "version", "rotate_deg", "light_azimuth_deg", "light_elevation_deg")
#: Seconds between manifest rewrites while parts finish (and always at the end).
MANIFEST_EVERY_S = 1.0


class Interrupted(KeyboardInterrupt):
    """The batch was interrupted; ``records`` holds what finished (in the manifest)."""

    def __init__(self, records: list[dict]):
        super().__init__()
        self.records = records


@dataclass(frozen=True)
class Settings:
    """What the whole batch shares: the point and the pinned options."""

    at: tuple
    options: Options
    key: str
    document: dict
    """The manifest's ``batch`` section."""


def batch(mesh, payloads, at, out, options: Options | None = None, *,
          names: str = DEFAULT_NAMES, workers: int | None = None,
          executor: str = "local", scheduler=None, resume: bool = False,
          overwrite: bool = False, allow_duplicates: bool = False, verify_sample: int = 0,
          progress: Callable[[int, int, dict], None] | None = None, **overrides) -> list[dict]:
    """Carve one part per payload into ``out``: meshes, their reports and the manifest.

    Parameters
    ----------
    mesh : str, os.PathLike, trimesh.Trimesh or Model
    payloads : sequence of str or of ``shadowqr.batch.payloads.Row``
        The payloads (strings: rows numbered ``n`` from 1), or rows from
        ``payloads.from_csv`` / ``payloads.from_template``.
    at : (3,) float or 'auto'
        The spot for every part.
    out : str or os.PathLike
        The output folder (created if missing; its parent must exist).
    options : Options, optional
        The embed options; keyword ``overrides`` replace single fields.
    names : str
        ``str.format`` template of each part's mesh file name (its extension picks the format).
    workers, executor, scheduler
        ``executor='local'``: ``workers`` processes (default: the cores; 1 runs here);
        ``'dask'``: the cluster at ``scheduler`` (an address or a ``distributed.Client``).
    resume : bool
        Keep the parts an earlier run of the same batch finished (file hash checked).
    overwrite, allow_duplicates : bool
        Replace files in the way; carve a payload that appears twice.
    verify_sample : int
        Path-trace this many parts, spread over the batch (needs mitsuba).
    progress : callable, optional
        ``progress(done, total, record)`` after each part.

    Returns
    -------
    list of dict
        The manifest records, by row (``manifest.COLUMNS``); ``error`` is '' for a made part.

    Notes
    -----
    Local workers are fresh ('spawn') processes that import the calling script first: call
    ``batch`` under ``if __name__ == "__main__":`` when ``workers`` may be above 1.

    Examples
    --------
    >>> import shadowqr, trimesh, tempfile
    >>> rows = shadowqr.batch(trimesh.creation.box((80, 80, 20)), ["A-1", "A-2"], (0, 0, 10),
    ...                       tempfile.mkdtemp() + "/parts", version=2, workers=1)
    >>> [(r["file"], r["decoded"], r["error"]) for r in rows]
    [('000001.stl', True, ''), ('000002.stl', True, '')]
    """
    options = options_with(options, overrides)
    out = Path(out)
    _check_request(out, executor, workers, scheduler, verify_sample)
    model = prepare(mesh, options.scale)
    job = _plan(model, payloads, at, out, options, names, resume, overwrite, allow_duplicates)
    client, own = executors.connect(scheduler) if executor == "dask" else (None, False)
    try:
        settings = _settle(model, at, job.options, job.plan.carve, job.request, job.key,
                           job.before, len(job.parts))
        tasks = _tasks(job, verify_sample, overwrite or not (out / SCAN_GUIDE).exists())
        settings.document["run"] = _run_counts(job)
        shared = None
        if tasks:
            shared = Shared(Embedder(model, settings.at, settings.options), job.key,
                            str(mesh) if isinstance(mesh, (str, Path)) else None)
            shared.carver.warm(tasks[0].payload)
        stream = executors.run_dask(carve_part, shared, tasks, client) if client else \
            executors.run_local(carve_part, shared, tasks, workers or executors.default_workers())
        replacing = job.plan.replace | ({t.row for t in tasks} if overwrite else set())
        out.mkdir(exist_ok=True)
        _collect(stream, out, settings.document, job.records, replacing, len(job.parts),
                 progress)
    finally:
        if own:
            client.close()
    return [job.records[k] for k in sorted(job.records)]


@dataclass(frozen=True)
class _Job:
    """A batch before it runs: its parts, identity, the earlier run's settings (resumed), what
    to keep and carve, the records known already (rows that cannot be carved, kept parts)."""

    parts: list
    request: dict
    key: str
    before: dict | None
    plan: manifest.Plan
    options: Options
    records: dict
    earlier: frozenset = frozenset()
    """The rows the earlier run's manifest records (resumed), made or failed."""


def _plan(model, payloads, at, out: Path, options: Options, names: str, resume: bool,
          overwrite: bool, allow_duplicates: bool) -> _Job:
    """Name the parts, settle the version, sort out what ``out`` already holds; one-line
    errors for anything in the way, before any carving."""
    parts = _named_parts(payloads, names, allow_duplicates)
    request = _request(model, at, options, names)
    key = hashlib.sha256(json.dumps(request, sort_keys=True).encode()).hexdigest()[:16]
    previous = manifest.read(out) if out.is_dir() else None
    before = _resumable(previous, request, key, out, resume, overwrite)
    if resume and out.is_dir():
        manifest.remove_temporaries(out, [n for p in parts for n in (p.name, p.report_name)])
    version = options.version if before is None else before["pinned"]["version"]
    version, parts = plan_version(parts, version, options.ecc)
    plan = manifest.classify([p for p in parts if p.error is None], out, key,
                             previous[1] if previous else None, resume)
    if plan.conflicts and not overwrite:
        more = f" (and {len(plan.conflicts) - 1} more)" if len(plan.conflicts) > 1 else ""
        raise OutputError(f"{plan.conflicts[0]} already exists{more} and is not a finished part "
                          "of this batch; pass --overwrite to replace it, or choose another "
                          "OUTDIR")
    records = {p.row: manifest.failed(p.row, p.payload, p.name, p.error)
               for p in parts if p.error is not None}
    records.update(plan.keep)
    earlier = frozenset(previous[1]) if resume and previous else frozenset()
    return _Job(parts, request, key, before, plan, replace(options, version=version), records,
                earlier)


def _tasks(job: _Job, verify_sample: int, guide: bool) -> list[Task]:
    """The parts to carve, ``verify_sample`` of them path-traced and, with ``guide``, the
    first drawing the batch's one scan guide (one guide serves every part)."""
    sampled = _sample(job.parts, verify_sample)
    tasks = [Task(p.row, p.payload, p.name, p.report_name, p.row in sampled)
             for p in job.plan.carve]
    if tasks and guide:
        tasks[0] = replace(tasks[0], guide=True)
    return tasks


def _run_counts(job: _Job) -> dict:
    """What this run does with the parts: kept from the earlier run, carved again (the
    earlier run failed them or left them unfinished), carved for the first time."""
    again = sum(1 for p in job.plan.carve if p.row in job.earlier)
    return {"kept": len(job.plan.keep), "recarved": again, "new": len(job.plan.carve) - again}


def _check_request(out: Path, executor: str, workers, scheduler, verify_sample) -> None:
    """One-line errors, before any work, for an OUTDIR that cannot be written and executor
    settings that do not go together."""
    if out.exists() and not out.is_dir():
        raise OptionError(f"OUTDIR {out} is a file; give a folder for the parts")
    check_folder(out if out.exists() else (out.parent if str(out.parent) else Path(".")))
    if executor not in executors.EXECUTORS:
        raise OptionError(f"--executor must be one of {', '.join(executors.EXECUTORS)}, got "
                          f"{executor!r}")
    if workers is not None and (not isinstance(workers, int) or workers < 1):
        raise OptionError(f"--workers must be a whole number, at least 1; got {workers!r}")
    if executor == "dask" and workers is not None:
        raise OptionError("--workers applies to --executor local; a Dask cluster has the "
                          "workers 'dask worker' started")
    if executor == "local" and scheduler is not None:
        raise OptionError("--scheduler needs --executor dask")
    if not isinstance(verify_sample, int) or verify_sample < 0:
        raise OptionError(f"--verify-sample must be a whole number of parts, got "
                          f"{verify_sample!r}")
    if verify_sample:
        from ..verify.render import mitsuba_missing

        missing = mitsuba_missing()
        if missing is not None:
            raise MissingDependencyError(f"--verify-sample: {missing}")


def _named_parts(payloads, names: str, allow_duplicates: bool) -> list[Part]:
    rows = list(payloads)
    if not rows:
        raise OptionError("the batch has no payloads: give at least one")
    if not isinstance(rows[0], Row):
        rows = from_texts(rows)
    parts = name_parts(rows, names)
    if not allow_duplicates:
        check_duplicates(parts)
    return parts


def _request(model, at, options: Options, names: str) -> dict:
    """What the user asked, as the batch's identity: a resumed batch must ask the same."""
    return {"mesh": model.name, "mesh_sha256": model.sha256, "faces": int(len(model.mesh.faces)),
            "at": "auto" if is_auto(at) else list(parse_point(at)),
            "options": jsonable(options.to_dict()), "names": names}


def _resumable(previous, request: dict, key: str, out: Path, resume: bool,
               overwrite: bool) -> dict | None:
    """The settings of the batch ``out`` holds, when it is resumed; errors when it holds one
    that may not be resumed or replaced."""
    if previous is None:
        return None
    settings = previous[0]
    if not resume:
        if overwrite:
            return None
        raise OutputError(f"{out / manifest.JSON_NAME} exists: {out} holds a batch already; "
                          "pass --resume to continue it, --overwrite to start it again, or "
                          "choose another OUTDIR")
    if settings.get("pinned") is None:
        return None                  # nothing was settled (no row could be carved)
    if settings.get("key") != key:
        raise OptionError(f"{out / manifest.JSON_NAME} is of a batch with other settings "
                          f"({_differences(settings.get('request') or {}, request)}); resume "
                          "with the command that started it, or choose another OUTDIR")
    return settings


def _differences(asked: dict, request: dict) -> str:
    """How ``request`` differs from the earlier run's ``asked``, flag by flag where it can."""
    before, now = asked.get("options") or {}, request.get("options") or {}
    named = [f"{FLAGS.get(k, k)} {_shown(before.get(k))} then, {_shown(now.get(k))} now"
             for k in now if before.get(k) != now[k]]
    others = [k for k in request if k != "options" and asked.get(k) != request[k]]
    names = {"mesh_sha256": "the mesh file's content", "faces": "the mesh's faces",
             "names": "--name-template", "at": "--at", "mesh": "the mesh's name"}
    return "; ".join(named + [f"{names.get(k, k)} differs" for k in others]) or \
        "the request differs"


def _shown(value) -> str:
    return "unset" if value is None else repr(value) if isinstance(value, str) else f"{value:g}" \
        if isinstance(value, float) else str(value)


def _settle(model, at, options: Options, parts: list, request: dict, key: str,
            before: dict | None, count: int) -> Settings:
    """The point and pinned options every part uses: an earlier run's when resumed, else
    what ``embed`` chooses for the first part (``parts[0]``) at the batch's version."""
    if before is not None:
        pinned = before["pinned"]
        return Settings(tuple(pinned["at"]), replace(options, **{k: pinned[k] for k in PINNED}),
                        key, {**before, "parts": count})
    document = {"key": key, "request": request, "parts": count, "pinned": None}
    if not parts:
        return Settings(None, options, key, document)
    first = parts[0]
    try:
        request = resolve(model, first.payload, at, options)
        at, options = request.at, request.options
        if None in (options.rotate_deg, options.light_azimuth_deg, options.light_elevation_deg):
            report = Embedder(model, at, options).embed(first.payload).report
            options = replace(options, rotate_deg=report["rotate_deg"],
                              light_azimuth_deg=report["light"]["azimuth_deg"],
                              light_elevation_deg=report["light"]["elevation_deg"])
    except UserError as exc:
        raise type(exc)(f"row {first.row}, whose part settles the batch's spot, light and "
                        f"turn: {exc}") from None
    document["pinned"] = {"at": list(at), **{k: getattr(options, k) for k in PINNED}}
    document["embed_options"] = _embed_flags(document["pinned"])
    if request.placement is not None:
        document["placement"] = jsonable(placement_summary(request.placement))
    return Settings(at, options, key, document)


def _embed_flags(pinned: dict) -> str:
    """The ``shadowqr embed`` flags that make any part alone (with the batch's other options)."""
    at = ",".join(repr(c) for c in pinned["at"])
    return (f"--at {at} --version {pinned['version']} --module-size {pinned['module_size_mm']!r} "
            f"--rotate {pinned['rotate_deg']!r} --light-azimuth {pinned['light_azimuth_deg']!r} "
            f"--light-elevation {pinned['light_elevation_deg']!r}")


def _sample(parts: list, count: int) -> set:
    """The rows of ``count`` parts spread evenly over the batch (first and last included)."""
    if count <= 0:
        return set()
    index = np.unique(np.round(np.linspace(0, len(parts) - 1, min(count, len(parts)))))
    return {parts[int(i)].row for i in index if parts[int(i)].error is None}


def _collect(stream, out: Path, document: dict, records: dict, replacing: set, total: int,
             progress) -> None:
    """Write each finished part and its record; the manifest every ``MANIFEST_EVERY_S``, at
    the end, and when interrupted (then ``Interrupted``)."""
    manifest.write(out, document, records)
    last = time.monotonic()
    try:
        if progress:
            progress(len(records), total, None)
        for task, result in stream:
            records[task.row] = _store(out, task, result, task.row in replacing)
            if getattr(result, "scan", None) is not None and "scan" not in document:
                document["scan"] = result.scan
            if time.monotonic() - last >= MANIFEST_EVERY_S:
                manifest.write(out, document, records)
                last = time.monotonic()
            if progress:
                progress(len(records), total, records[task.row])
    except KeyboardInterrupt:
        manifest.write(out, document, records)
        raise Interrupted([records[k] for k in sorted(records)]) from None
    finally:
        stream.close()
    manifest.write(out, document, records)


def _store(out: Path, task: Task, result, overwrite: bool) -> dict:
    """Write a finished part's files (report, then mesh); its record, or a failed one."""
    if isinstance(result, BaseException):
        return manifest.failed(task.row, task.payload, task.name,
                               f"the worker carving it stopped ({type(result).__name__}: "
                               f"{result}); run again with --resume")
    if not result.files:
        return result.record
    try:
        write_files({out / name: data for name, data in result.files}, overwrite=overwrite)
    except OutputError as exc:
        return manifest.failed(task.row, task.payload, task.name, str(exc),
                               result.record["seconds"])
    return result.record
