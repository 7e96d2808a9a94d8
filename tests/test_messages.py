"""What shadowqr says when something is missing or had to give way: one true line."""
import json
import sys

import pytest

import shadowqr
from shadowqr.cli import main
from conftest import box_mesh

INSTALL = "pip install 'shadowqr[verify]'"


@pytest.fixture
def box(tmp_path):
    path = tmp_path / "box.stl"
    path.write_bytes(box_mesh().export(file_type="stl"))
    return path


@pytest.fixture
def no_mitsuba(monkeypatch):
    monkeypatch.setitem(sys.modules, "mitsuba", None)     # import mitsuba -> ImportError


def _errors(err: str) -> list[str]:
    assert "Traceback" not in err
    return [line for line in err.splitlines() if line.startswith("shadowqr: error: ")]


def test_verify_without_mitsuba_names_the_install(no_mitsuba, box, tmp_path, capsys):
    report = tmp_path / "r.json"
    report.write_text("{}")
    assert main(["verify", str(box), "--report", str(report)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1
    assert INSTALL in _errors(err)[0]
    assert not (tmp_path / "box.stl.verify").exists()


def test_embed_verify_without_mitsuba_still_writes(no_mitsuba, box, tmp_path, capsys):
    out = tmp_path / "part.stl"
    code = main(["embed", str(box), "-o", str(out), "--text", "hello", "--at", "0,0,10",
                 "--version", "1", "--verify"])
    err = capsys.readouterr().err
    assert code == 2
    errors = _errors(err)
    assert len(errors) == 1 and INSTALL in errors[0] and "written" in errors[0]
    report = json.loads((tmp_path / "part.stl.report.json").read_text())
    assert out.exists() and report["metrics"]["decoded"]
    assert any(INSTALL in w for w in report["warnings"])
    assert "verification" not in report


@pytest.mark.slow
def test_a_low_light_says_once_what_was_carved():
    """At 3° no optimized plan of any turn reads: one warning names the layout that failed,
    and what was carved instead, matching the report."""
    result = shadowqr.embed(box_mesh(), "hello", at=(0, 0, 10), light_elevation_deg=3.0)
    metrics = result.report["metrics"]
    about_plan = [w for w in result.report["warnings"] if "carv" in w]
    assert len(about_plan) == 1, result.report["warnings"]
    warning = about_plan[0]
    assert "failed its check" in warning
    assert metrics["fallback_plan"] and f"carved {metrics['fallback_plan']}" in warning
    assert metrics["decoded"]
    if metrics["method"] == "initial (fallback)":
        assert "§4.1 initial carving" in warning
    assert f"mask {result.report['qr']['mask']} turned {result.report['rotate_deg']:g}°" \
        in warning
