"""A batch's parts: their payloads (CSV rows or a numbered template), file names and QR version.

Rows are numbered from 1 in input order (a CSV's header and blank lines not counted). Names come
from a ``str.format`` template over the row's fields: ``n`` (the template's number; the row for
a CSV), ``row``, ``payload`` and, for a CSV, every column by its header.
"""
from __future__ import annotations

import csv
import io
import string
from dataclasses import dataclass, field
from pathlib import Path

import segno

from ..code import qr
from ..errors import InputError, OptionError, PayloadError
from ..io.meshes import WRITE_EXTENSIONS

#: The names of the batch's own files, which no part may take.
MANIFEST_NAMES = ("manifest.csv", "manifest.json")
#: ``--name-template``'s default: numbered STL files.
DEFAULT_NAMES = "{n:06d}.stl"


@dataclass(frozen=True)
class Row:
    """One part's input: its number, payload and the fields its file name may use."""

    row: int
    payload: str
    fields: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Part:
    """One part to carve: its row, payload, mesh file name (in OUTDIR) and, when the row
    cannot be carved (empty payload, too long for the batch's version), why."""

    row: int
    payload: str
    name: str
    error: str | None = None

    @property
    def report_name(self) -> str:
        """The report beside the mesh, named as ``shadowqr embed`` names it."""
        return self.name + ".report.json"


def from_texts(texts, start: int = 1) -> list[Row]:
    """Rows of the payloads ``texts``, numbered ``n`` from ``start``."""
    return [Row(row=i + 1, payload=text, fields={"n": start + i}) for i, text in enumerate(texts)]


def from_template(template: str, count: int, start: int = 1) -> list[Row]:
    """``count`` rows whose payloads are ``template.format(n=...)``, ``n`` from ``start``.

    >>> [r.payload for r in from_template("https://example.com/p/{n:04d}", 2, start=9)]
    ['https://example.com/p/0009', 'https://example.com/p/0010']
    """
    if not isinstance(count, int) or count < 1:
        raise OptionError(f"--count must be a whole number of parts, at least 1; got {count!r}")
    texts = []
    for n in range(start, start + count):
        try:
            texts.append(template.format(n=n))
        except (KeyError, IndexError, ValueError, AttributeError) as exc:
            raise OptionError(f"--text-template {template!r} cannot be filled ({exc}); it may "
                              "use {n} only, e.g. 'https://example.com/p/{n:06d}'") from None
    return from_texts(texts, start)


def from_csv(path, column: str | None = None) -> list[Row]:
    """One row a data line of the CSV file ``path`` (UTF-8, a header first), the payload from
    ``column`` (default: the first column); every column is a field for the names."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise InputError(f"--csv {path} does not exist; give the CSV file of payloads") from None
    except UnicodeDecodeError:
        raise InputError(f"--csv {path} is not UTF-8 text; save it as a UTF-8 CSV") from None
    except OSError as exc:
        raise InputError(f"cannot read --csv {path}: {exc.strerror}") from None
    lines = [cells for cells in csv.reader(io.StringIO(text)) if cells]
    if not lines:
        raise InputError(f"--csv {path} is empty: it needs a header line naming the columns, "
                         "then one line per part")
    header, data = [h.strip() for h in lines[0]], lines[1:]
    column = header[0] if column is None else column
    if column not in header:
        raise OptionError(f"--column {column!r} is not a column of {path}; its columns are: "
                          + ", ".join(repr(h) for h in header))
    if not data:
        raise InputError(f"--csv {path} has a header but no rows: add one line per part")
    where = header.index(column)
    rows = []
    for i, cells in enumerate(data):
        values = dict(zip(header, cells + [""] * (len(header) - len(cells))))
        rows.append(Row(row=i + 1, payload=cells[where] if where < len(cells) else "",
                        fields={"n": i + 1, **values}))
    return rows


def name_parts(rows: list[Row], names: str = DEFAULT_NAMES) -> list[Part]:
    """The parts of ``rows`` with their file names; OptionError for a template that does not
    fill, a name that is not a plain mesh file name, or two rows with one name."""
    parts, seen = [], {}
    for row in rows:
        fields = {**row.fields, "row": row.row, "payload": row.payload}
        fields.setdefault("n", row.row)
        try:
            name = string.Formatter().vformat(names, (), fields)
        except (KeyError, IndexError) as exc:
            raise OptionError(f"--name-template {names!r} uses {exc}, which is not a field; "
                              f"the fields are: {', '.join(fields)}") from None
        except ValueError as exc:
            raise OptionError(f"--name-template {names!r} cannot be filled for row {row.row} "
                              f"({exc})") from None
        _check_name(name, row.row, names)
        if name in seen:
            raise OptionError(f"rows {seen[name]} and {row.row} would both be {name}: make "
                              "--name-template unique per row, e.g. with {n} or {row}")
        seen[name] = row.row
        parts.append(Part(row=row.row, payload=row.payload, name=name))
    return parts


def _check_name(name: str, row: int, names: str) -> None:
    bad = None
    if "/" in name or "\\" in name or "\0" in name:
        bad = "is not a plain file name (it holds a slash)"
    elif not name or name != name.strip() or name.startswith("."):
        bad = "is empty or starts with a dot or a space"
    elif name in MANIFEST_NAMES:
        bad = "is the batch's manifest"
    elif Path(name).suffix.lower() not in WRITE_EXTENSIONS:
        bad = f"does not end in {', '.join(WRITE_EXTENSIONS)}"
    if bad:
        raise OptionError(f"--name-template {names!r} gives {name!r} for row {row}, which {bad}; "
                          f"use a template such as '{DEFAULT_NAMES}'")


def check_duplicates(parts: list[Part]) -> None:
    """OptionError naming the first two rows with the same payload."""
    first = {}
    for part in parts:
        if part.payload and part.payload in first:
            raise OptionError(f"rows {first[part.payload]} and {part.row} hold the same payload "
                              f"{part.payload!r}; pass --allow-duplicates to carve both")
        first.setdefault(part.payload, part.row)


def plan_version(parts: list[Part], version: int | None, ecc: str) -> tuple[int | None, list[Part]]:
    """The QR version every part uses (``version`` if given, else the smallest holding the
    largest payload; None when no payload fits any) and ``parts`` with the reason each row
    cannot be carved at it: an empty payload, or one too long (the message names the
    version's capacity)."""
    smallest = {part.row: _smallest_version(part.payload, ecc) for part in parts if part.payload}
    if version is None:
        fitting = [v for v in smallest.values() if v is not None]
        version = max(fitting) if fitting else None
    out = []
    for part in parts:
        error = None
        if not part.payload:
            error = f"row {part.row}: the payload is empty"
        elif smallest[part.row] is None or version is None or smallest[part.row] > version:
            try:
                qr.encode(part.payload, version=version, ecc=ecc)
            except PayloadError as exc:
                error = f"row {part.row}: {exc}"
        out.append(Part(part.row, part.payload, part.name, error))
    return version, out


def _smallest_version(payload: str, ecc: str) -> int | None:
    """``qr.smallest_version`` with the mask fixed: the mask does not change the capacity, and
    choosing it is most of segno's time (a batch asks for thousands)."""
    try:
        return int(segno.make_qr(payload, error=ecc, boost_error=False, mask=0).version)
    except segno.DataOverflowError:
        return None
