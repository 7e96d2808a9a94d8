"""Height caps (--max-height, --max-depth), layouts that fall through, and thin shells that
carve outward (issue: less visible, working on the parts people print)."""
from __future__ import annotations

import pytest
import trimesh

import shadowqr
from shadowqr.cli import main
from shadowqr.config import Options
from shadowqr.errors import HeightError, PlacementError, UserError
from shadowqr.pipeline import choose_layouts
from shadowqr.surface import spot

from shell_mesh import thin_vase, vase_profile

TEXT = "https://example.com/p/42"


@pytest.mark.parametrize("flag, value", [("--max-height", "-1"), ("--max-depth", "0")])
def test_a_cap_out_of_range_is_one_line_and_exit_2(tmp_path, capsys, flag, value):
    mesh = tmp_path / "box.stl"
    trimesh.creation.box((40, 40, 10)).export(mesh)
    code = main(["embed", str(mesh), "-o", str(tmp_path / "out.stl"), "--text", TEXT,
                 "--at", "0,0,5", flag, value])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and flag in err[0]
    assert not (tmp_path / "out.stl").exists()


def test_the_default_carving_stays_within_max_height(carved_box):
    metrics = carved_box.report["metrics"]
    assert metrics["max_outward_mm"] <= Options().max_height_mm + 1e-6
    assert metrics["decoded"]


@pytest.mark.slow
def test_a_lower_max_height_bounds_the_outward_carving(flat_box, carved_box):
    result = shadowqr.embed(flat_box, "HELLO", (0.0, 0.0, 10.0), version=2, max_height_mm=0.3)
    metrics = result.report["metrics"]
    assert metrics["decoded"]
    assert metrics["max_outward_mm"] <= 0.3 + 1e-6
    # What is not carved outward is carved inward: the same code sinks deeper.
    assert metrics["max_inward_mm"] >= carved_box.report["metrics"]["max_inward_mm"] - 1e-6


@pytest.mark.slow
def test_caps_nothing_can_meet_name_the_bound_and_the_value(flat_box):
    with pytest.raises(HeightError) as caught:
        shadowqr.embed(flat_box, "HELLO", (0.0, 0.0, 10.0), version=2, max_height_mm=0.2,
                       max_depth_mm=0.2, light_elevation_deg=25.0, azimuth_tolerance_deg=0)
    message = str(caught.value)
    assert "--max-" in message and "raise --max-" in message and " mm" in message
    assert "\n" not in message


def test_a_layout_hidden_from_the_scanner_gives_way_to_the_next(flat_box, monkeypatch):
    layouts = choose_layouts("HELLO", Options(version=2))
    first_turn = layouts[0][1]
    real = spot.check_visibility
    seen = []

    def hide_first(model, located, faces, direction, options):
        seen.append(1)
        if len(seen) == 1:
            raise PlacementError("another part of the model hides the code (forced)")
        return real(model, located, faces, direction, options)

    monkeypatch.setattr(spot, "check_visibility", hide_first)
    result = shadowqr.embed(flat_box, "HELLO", (0.0, 0.0, 10.0), version=2)
    assert result.report["metrics"]["decoded"]
    assert result.report["rotate_deg"] != first_turn or result.report["qr"]["mask"] != \
        layouts[0][0].mask
    assert any("forced" in w and "instead" in w for w in result.report["warnings"])


def test_when_no_layout_passes_the_error_says_so(flat_box, monkeypatch):
    def hide(*_):
        raise PlacementError("another part of the model hides the code (forced)")

    monkeypatch.setattr(spot, "check_visibility", hide)
    with pytest.raises(PlacementError) as caught:
        shadowqr.embed(flat_box, "HELLO", (0.0, 0.0, 10.0), version=2)
    layouts = choose_layouts("HELLO", Options(version=2))
    assert "forced" in str(caught.value)
    assert f"none of the other {len(layouts) - 1} layouts" in str(caught.value)


def _vase():
    mesh = thin_vase(wall_mm=2.0, radius_mm=37.0, amplitude_mm=5.0, height_mm=90.0)
    radius, _ = vase_profile(45.0, 37.0, 5.0, 90.0)
    return mesh, (float(radius), 0.0, 45.0)


@pytest.mark.slow
def test_a_2mm_shell_carves_outward_and_keeps_the_wall():
    mesh, at = _vase()
    result = shadowqr.embed(mesh, TEXT, at, module_size_mm=1.2, light_elevation_deg=12.0)
    metrics = result.report["metrics"]
    check = metrics["mesh_check"]
    assert metrics["decoded"] and check["ok"]
    wall = 2.0 - Options().min_wall_mm
    assert metrics["max_inward_mm"] <= wall + 0.05
    assert 0 < metrics["max_outward_mm"] <= Options().max_height_mm + 1e-6
    assert metrics["mean_depth_mm"] < 0.5


@pytest.mark.slow
def test_a_2mm_shell_too_steep_for_the_caps_says_which_bound_to_raise():
    mesh, at = _vase()
    with pytest.raises(UserError) as caught:
        shadowqr.embed(mesh, TEXT, at, module_size_mm=1.2, light_elevation_deg=20.0,
                       azimuth_tolerance_deg=0)
    message = str(caught.value)
    assert "--max-height" in message and "--light-elevation" in message
