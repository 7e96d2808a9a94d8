"""Placement: frame orientation and snapping (paper §4.1)."""
import numpy as np
import pytest

from shadowqr.surface import orient
from shadowqr.errors import OptionError, PlacementError
from conftest import box_mesh


@pytest.mark.parametrize("normal", [(0, 0, 1), (0, 0, -1), (1, 0, 0), (0.3, -0.5, 0.8)])
@pytest.mark.parametrize("azimuth", [0.0, 37.0, 90.0, 200.0])
@pytest.mark.parametrize("rotate", [0, 90, 180, 270])
def test_frame_is_right_handed_and_light_on_a_grid_axis(normal, azimuth, rotate):
    normal = np.asarray(normal, float) / np.linalg.norm(normal)
    frame, axis = orient.make_frame(np.zeros(3), normal, azimuth, rotate)
    assert np.allclose(np.cross(frame.u, frame.v), -frame.normal)
    assert np.isclose(frame.u @ frame.u, 1) and np.isclose(frame.v @ frame.v, 1)
    assert np.isclose(frame.u @ frame.normal, 0) and np.isclose(frame.v @ frame.normal, 0)
    light = orient.light_vector(normal, azimuth, 12.0)
    assert np.isclose(np.degrees(np.arcsin(light @ normal)), 12.0)
    # The light comes from the side named by light_axis: top (-v), right (+u), bottom, left.
    toward = {0: -frame.v, 1: frame.u, 2: frame.v, 3: -frame.u}[axis]
    inplane = light - (light @ normal) * normal
    assert np.allclose(inplane / np.linalg.norm(inplane), toward)
    assert axis == rotate // 90


def test_upright_on_a_wall():
    """On a wall facing -y, the code's top points to world +z when the light comes from above."""
    frame, axis = orient.make_frame(np.zeros(3), np.array([0, -1.0, 0]), 90.0, 0)
    assert axis == 0
    assert np.allclose(-frame.v, [0, 0, 1])
    # Seen from outside (from -y looking +y), u points right: world +x... check handedness.
    assert np.allclose(np.cross(frame.u, frame.v), -frame.normal)


def test_rotate_must_be_multiple_of_90():
    with pytest.raises(OptionError, match="multiple of 90"):
        orient.make_frame(np.zeros(3), np.array([0, 0, 1.0]), 0.0, 45)


def test_snap_to_surface():
    mesh = box_mesh()
    point, face = orient.snap_to_surface(mesh, (3.0, 4.0, 10.6), 1.5)
    assert np.allclose(point, [3.0, 4.0, 10.0])
    assert np.allclose(mesh.face_normals[face], [0, 0, 1])


def test_point_off_surface_is_refused():
    mesh = box_mesh()
    with pytest.raises(PlacementError, match="from the surface"):
        orient.snap_to_surface(mesh, (0.0, 0.0, 12.0), 1.5)
    with pytest.raises(PlacementError, match="from the surface"):
        orient.snap_to_surface(mesh, (500.0, 0.0, 0.0), 1.5)


def test_region_normal_is_area_weighted_mean():
    mesh = box_mesh()
    point, face = orient.snap_to_surface(mesh, (0, 0, 10), 1.5)
    assert np.allclose(orient.region_normal(mesh, point, face, 20.0), [0, 0, 1])
