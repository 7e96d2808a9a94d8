"""Placement and the print bed: no code on the face the part stands on (``--print-up``, or the
resting pose for 'auto'), and ``place`` lists distinct spots, ranked by how they print."""
from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from shadowqr.cli import main
from shadowqr.config import Options
from shadowqr.placement import find_spots, resolve_auto_at
from shadowqr.placement.bed import direction_label, print_penalty, resting_up

TEXT = "https://example.com/p/42"


def trophy() -> trimesh.Trimesh:
    """A 100 x 100 x 8 mm base, a column and a wide cup on top: one watertight solid."""
    base = trimesh.creation.box(extents=(100.0, 100.0, 8.0))
    base.apply_translation((0.0, 0.0, 4.0))
    column = trimesh.creation.cylinder(radius=10.0, height=50.0, sections=64)
    column.apply_translation((0.0, 0.0, 32.5))
    cup = trimesh.creation.cylinder(radius=45.0, height=36.0, sections=128)
    cup.apply_translation((0.0, 0.0, 75.0))
    mesh = trimesh.boolean.union([base, column, cup], engine="manifold")
    assert mesh.is_watertight
    return mesh


def flat_box() -> trimesh.Trimesh:
    return trimesh.creation.box((120.0, 120.0, 20.0))


def _regions_overlap(a: dict, b: dict) -> bool:
    return np.linalg.norm(np.subtract(a["at"], b["at"])) < a["region_size_mm"]


def test_resting_pose_prefers_the_model_own_up():
    # The flat box rests equally well on its top and bottom: the model's own +Z up wins.
    assert np.allclose(resting_up(flat_box()), (0.0, 0.0, 1.0))
    # Saved on its 20 mm side, it stands as saved (the pose is stable).
    tipped = flat_box()
    tipped.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, (1, 0, 0)))
    assert np.allclose(resting_up(tipped), (0.0, 0.0, 1.0))


def test_print_penalty_prefers_layers_parallel_or_across():
    up = np.array([0.0, 0.0, 1.0])
    top, side = print_penalty(up, up), print_penalty(np.array([1.0, 0.0, 0.0]), up)
    oblique = print_penalty(np.array([1.0, 0.0, 1.0]) / np.sqrt(2.0), up)
    down = print_penalty(-up, up)
    assert top == pytest.approx(0.0) and side == pytest.approx(0.0, abs=1e-12)
    assert oblique > 0.9 and down > oblique
    assert direction_label((0.0, 0.0, -1.0)) == "−Z"


@pytest.mark.slow
def test_auto_never_lands_on_the_trophy_base_underside(tmp_path, capsys):
    mesh = trophy()
    at, spot = resolve_auto_at(mesh, TEXT, Options(module_size_mm=1.2))
    assert at[2] > 8.0 and spot["normal"][2] > -0.5       # not on the base's underside
    path = tmp_path / "trophy.stl"
    mesh.export(path)
    listing = tmp_path / "spots.json"
    assert main(["place", str(path), "--text", TEXT, "--module-size", "1.2",
                 "--json", str(listing)]) == 0
    out = capsys.readouterr().out
    assert "left out the base (−Z, 100 × 100 mm): the part stands on it" in out
    spots = json.loads(listing.read_text())
    assert spots and all(s["at"][2] > 0.5 for s in spots)
    for i, a in enumerate(spots):
        for b in spots[i + 1:]:
            assert not _regions_overlap(a, b)


@pytest.mark.slow
@pytest.mark.parametrize("up, banned_z", [("+Z", -10.0), ("-Z", 10.0)])
def test_flat_box_never_on_the_bed_face(up, banned_z):
    # On resin: an FDM printer given an up takes no spot facing its layers (test below).
    spots = find_spots(flat_box(), TEXT, options=Options(module_size_mm=1.5, print_up=up,
                                                         printer="resin"), count=5)
    assert spots and all(abs(s["at"][2] - banned_z) > 1.0 for s in spots)
    assert spots.left_out.startswith(f"left out the base ({'−Z' if up == '+Z' else '+Z'}, "
                                     "120 × 120 mm)")
    # One 120 mm face has room for three 40 mm codes across: more than one spot, none overlap.
    for i, a in enumerate(spots):
        for b in spots[i + 1:]:
            assert not _regions_overlap(a, b)


@pytest.mark.slow
def test_small_face_keeps_one_spot():
    # An 80 mm face holds one 40 mm code with room to spare, not two: one spot per face.
    box = trimesh.creation.box((80.0, 80.0, 20.0))
    spots = find_spots(box, TEXT, options=Options(module_size_mm=1.2, print_up="+Z",
                                                  printer="resin"), count=5)
    tops = [s for s in spots if s["normal"][2] > 0.99]
    assert len(tops) == 1 and all(s["normal"][2] > -0.99 for s in spots)


@pytest.mark.slow
def test_fdm_with_an_up_given_takes_no_spot_facing_the_layers():
    # A cube's sides have room; its top and bottom face the layers of a +Z-up FDM print.
    cube = trimesh.creation.box((60.0, 60.0, 60.0))
    spots = find_spots(cube, TEXT, options=Options(module_size_mm=1.2, print_up="+Z",
                                                   printer="fdm"), count=5)
    assert spots and all(abs(s["normal"][2]) < np.cos(np.radians(45.0)) for s in spots)
