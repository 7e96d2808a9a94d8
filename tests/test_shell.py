"""Thin shells (issue 6): ``shadowqr.surface.shell`` measures the wall behind every sample of a region
and flags carvings that cut deeper than the wall allows."""
import numpy as np
import pytest
import trimesh

from shadowqr.carving import carve
from shadowqr.surface import orient, sampling
from shadowqr.code import qr
from shadowqr.surface.shell import check_inward, inward_limit_mm, limit_on_lattice, wall_behind_mm
from shadowqr.datatypes import CarvePlan
from conftest import box_mesh
from shell_mesh import region, thin_vase

MIN_WALL = 0.8


@pytest.fixture(scope="module")
def vase():
    return thin_vase(wall_mm=2.0)


@pytest.fixture(scope="module")
def vase_region(vase):
    # The widest ring (r = 35 mm at z = 20): a 14.5 mm region on the outer wall.
    return region(vase, (35.0, 0.0, 20.0), 29, 0.5)


# -- inward_limit_mm --------------------------------------------------------------------------


def test_limit_on_a_thin_vase_is_wall_minus_min_wall(vase, vase_region):
    frame, _, field, _ = vase_region
    limit = inward_limit_mm(vase, frame, field, MIN_WALL)
    assert limit.shape == field.heights_mm.shape and limit.dtype == np.float64
    assert np.all(np.isfinite(limit))
    assert np.all(np.abs(limit - (2.0 - MIN_WALL)) < 0.1), (limit.min(), limit.max())
    # At the centre the inner wall is parallel to the surface: exact.
    centre = limit.shape[0] // 2
    assert limit[centre, centre] == pytest.approx(2.0 - MIN_WALL, abs=0.01)
    # Measured along -N only, the allowance is never smaller.
    along = inward_limit_mm(vase, frame, field, MIN_WALL, perpendicular=False)
    assert np.all(along >= limit - 1e-12)
    thickness, cosine = wall_behind_mm(vase, frame, field)
    np.testing.assert_allclose(along, thickness - MIN_WALL)
    assert np.all((cosine > 0.9) & (cosine <= 1.0))


def test_limit_on_a_solid_box_is_its_thickness():
    box = box_mesh()                                            # 80 x 80 x 20 mm
    frame, _, field, _ = region(box, (0.0, 0.0, 10.0), 25, 1.5)
    limit = inward_limit_mm(box, frame, field, MIN_WALL)
    np.testing.assert_allclose(limit, 20.0 - MIN_WALL, atol=1e-3)
    # The bottom face, 20 mm thick as well.
    frame, _, field, _ = region(box, (3.0, -2.0, -10.0), 25, 1.5)
    np.testing.assert_allclose(inward_limit_mm(box, frame, field, 2.0), 18.0, atol=1e-3)


def test_nothing_behind_an_open_mesh_is_unlimited():
    box = box_mesh().subdivide().subdivide()
    open_box = trimesh.Trimesh(box.vertices, box.faces[box.face_normals[:, 2] > -0.5])
    frame, _, field, _ = region(open_box, (0.0, 0.0, 10.0), 25, 1.0)
    assert np.all(np.isinf(inward_limit_mm(open_box, frame, field, MIN_WALL)))


def test_limit_ignores_the_regions_own_faces(vase, vase_region):
    """Rays start on the region's faces (which the carving replaces): never a wall of 0 mm,
    even where a sample sits on a mesh edge or vertex."""
    frame, _, field, _ = vase_region
    thickness, _ = wall_behind_mm(vase, frame, field)
    assert thickness.min() > 1.9
    # On the vase the start hits are within 1e-4 mm anyway: counting them changes nothing.
    with_own, _ = wall_behind_mm(vase, frame, field, ignore_faces=np.zeros(0, dtype=np.int64))
    np.testing.assert_allclose(with_own, thickness)


# -- limit_on_lattice -------------------------------------------------------------------------


def test_lattice_limit_is_the_minimum_of_the_neighbouring_samples(vase_region):
    _, _, field, _ = vase_region
    rng = np.random.default_rng(6)
    limit = rng.uniform(0.0, 2.0, field.heights_mm.shape)
    lattice = limit_on_lattice(limit, field)
    assert lattice.shape == field.vertex_heights_mm.shape
    xs, vx = field.sample_x_mm, field.vertex_x_mm
    spacing = field.sample_spacing_mm
    for r in (0, 7, 100, len(vx) - 1):
        for c in (0, 5, 6, 61, len(vx) - 1):
            near_r = np.flatnonzero(np.abs(xs - field.vertex_y_mm[r]) < spacing)
            near_c = np.flatnonzero(np.abs(xs - vx[c]) < spacing)
            assert lattice[r, c] == limit[np.ix_(near_r, near_c)].min()
    # Conservative: a uniform limit stays uniform, a dip spreads to every vertex around it.
    assert np.all(limit_on_lattice(np.full_like(limit, 1.5), field) == 1.5)
    dip = np.full_like(limit, 1.5)
    dip[30, 40] = 0.2
    low = limit_on_lattice(dip, field) == 0.2
    assert low.sum() >= 4
    rows, cols = np.nonzero(low)
    assert np.all(np.abs(field.vertex_y_mm[rows] - field.sample_y_mm[30]) < spacing)
    assert np.all(np.abs(field.vertex_x_mm[cols] - field.sample_x_mm[40]) < spacing)
    with pytest.raises(ValueError):
        limit_on_lattice(limit[:-1], field)


# -- check_inward -----------------------------------------------------------------------------


def test_check_inward_flags_a_carving_too_deep(vase, vase_region):
    frame, _, field, _ = vase_region
    limit = inward_limit_mm(vase, frame, field, MIN_WALL)
    displacement = np.zeros_like(limit)
    assert check_inward(displacement, limit, frame, field) is None
    # Carving up to the limit, or outward, is fine.
    assert check_inward(-limit, limit, frame, field) is None
    assert check_inward(np.full_like(limit, 3.0), limit, frame, field) is None
    # A module carved 1.7 mm deep into the 2 mm wall, 0.5 mm past the limit.
    displacement[50:55, 60:65] = -(2.0 - MIN_WALL + 0.5)
    displacement[52, 62] -= 0.1                                  # the worst spot
    message = check_inward(displacement, limit, frame, field, min_wall_mm=MIN_WALL)
    assert message is not None and "\n" not in message
    assert "mm" in message and "--min-wall" in message
    for fix in ("--light-elevation", "--module-size", "--at"):
        assert fix in message
    assert f"{1.8:.2f} mm" in message and f"{limit[52, 62]:.2f} mm" in message
    worst = frame.to_mesh(np.array([field.sample_x_mm[62], field.sample_y_mm[52],
                                    field.heights_mm[52, 62]]))
    assert "(" + ", ".join(f"{v:.2f}" for v in worst) + ")" in message
    assert "25 samples" in message
    # Without min_wall_mm the message still names the option.
    assert "--min-wall" in check_inward(displacement, limit, frame, field)


def test_check_inward_on_the_lattice_and_on_an_already_thin_wall(vase, vase_region):
    frame, _, field, _ = vase_region
    thin = inward_limit_mm(vase, frame, field, 2.5)                 # min wall > the wall
    assert np.all(thin < 0)
    # Uncarved: not the carving's fault.
    assert check_inward(np.zeros_like(thin), thin, frame, field, min_wall_mm=2.5) is None
    lattice = limit_on_lattice(thin, field)
    d = np.zeros_like(lattice)
    d[10, 10] = -0.05
    message = check_inward(d, lattice, frame, field, min_wall_mm=2.5)
    assert message is not None and "0.00 mm is allowed" in message
    assert "1 lattice point too deep" in message
    with pytest.raises(ValueError):
        check_inward(d[:-1], lattice[:-1], frame, field)


def test_the_pipelines_carving_breaks_through_a_thin_wall(vase):
    """The case of the xfail in test_printability: the initial carving of a v1 code with
    0.8 mm modules on the 2 mm vase wall is flagged; on the 20 mm box it is not."""
    grid = qr.encode("hi", version=1, ecc="M")
    total = grid.total_modules

    def carved(mesh, at):
        frame, patch, field, axis = region(mesh, at, total, 0.8)
        plan = CarvePlan(dark=grid.padded_dark(), rates=np.zeros((total, total)),
                         light_axis=axis, shadow_margin_mm=0.01)
        carving = carve.carve(field, patch, plan, np.tan(np.radians(12.0)))
        return frame, field, carving

    frame, field, carving = carved(vase, (35.0 * np.cos(0.01), 35.0 * np.sin(0.01), 20.0))
    limit = inward_limit_mm(vase, frame, field, 1.0)
    assert carving.displacement(field).min() < -2.0                # through the wall
    message = check_inward(carving.displacement(field), limit, frame, field, min_wall_mm=1.0)
    assert message is not None and "--min-wall 1.00 mm" in message
    lattice_d = carving.vertex_heights_mm - field.vertex_heights_mm
    assert check_inward(lattice_d, limit_on_lattice(limit, field), frame, field) is not None

    box = box_mesh()
    frame, field, carving = carved(box, (0.0, 0.0, 10.0))
    limit = inward_limit_mm(box, frame, field, 1.0)
    assert check_inward(carving.displacement(field), limit, frame, field) is None
