"""Thin walls as people print them (issue 26, item 5): a carving that cuts a little past the
wall bound is clamped there and judged again instead of refused; on an FDM printer the wall
left is a whole number of line widths; a wall too thin for any carving is refused in one line
with the numbers."""
import numpy as np
import pytest

import shadowqr
from shadowqr.carving import carve
from shadowqr.code import qr
from shadowqr.datatypes import CarvePlan
from shadowqr.errors import WallError
from shadowqr.fabrication.printers import print_profile
from shadowqr.surface import orient, sampling, shell
from shell_mesh import region, thin_vase

#: The smooth revolved vase of the report: 2 mm wall, Ø 84 mm x 120 mm.
AT = (42.0, 0.0, 60.0)


@pytest.fixture(scope="module")
def smooth_vase():
    return thin_vase(wall_mm=2.0, radius_mm=42.0, amplitude_mm=0.0, height_mm=120.0)


def _is_whole_lines(wall_mm, line_mm):
    lines = wall_mm / line_mm
    return abs(lines - round(lines)) * line_mm < 1e-6 and round(lines) >= 1


def test_the_fdm_reserve_is_whole_lines_and_resin_keeps_min_wall():
    fdm, fine, resin = (print_profile(n) for n in ("fdm", "fdm-fine", "resin"))
    assert shell.wall_reserve_mm(0.8, fdm) == pytest.approx(0.9)          # 2 x 0.45
    assert shell.wall_reserve_mm(0.8, fine) == pytest.approx(0.8)         # 2 x 0.40
    assert shell.wall_reserve_mm(0.9, fdm) == pytest.approx(0.9)          # already whole
    assert shell.wall_reserve_mm(0.0, fdm) == pytest.approx(0.45)         # at least one line
    assert shell.wall_reserve_mm(0.8, resin) == 0.8
    assert shell.wall_reserve_mm(0.8, None) == 0.8


def test_clamp_raises_only_what_cuts_past_the_bound():
    original = np.zeros((2, 3))
    heights = np.array([[-0.5, -1.3, 0.4], [-2.0, -1.2, -0.1]])
    limit = np.array([[1.2, 1.2, 1.2], [-0.3, 1.2, np.inf]])
    out, hit = shell.clamp_heights(heights, original, limit)
    np.testing.assert_allclose(out, [[-0.5, -1.2, 0.4], [0.0, -1.2, -0.1]])
    # A negative limit (the wall already thinner than the reserve) allows no cut at all.
    assert hit.tolist() == [[False, True, False], [True, False, False]]


def test_a_clamped_carving_leaves_exactly_the_printable_wall(smooth_vase):
    """The §4.1 carving of a v1 code cuts far past the bound on the 2 mm wall; clamped, it
    passes the wall check and leaves 2 lines of 0.45 mm where it was clamped."""
    grid = qr.encode("hi", version=1, ecc="M")
    frame, patch, field, axis = region(smooth_vase, AT, grid.total_modules, 1.2)
    plan = CarvePlan(dark=grid.padded_dark(), rates=np.zeros((grid.total_modules,) * 2),
                     light_axis=axis, shadow_margin_mm=0.01)
    raw = carve.carve(field, patch, plan, np.tan(np.radians(14.75)))
    bound = shell.WallBound.measure(smooth_vase, frame, field, 0.8, print_profile("fdm"))
    assert bound.reserve_mm == pytest.approx(0.9) and bound.line_mm == 0.45
    assert shell.check_inward(raw.displacement(field), bound.limit, frame, field) is not None
    samples, vertices, clamp = shell.clamp_carving(raw.sample_heights_mm,
                                                   raw.vertex_heights_mm, bound, frame, field)
    assert clamp.samples > 0 and clamp.cut_mm > clamp.allowed_mm
    assert clamp.deepest_mm == pytest.approx(-raw.displacement(field).min())
    d, lattice = samples - field.heights_mm, vertices - field.vertex_heights_mm
    assert shell.check_inward(d, bound.limit, frame, field) is None
    assert shell.check_inward(lattice, shell.limit_on_lattice(bound.limit, field), frame,
                              field) is None
    left = bound.wall_left_mm(d, lattice, field)
    assert left == pytest.approx(0.9, abs=1e-6) and _is_whole_lines(left, 0.45)
    # Unclamped, the wall left would be thinner than the bound (the measure can fail).
    assert bound.wall_left_mm(raw.displacement(field)) < 0.9 - 0.1


def test_the_clamped_refusal_is_one_line_with_the_numbers():
    bound = shell.WallBound(thickness=np.full((2, 2), 1.0), cosine=np.ones((2, 2)),
                            reserve_mm=0.9, line_mm=0.45)
    clamp = shell.Clamp(samples=12, lattice_points=20, cut_mm=0.97, allowed_mm=0.1,
                        where=(41.38, -7.2, 45.12), deepest_mm=0.97)
    message = shell.clamped_message(clamp, bound, "9 finder-pattern module(s) wrong", 3.0, 3.0)
    assert "\n" not in message
    for part in ("0.97 mm", "at most 0.10 mm", "0.90 mm wall (2 lines of 0.45 mm",
                 "(12 samples)", "9 finder-pattern", "a wall of 2.25 mm",
                 "a larger --max-height"):
        assert part in message, (part, message)


def _embed(mesh, elevation, printer, **extra):
    # The vase printed standing, in matte grey (as these cases were measured): in satin grey
    # PLA the 12° FDM case is refused for its finder patterns with the light +2.5°, not for
    # the wall.
    return shadowqr.embed(mesh, "https://example.com/p/12345", at=AT, module_size_mm=1.2,
                          light_elevation_deg=elevation, max_height_mm=3.0, printer=printer,
                          material="resin-grey", print_up="+Z", **extra)


@pytest.mark.slow
@pytest.mark.parametrize("elevation, printer, clamped", [
    # Before the clamp the 12° FDM case was refused: its plans missed the wall by a little and
    # no rung of the fallback ladder read with the light +2.5°. (Printed standing, it now
    # reads without touching the bound; the clamp itself: the test above.)
    (12.0, "fdm", None), (15.0, "fdm", None), (12.0, "resin", None)])
def test_the_smooth_2mm_vase_embeds(smooth_vase, elevation, printer, clamped):
    result = _embed(smooth_vase, elevation, printer)
    metrics = result.report["metrics"]
    assert metrics["decoded"]
    bound = shell.wall_reserve_mm(0.8, print_profile(printer))
    assert metrics["wall_bound_mm"] == pytest.approx(bound)
    assert metrics["wall_left_mm"] >= bound - 1e-6
    if printer.startswith("fdm"):
        assert _is_whole_lines(bound, 0.45)
        if metrics["clamped_samples"]:
            # The thinnest wall is where the clamp set it: whole lines.
            assert _is_whole_lines(metrics["wall_left_mm"], 0.45), metrics["wall_left_mm"]
    if clamped:
        assert metrics["clamped_samples"] > 0
        assert metrics["wall_left_mm"] == pytest.approx(bound, abs=1e-6)
    assert result.mesh.is_watertight and result.mesh.is_winding_consistent
    assert metrics["mesh_check"]["ok"]


def test_a_wall_too_thin_for_any_carving_is_refused_in_one_line():
    vase = thin_vase(wall_mm=1.0, radius_mm=42.0, amplitude_mm=0.0, height_mm=120.0)
    with pytest.raises(WallError) as refused:
        shadowqr.embed(vase, "https://ex.co/a", at=AT, module_size_mm=1.2, version=2,
                       light_elevation_deg=12.0, max_height_mm=3.0, printer="fdm",
                       rotate_deg=0, azimuth_tolerance_deg=0)
    message = str(refused.value)
    assert "\n" not in message
    assert "at most 0.10 mm leaves the 0.90 mm wall (2 lines of 0.45 mm" in message, message
    assert "clamped there" in message and "it needs a wall of" in message, message
