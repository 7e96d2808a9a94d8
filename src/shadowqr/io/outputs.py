"""Writing results without losing anything the user owns.

Every output goes to a temporary file in its own folder and is renamed into place only when all
of a command's outputs are written, so a failure (a full disk, a quota, a permission) leaves no
partial file and every existing file as it was. An output is never the input, and an existing
file is replaced only when the caller says so (``--overwrite``).
"""
from __future__ import annotations

import errno
import os
import tempfile
from pathlib import Path
from typing import Iterable, Mapping

from ..errors import OptionError, OutputError

_REASONS = {errno.ENOSPC: "the disk is full", errno.EDQUOT: "the disk quota is exceeded",
            errno.EACCES: "permission denied", errno.EPERM: "permission denied",
            errno.EROFS: "the file system is read-only"}


def folder_of(path) -> Path:
    path = Path(path)
    return path.parent if str(path.parent) else Path(".")


def check_folder(folder) -> Path:
    """The folder must exist and be writable."""
    folder = Path(folder) if str(folder) else Path(".")
    if not folder.exists():
        raise OptionError(f"output folder does not exist: {folder}; create it first")
    if not folder.is_dir():
        raise OptionError(f"output folder is not a folder: {folder}")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise OptionError(f"output folder is not writable: {folder}; choose another place")
    try:
        # os.access says yes to root everywhere (/proc, a read-only mount): create and drop an
        # empty file, so the refusal comes before the work, not after it.
        with tempfile.TemporaryFile(dir=folder, prefix=".shadowqr-probe-"):
            pass
    except OSError as exc:
        why = _REASONS.get(exc.errno, exc.strerror or "it cannot hold a new file")
        raise OptionError(f"output folder is not writable: {folder} ({why}); choose another "
                          f"place") from None
    return folder


def same_file(a, b) -> bool:
    """``a`` and ``b`` name one file: the same path, a symlink to it, or a hard link."""
    a, b = Path(a), Path(b)
    if a.resolve() == b.resolve():
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:          # one of them does not exist
        return False


def check_outputs(outputs: Iterable, *, inputs: Iterable = (), overwrite: bool = False,
                  creates: Iterable = ()) -> None:
    """Refuse, before any work, outputs that would lose something: an output that is one of
    ``inputs``, a folder, or (without ``overwrite``) an existing file. The folders that will
    hold the outputs must exist, except ``creates`` (folders made for the outputs, which need a
    writable parent).
    """
    inputs = [Path(p) for p in inputs if p is not None]
    creates = {Path(p) for p in creates}
    existing = []
    for path in (Path(p) for p in outputs):
        for source in inputs:
            if same_file(path, source):
                raise OutputError(f"{path} is the input {source}; shadowqr never writes onto its "
                                  "input: choose another output name")
        if path.is_dir():
            raise OptionError(f"output {path} is a folder; give a file name")
        folder = folder_of(path)
        check_folder(folder_of(folder) if folder in creates and not folder.exists() else folder)
        if path.exists() and not overwrite:
            existing.append(path)
    if existing:
        more = f" (and {len(existing) - 1} more)" if len(existing) > 1 else ""
        raise OutputError(f"{existing[0]} already exists{more}; pass --overwrite to replace it, "
                          "or choose another name")


def write_files(files: Mapping, *, overwrite: bool = False, inputs: Iterable = (),
                creates: Iterable = ()) -> None:
    """Write ``{path: bytes}`` all or nothing, after :func:`check_outputs` (run again here: a
    file may have appeared while the command worked). The folders ``creates`` are made if
    missing (and removed again when the write fails)."""
    files = {Path(p): data for p, data in files.items()}
    check_outputs(files, inputs=inputs, overwrite=overwrite, creates=creates)
    created: list[Path] = []
    staged: list[tuple[str, Path]] = []
    current, renamed = None, 0
    try:
        for path, data in files.items():
            current = path
            folder = folder_of(path)
            if not folder.exists():
                folder.mkdir()
                created.append(folder)
            fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=folder)
            staged.append((tmp, path))
            with os.fdopen(fd, "wb") as handle:
                handle.write(data)
                handle.flush()
                os.fsync(handle.fileno())
            os.chmod(tmp, 0o644)
        for tmp, path in staged:
            current = path
            os.replace(tmp, path)
            renamed += 1
    except OSError as exc:
        raise OutputError(_write_failure(exc, current, renamed)) from None
    finally:
        for tmp, _ in staged:
            if os.path.exists(tmp):
                os.unlink(tmp)
        for folder in reversed(created):
            if folder.exists() and not any(folder.iterdir()):
                folder.rmdir()


def atomic_write_bytes(path, data: bytes) -> Path:
    """Write one file through a temporary file and a rename (replacing an existing one: the
    library writes where it is told; the CLI checks ``--overwrite`` first)."""
    write_files({path: data}, overwrite=True)
    return Path(path)


def _write_failure(exc: OSError, path, renamed: int) -> str:
    reason = _REASONS.get(exc.errno, exc.strerror or str(exc))
    done = ("nothing was written and existing files are unchanged" if renamed == 0 else
            f"{renamed} file(s) were already in place")
    return f"cannot write {path}: {reason}; {done}; free some space or choose a writable folder"
