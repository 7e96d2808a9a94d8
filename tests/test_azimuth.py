"""The lamp turned about the normal: the carving is cut for it, the judge checks it, the
report states the window."""
from __future__ import annotations

import numpy as np
import pytest

from shadowqr.carving import carve
from shadowqr.carving.judge import finder_modules
from shadowqr.cli import main
from shadowqr.code import qr
from shadowqr.datatypes import CarvePlan


def _lattice(n_modules: int, s: int = 5, m: float = 1.0) -> np.ndarray:
    """Sample-centre coordinates of an ``n_modules`` grid, ``s`` samples a module."""
    half = 0.5 * n_modules * m
    return -half + (np.arange(n_modules * s) + 0.5) * m / s


def test_turned_light_reaches_past_a_short_run_beside_a_long_one():
    """A one-module black run beside a six-module one: the straight light is blocked by the
    white module right in front of it, a turned light comes in over the long run's pit, so
    the bound on the short run's back is lower than the straight shadow line."""
    s, n = 5, 12
    coords = _lattice(n, s)
    dark_modules = np.zeros((n, n), dtype=bool)
    dark_modules[6, 5] = True                       # the short run
    dark_modules[1:7, 6] = True                     # the long run beside it
    is_dark = np.kron(dark_modules, np.ones((s, s), dtype=bool))
    h = np.zeros(is_dark.shape)
    tan_e = np.tan(np.radians(20.0))
    bound = carve.turned_light_bound(h, is_dark, is_dark, coords, tan_e, 10.0, reach=10 * s)
    back_row = 7 * s - 1                             # last sample row of the short run
    short = bound[back_row, 5 * s:6 * s]
    straight_line = -(coords[back_row] - (6 * 1.0 - 6.0)) * tan_e
    assert np.all(np.isfinite(short))
    assert short.max() < straight_line - 1e-6       # deeper than the straight light needs
    assert np.all(np.isinf(bound[~is_dark]))        # white points are not bounded


def test_a_tolerance_only_lowers_black_samples(carved_box):
    """The same plan carved with a turn tolerance: black samples as deep or deeper, white
    samples untouched; without one, exactly the straight-light carving."""
    from dataclasses import replace

    report = carved_box.report
    assert report["light"]["azimuth_tolerance_deg"] == 10.0
    grid = qr.encode("hello", version=2)
    field, patch = _box_field(grid)
    dark = grid.padded_dark()
    plan = CarvePlan(dark=dark, rates=np.zeros(dark.shape), light_axis=0, shadow_margin_mm=0.01)
    tan_e = np.tan(np.radians(20.0))
    straight = carve.carve(field, patch, plan, tan_e).sample_heights_mm
    turned = carve.carve(field, patch, replace(plan, azimuth_tolerance_deg=10.0),
                         tan_e).sample_heights_mm
    black = np.kron(dark, np.ones((5, 5), dtype=bool))
    assert np.all(turned[black] <= straight[black] + 1e-12)
    assert (turned[black] < straight[black] - 1e-6).any()
    assert np.array_equal(turned[~black], straight[~black])


def _box_field(grid):
    """The flat box's top-face region for ``grid`` (1.2 mm modules), and its patch."""
    from shadowqr.config import Options
    from shadowqr.surface import spot
    from shadowqr.surface.model import prepare
    from tests.conftest import box_mesh

    from shadowqr.surface import orient

    model = prepare(box_mesh(), 1.0)
    options = Options(module_size_mm=1.2, light_elevation_deg=20.0)
    origin, face = orient.snap_to_surface(model.mesh, np.array([0.0, 0.0, 10.0]),
                                          max_distance_mm=1.2)
    located, _ = spot.locate(model, origin, face, grid, 0.0, options)
    return located.field, located.patch


def test_finder_modules_cover_the_three_finders():
    grid = qr.encode("hello", version=2)
    mask = finder_modules(grid)
    q, n = grid.quiet_zone, grid.size
    assert mask.sum() == 3 * 49
    assert mask[q, q] and mask[q, q + n - 1] and mask[q + n - 1, q]
    assert not mask[q + n - 1, q + n - 1]
    assert not mask[:q].any() and not mask[:, :q].any()


def test_carved_box_reads_with_the_lamp_turned(carved_box):
    """The default carving reads in the simulator with the lamp turned ±10°."""
    window = carved_box.report["light"]["predicted_azimuth_window_deg"]
    assert window[0] <= -10.0 and window[1] >= 10.0


@pytest.mark.slow
def test_a_turn_tolerance_deepens_only_what_it_must(flat_box):
    """Without a tolerance the carving is shallower; with one it reads further turned."""
    from shadowqr.pipeline import embed

    loose = embed(flat_box, "hello", (0.0, 0.0, 10.0), version=2, azimuth_tolerance_deg=0.0)
    tight = embed(flat_box, "hello", (0.0, 0.0, 10.0), version=2, azimuth_tolerance_deg=10.0)
    assert loose.report["metrics"]["mean_depth_mm"] <= tight.report["metrics"]["mean_depth_mm"]
    lo, hi = tight.report["light"]["predicted_azimuth_window_deg"]
    assert lo <= -10.0 and hi >= 10.0
    # The report prices the turned-lamp cut of the plan it carved; without a tolerance, none.
    cost = tight.report["metrics"]["tolerance_cost"]["azimuth"]
    assert cost["tolerance_deg"] == 10.0
    assert cost["mean_depth_mm"] == tight.report["metrics"]["mean_depth_mm"]
    assert cost["same_plan_uncut_mm"] < cost["mean_depth_mm"] and cost["ratio"] > 1.0
    free = loose.report["metrics"]["tolerance_cost"]["azimuth"]
    assert free["same_plan_uncut_mm"] == free["mean_depth_mm"] and free["ratio"] == 1.0


@pytest.mark.parametrize("value", ["-1", "45"])
def test_azimuth_tolerance_out_of_range_is_one_line(tmp_path, capsys, value):
    out = tmp_path / "o.stl"
    box = tmp_path / "box.stl"
    from tests.conftest import box_mesh
    box_mesh().export(box)
    code = main(["embed", str(box), "-o", str(out), "--text", "x", "--at", "0,0,10",
                 f"--azimuth-tolerance={value}"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1
    assert "--azimuth-tolerance" in err and "0-30" in err
    assert not out.exists()


def test_a_thin_wall_gives_up_the_tolerance_with_a_warning():
    """Where the wall cannot hold the deeper finder patterns, the code is carved for a lamp
    aimed along the design azimuth, and the report says so (not a refusal). (At 2 mm the cut
    clamped at the wall bound now reads turned ±10°: 1.6 mm is too thin for that.)"""
    from shadowqr.pipeline import embed
    from tests.shell_mesh import thin_vase

    shell = thin_vase(wall_mm=1.6, radius_mm=50.0, amplitude_mm=0.0, height_mm=100.0)
    result = embed(shell, "hi", (50.0, 0.0, 50.0), version=1, module_size_mm=0.8)
    report = result.report
    assert report["metrics"]["decoded"]
    assert report["options"]["azimuth_tolerance_deg"] == 0.0
    turned = [w for w in report["warnings"]
              if "no carving here reads with the lamp turned ±10°" in w]
    assert turned and "into the wall" in turned[0]


def test_the_compiled_turned_ray_walk_computes_what_its_python_does():
    """The compiled walk must round as the interpreted one (no fast-math reordering): the
    carving, and so every output mesh, stays byte-identical across machines."""
    from shadowqr.carving import turned_rays

    rng = np.random.default_rng(11)
    for _ in range(20):
        n = int(rng.integers(6, 40))
        coords = np.arange(n) * float(rng.uniform(0.1, 0.4))
        edges = np.concatenate([[coords[0] - 0.5 * (coords[1] - coords[0])],
                                0.5 * (coords[1:] + coords[:-1]),
                                [coords[-1] + 0.5 * (coords[-1] - coords[-2])]])
        dark = rng.random((n, n)) < 0.5
        white = np.where(dark, -np.inf, rng.normal(0.0, 1.0, (n, n)))
        rows, cols = np.nonzero(dark)
        turns = np.radians(rng.uniform(-30, 30, 2))
        args = (white, rows.astype(np.int64), cols.astype(np.int64), coords, edges,
                np.sin(turns), np.cos(turns), float(rng.uniform(0.2, 2.0)), n + 2)
        compiled = turned_rays.highest_blocked(white, rows, cols, coords, edges, turns,
                                               args[7], args[8])
        assert np.array_equal(compiled, turned_rays.walk(*args))
