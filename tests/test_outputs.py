"""Nothing a user owns is lost: outputs never land on the input, replace an existing file only
with --overwrite, and a failed write (full disk, quota, permission) is one line with nothing
partial left behind and every existing file intact."""
import errno
import json
import os
import subprocess
import sys

import pytest

from shadowqr.io import outputs
from shadowqr.cli import main
from conftest import box_mesh

EMBED = ["--text", "hello", "--at", "0,0,10", "--version", "1"]


@pytest.fixture
def box(tmp_path):
    path = tmp_path / "box.stl"
    path.write_bytes(box_mesh().export(file_type="stl"))
    return path


def _one_error_line(capsys) -> str:
    """The one error line a failed write ends in (the carving's own warnings may come
    before it)."""
    err = capsys.readouterr().err.strip().splitlines()
    rest = [line for line in err if not line.startswith("shadowqr: warning: ")]
    assert len(rest) == 1 and rest[0].startswith("shadowqr: error: "), err
    assert err[-1] == rest[0] and "Traceback" not in "".join(err)
    return rest[0]


@pytest.mark.parametrize("link", ["symlink", "hardlink"])
def test_output_that_is_the_input_through_a_link_is_refused(box, tmp_path, capsys, link):
    alias = tmp_path / "alias.stl"
    (os.symlink if link == "symlink" else os.link)(box, alias)
    before = box.read_bytes()
    assert main(["embed", str(box), "-o", str(alias), *EMBED, "--overwrite"]) == 2
    assert "never writes onto its input" in _one_error_line(capsys)
    assert box.read_bytes() == before


@pytest.mark.slow
def test_existing_outputs_need_overwrite(box, tmp_path, capsys):
    out = tmp_path / "part.stl"
    assert main(["embed", str(box), "-o", str(out), *EMBED]) == 0
    capsys.readouterr()
    mesh, report = out.read_bytes(), (tmp_path / "part.stl.report.json").read_bytes()
    assert main(["embed", str(box), "-o", str(out), *EMBED, "--version", "2"]) == 2
    assert f"{out} already exists" in _one_error_line(capsys)
    assert out.read_bytes() == mesh
    assert (tmp_path / "part.stl.report.json").read_bytes() == report
    assert main(["embed", str(box), "-o", str(out), *EMBED, "--version", "2",
                 "--overwrite"]) == 0
    assert json.loads((tmp_path / "part.stl.report.json").read_text())["qr"]["version"] == 2


def test_existing_previews_need_overwrite(box, tmp_path, capsys):
    previews = tmp_path / "previews"
    previews.mkdir()
    (previews / "Qad.png").write_bytes(b"mine")
    assert main(["embed", str(box), "-o", str(tmp_path / "o.stl"), *EMBED,
                 "--preview", str(previews)]) == 2
    assert "Qad.png already exists" in _one_error_line(capsys)
    assert (previews / "Qad.png").read_bytes() == b"mine"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["box.stl", "previews"]


@pytest.mark.slow
def test_stl_and_3mf_outputs_keep_their_own_reports(box, tmp_path):
    for ext in (".stl", ".3mf"):
        assert main(["embed", str(box), "-o", str(tmp_path / f"part{ext}"), *EMBED]) == 0
    for ext in (".stl", ".3mf"):
        report = json.loads((tmp_path / f"part{ext}.report.json").read_text())
        assert report["outputs"]["mesh"] == str(tmp_path / f"part{ext}")


def _listing(folder):
    return sorted(p.name for p in folder.iterdir())


@pytest.mark.parametrize("code, words", [
    (errno.ENOSPC, "the disk is full"),
    pytest.param(errno.EDQUOT, "quota", marks=pytest.mark.slow),
    pytest.param(errno.EACCES, "permission denied", marks=pytest.mark.slow)])
def test_a_failing_write_leaves_nothing_partial(box, tmp_path, capsys, monkeypatch, code,
                                                words):
    out = tmp_path / "part.stl"
    out.write_bytes(b"an older part\n")
    real = os.fsync
    calls = []

    def failing_fsync(fd):
        calls.append(fd)
        if len(calls) == 2:          # the second file: one is already staged
            raise OSError(code, os.strerror(code))
        return real(fd)

    monkeypatch.setattr(outputs.os, "fsync", failing_fsync)
    assert main(["embed", str(box), "-o", str(out), *EMBED, "--overwrite",
                 "--preview", str(tmp_path / "previews")]) == 2
    line = _one_error_line(capsys)
    assert words in line and "nothing was written" in line
    assert out.read_bytes() == b"an older part\n"
    assert _listing(tmp_path) == ["box.stl", "part.stl"]      # no temporaries, no folder


def _small_tmpfs(path):
    path.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=96k", "tmpfs", str(path)],
                          capture_output=True)
    return done.returncode == 0


@pytest.mark.slow
def test_a_full_disk_is_one_line(box, tmp_path):
    """A real full file system (a 96 kB tmpfs; needs root and mount): the mesh does not fit."""
    disk = tmp_path / "disk"
    if os.geteuid() != 0 or not _small_tmpfs(disk):
        pytest.skip("needs root and mount for a small tmpfs")
    try:
        (disk / "keep.txt").write_text("mine\n")
        done = subprocess.run([sys.executable, "-m", "shadowqr", "embed", str(box), "-o",
                               str(disk / "part.stl"), *EMBED, "--version", "3"],
                              capture_output=True, text=True)
        err = [line for line in done.stderr.strip().splitlines()
               if not line.startswith("shadowqr: warning: ")]       # the carving's own
        assert done.returncode == 2, done.stderr
        assert len(err) == 1 and "the disk is full" in err[0], done.stderr
        assert done.stderr.strip().splitlines()[-1] == err[0]
        assert _listing(disk) == ["keep.txt"]
        assert (disk / "keep.txt").read_text() == "mine\n"
    finally:
        subprocess.run(["umount", str(disk)], check=False)


def test_verify_folder_is_named_after_the_whole_mesh_name():
    from pathlib import Path

    from shadowqr.cli.verify import output_folder

    assert output_folder(None, Path("part.stl"), ".verify") == Path("part.stl.verify")
    assert output_folder(None, Path("part.3mf"), ".verify") == Path("part.3mf.verify")
