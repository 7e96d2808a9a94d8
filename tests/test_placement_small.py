"""``--at auto --module-size auto`` on parts too small for 1.2 mm modules (issue 18): the size
goes down to 0.8 mm, the report warns below 1.2 mm, and where nothing fits the command says so
in one line with the sizes.

A version-2 code is 33 modules a side with its quiet zone, and the search wants a module of
surface beyond it each side: 35 modules. On a 40 mm square face 1.2 mm modules (42 mm) cannot
fit and 1.0 mm (35 mm, in the light's turn) can; on a 28 mm face even 0.8 mm (28 mm) cannot.
"""
from __future__ import annotations

import json
import re

import pytest
import trimesh

from shadowqr.cli import main
from shadowqr.config import Options
from shadowqr.placement import check_spots

TEXT = "https://example.com/p/42"


def _box_file(tmp_path, side: float):
    path = tmp_path / f"box{side:g}.stl"
    trimesh.creation.box((side, side, 10.0)).export(path)
    return path


def _embed(path, out, *extra) -> list[str]:
    return ["embed", str(path), "-o", str(out), "--text", TEXT, "--at", "auto",
            "--module-size", "auto", "--version", "2", "--method", "initial", *extra]


@pytest.mark.slow
def test_auto_size_goes_below_the_floor_where_it_does_not_fit(tmp_path, capsys):
    path, out = _box_file(tmp_path, 40.0), tmp_path / "out.stl"
    assert main(_embed(path, out)) == 0, capsys.readouterr().err
    report = json.loads(out.with_name(out.name + ".report.json").read_text())
    size = report["qr"]["module_size_mm"]
    assert 0.8 <= size < 1.2
    tried = report["qr"]["module_size_auto"]["tried"]
    # The readability floor first (refused), then down in 0.1 mm steps to the first that fits.
    assert tried[0] == [1.2, None] and tried[-1][0] == size and tried[-1][1] is not None
    assert [t[0] for t in tried] == [round(1.2 - 0.1 * k, 4) for k in range(len(tried))]
    # The oracle: the exact tier itself refuses 1.2 mm at the spot chosen, accepts the size.
    at = report["placement"]["at"]
    refused, accepted = (check_spots(trimesh.load(path), TEXT, [at],
                                     Options(version=2, module_size_mm=m))[0]
                         for m in (1.2, size))
    assert refused is None and accepted is not None
    assert report["metrics"]["decoded"] is True
    named = re.compile(rf"\b{size:g}(\.0+)? mm\b.*below 1\.2 mm")
    assert any(named.search(w) for w in report["warnings"])
    assert named.search(capsys.readouterr().err)     # the warning on the command line


@pytest.mark.slow
def test_no_spot_is_one_line_with_the_sizes(tmp_path, capsys):
    path, out = _box_file(tmp_path, 28.0), tmp_path / "out.stl"
    assert main(_embed(path, out)) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "Traceback" not in err
    assert not out.exists()
    # The code's side at the smallest size, and the largest square the surface has.
    assert "26.4 mm code" in err and "0.8 mm modules" in err
    room = float(re.search(r"holds about a ([\d.]+) mm square", err).group(1))
    assert 20.0 <= room < 28.0
    assert "smaller --module-size" not in err      # auto has tried the smallest


@pytest.mark.slow
def test_a_region_whose_edge_faces_away_is_refused_not_a_traceback(data_dir, tmp_path, capsys):
    # The solid vase's base rim: a 1.2 mm code there once crashed the surface fill (no face
    # facing the scanner at the region's edge); the search must go on to a spot that works.
    code = main(["embed", str(data_dir / "vase_solid_gcf.off"), "-o", str(tmp_path / "v.stl"),
                 "--scale", "99.97", "--at", "auto", "--module-size", "auto", "--text", TEXT])
    assert code == 0, capsys.readouterr().err
    assert (tmp_path / "v.stl").exists()
