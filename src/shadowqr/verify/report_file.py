"""Read a report.json from disk and check the keys the verifier and the sweep need."""
from __future__ import annotations

import json
import math
from pathlib import Path

from ..errors import InputError
from .render import frame_from_report

__all__ = ["load_report", "check_report"]

#: Report keys the verifier reads: section -> keys.
_NEEDED = {"frame": ("origin", "normal", "u", "v"), "light": ("direction",),
           "qr": ("modules", "module_size_mm")}
#: Keys the sweep reads besides those: it rebuilds the 2D symbol.
_NEEDED_BY_SWEEP = {"qr": ("version", "ecc", "mask")}
#: Keys whose values must be three finite numbers.
_VECTORS = {"frame.origin", "frame.normal", "frame.u", "frame.v", "light.direction"}
_HINT = "(write it with shadowqr embed, or add the key)"


def load_report(path, *, sweep: bool = False) -> dict:
    """Read a report.json and check the keys the verifier (``sweep``: and the 2D reference
    code) needs; raises InputError naming the first problem."""
    path = Path(path)
    report = _read_json(path)
    check_report(report, path, sweep=sweep)
    return report


def _read_json(path: Path) -> dict:
    if not path.exists():
        raise InputError(f"report not found: {path}; give the report.json shadowqr embed wrote")
    if not path.is_file():
        raise InputError(f"report is not a file: {path}")
    try:
        report = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise InputError(f"cannot read report {path}: {exc.strerror}") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"report {path} is not valid JSON ({exc}); give the report.json "
                         "shadowqr embed wrote") from None
    if not isinstance(report, dict):
        raise InputError(f"report {path} is not a JSON object; give the report.json "
                         "shadowqr embed wrote")
    return report


def check_report(report: dict, path, *, sweep: bool = False) -> None:
    """Raise InputError (naming ``path``) for the first missing or malformed key of ``report``.

    Parameters
    ----------
    report : the parsed report.json
    path : the file it came from, for the message
    sweep : also require the keys :func:`shadowqr.verify.sweep.reference_code` reads
    """
    needed = {k: list(v) for k, v in _NEEDED.items()}
    if sweep:
        for section, keys in _NEEDED_BY_SWEEP.items():
            needed[section] += list(keys)
    if not isinstance(report.get("payload"), str) or not report["payload"]:
        raise InputError(f"report {path} lacks 'payload' (the encoded text) {_HINT}")
    for section, keys in needed.items():
        block = report.get(section)
        if not isinstance(block, dict):
            raise InputError(f"report {path} lacks '{section}' {_HINT}")
        for key in keys:
            _check_key(block, f"{section}.{key}", key, path)
    try:
        frame_from_report(report)
    except (TypeError, ValueError) as exc:
        raise InputError(f"report {path}: {exc}") from None


def _check_key(block: dict, name: str, key: str, path) -> None:
    if block.get(key) is None:
        raise InputError(f"report {path} lacks '{name}' {_HINT}")
    value = block[key]
    if name in _VECTORS and not (isinstance(value, list) and len(value) == 3 and all(
            isinstance(x, (int, float)) and math.isfinite(x) for x in value)):
        raise InputError(f"report {path}: '{name}' must be three numbers, got {value!r}")
