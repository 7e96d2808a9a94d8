"""A batch's manifest (``OUTDIR/manifest.csv`` and ``.json``: one record a part) and what a
resumed batch may keep, adopt or must carve again.

``manifest.json`` holds the batch's settings (what was asked, what was pinned) and the records;
``manifest.csv`` the same records as a table. Both are rewritten whole (temporary file and
rename) as parts finish, so a killed batch leaves the manifest of what it had finished.
"""
from __future__ import annotations

import csv
import hashlib
import io
import json
from dataclasses import dataclass, field
from pathlib import Path

from .._version import __version__
from ..errors import OptionError
from ..io.outputs import write_files

CSV_NAME, JSON_NAME = "manifest.csv", "manifest.json"
#: The manifest's columns, in order.
COLUMNS = ("row", "payload", "file", "report", "sha256", "version", "ecc", "mask", "turn_deg",
           "mean_depth_mm", "largest_step_mm", "decoded", "verify", "seconds", "error")


def record(row: int, payload: str, name: str, report_name: str, report: dict) -> dict:
    """A carved part's manifest record, from its report (the same for a part carved now and
    one adopted from an interrupted run)."""
    verification = report.get("verification")
    return {"row": row, "payload": payload, "file": name, "report": report_name,
            "sha256": report["batch"]["mesh_sha256"], "version": report["qr"]["version"],
            "ecc": report["qr"]["ecc"], "mask": report["qr"]["mask"],
            "turn_deg": report["rotate_deg"], "mean_depth_mm": report["metrics"]["mean_depth_mm"],
            "largest_step_mm": report["batch"]["largest_step_mm"],
            "decoded": report["metrics"]["decoded"],
            "verify": "" if verification is None else
            ("passed" if verification["passed"] else "failed"),
            "seconds": _blank(report["batch"]["seconds"]), "error": ""}


def _blank(value):
    return "" if value is None else value


def failed(row: int, payload: str, name: str, error: str, seconds=None) -> dict:
    """The record of a part that was not made (nothing of it is written)."""
    return {**{column: "" for column in COLUMNS}, "row": row, "payload": payload, "file": name,
            "seconds": _blank(seconds), "error": error}


def is_failure(rec: dict) -> bool:
    """The part was not made, or its sampled verification failed."""
    return bool(rec["error"]) or rec["verify"] == "failed"


def write(outdir: Path, settings: dict, records: dict) -> None:
    """Rewrite ``manifest.csv`` and ``manifest.json`` with ``records`` (row -> record)."""
    rows = [records[k] for k in sorted(records)]
    failures = sum(1 for r in rows if is_failure(r))
    document = {"tool": {"name": "shadowqr", "version": __version__}, "batch": settings,
                "summary": {"parts": settings["parts"], "recorded": len(rows),
                            "made": sum(1 for r in rows if not r["error"]),
                            "failed": failures}, "rows": rows}
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=COLUMNS, lineterminator="\n")
    writer.writeheader()
    writer.writerows({k: _cell(v) for k, v in r.items()} for r in rows)
    write_files({outdir / CSV_NAME: buffer.getvalue().encode(),
                 outdir / JSON_NAME: (json.dumps(document, indent=1) + "\n").encode()},
                overwrite=True)


def _cell(value) -> str:
    return ("true" if value else "false") if isinstance(value, bool) else str(value)


def read(outdir: Path) -> tuple[dict, dict] | None:
    """``(settings, records by row)`` of the manifest in ``outdir``, or None if there is none."""
    path = outdir / JSON_NAME
    if not path.exists():
        return None
    try:
        document = json.loads(path.read_text(encoding="utf-8"))
        return document["batch"], {int(r["row"]): r for r in document["rows"]}
    except (OSError, ValueError, KeyError, TypeError):
        raise OptionError(f"{path} is not a shadowqr batch manifest; choose another OUTDIR, or "
                          "pass --overwrite to start the batch again there") from None


@dataclass
class Plan:
    """What a (resumed) batch does with each part: ``keep`` (row -> record: finished),
    ``carve`` (rows to make) of which ``replace`` may overwrite its files (this batch's, left
    unfinished), and ``conflicts`` (files in the way that are not this batch's)."""

    keep: dict = field(default_factory=dict)
    carve: list = field(default_factory=list)
    replace: set = field(default_factory=set)
    conflicts: list = field(default_factory=list)


def classify(parts, outdir: Path, key: str, previous: dict | None, resume: bool) -> Plan:
    """Sort ``parts`` (payloads.Part, without a row error) into a ``Plan``.

    Resumed, a part is kept when its manifest record matches it and the file's SHA-256; it is
    adopted (kept, its record rebuilt from its report) when its report is this batch's and
    names the file's hash (a kill between the part's write and the manifest's); its files
    are replaced when its report is this batch's but the mesh is missing or another.
    """
    plan = Plan()
    previous = previous or {}
    for part in parts:
        mesh, report_path = outdir / part.name, outdir / part.report_name
        if not (mesh.exists() or report_path.exists()):
            plan.carve.append(part)
            continue
        if resume:
            kept = _finished(part, previous.get(part.row), mesh, report_path)
            report = None if kept else _own_report(part, report_path, key)
            if report is not None and mesh.exists() and \
                    sha256_file(mesh) == report["batch"]["mesh_sha256"]:
                kept = record(part.row, part.payload, part.name, part.report_name, report)
            if kept is not None:
                plan.keep[part.row] = kept
                continue
            if report is not None:
                plan.carve.append(part)
                plan.replace.add(part.row)
                continue
        plan.conflicts.append(mesh if mesh.exists() else report_path)
        plan.carve.append(part)
    return plan


def _finished(part, rec: dict | None, mesh: Path, report_path: Path) -> dict | None:
    """``rec`` if it records ``part`` made, with its report there and the mesh's hash."""
    if rec is None or rec.get("error") or rec.get("payload") != part.payload \
            or rec.get("file") != part.name or not (mesh.exists() and report_path.exists()):
        return None
    return rec if sha256_file(mesh) == rec.get("sha256") else None


def _own_report(part, path: Path, key: str) -> dict | None:
    """The part's report if it is this batch's (same key, row and payload)."""
    try:
        report = json.loads(path.read_text(encoding="utf-8"))
        own = report["batch"]["key"] == key and report["batch"]["row"] == part.row \
            and report["payload"] == part.payload
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return report if own else None


def remove_temporaries(outdir: Path, names) -> None:
    """Remove the temporary files a killed run left behind for ``names`` and the manifest
    (``io.outputs`` writes NAME through ``.NAME.<random>.tmp``); nothing else is touched."""
    ours = set(names) | {CSV_NAME, JSON_NAME}
    for path in outdir.glob(".*.tmp"):
        if path.name[1:-len(".tmp")].rsplit(".", 1)[0] in ours and path.is_file():
            path.unlink()


def sha256_file(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()
