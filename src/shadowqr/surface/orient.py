"""Placement (paper §4.1): where on the surface the code goes and how its frame is oriented.

The projection direction N is the area-weighted mean normal of the surface around the chosen
point (§4.1). The code's frame is then turned so that the light's in-plane direction runs along
a grid axis: by default the light comes from the code's top edge, and ``rotate_deg`` (a multiple
of 90°) turns the code relative to that.
"""
from __future__ import annotations

import numpy as np
import trimesh

from ..errors import OptionError, PlacementError
from ..datatypes import Frame

#: Faces tilted more than ~75° from the current normal (walls, steps) are left out of the mean
#: normal of the region.
FACING_FOR_NORMAL = 0.25


def reference_axes(normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """In-plane (right, up) axes that light azimuths are measured against.

    ``up`` is the world +Z axis projected into the tangent plane (world +Y where N is nearly
    vertical), so a code on a wall reads upright; ``right = up x N`` keeps ``right x up = N``
    (counter-clockwise as seen from outside).
    """
    normal = _unit(normal)
    world_up = np.array([0.0, 0.0, 1.0])
    if abs(normal @ world_up) > 0.95:
        world_up = np.array([0.0, 1.0, 0.0])
    up = _unit(world_up - (world_up @ normal) * normal)
    right = _unit(np.cross(up, normal))
    return right, up


def in_plane_direction(normal: np.ndarray, azimuth_deg: float) -> np.ndarray:
    """Unit tangent vector at ``azimuth_deg`` (0 = reference right, 90 = reference up)."""
    right, up = reference_axes(normal)
    a = np.radians(azimuth_deg)
    return _unit(np.cos(a) * right + np.sin(a) * up)


def light_vector(normal: np.ndarray, azimuth_deg: float, elevation_deg: float) -> np.ndarray:
    """Unit vector from the surface toward the light."""
    e = np.radians(elevation_deg)
    return _unit(np.cos(e) * in_plane_direction(normal, azimuth_deg) + np.sin(e) * _unit(normal))


def make_frame(origin: np.ndarray, normal: np.ndarray, azimuth_deg: float,
               rotate_deg: float = 0.0) -> tuple[Frame, int]:
    """The code's frame for a light at ``azimuth_deg``.

    With ``rotate_deg = 0`` the light comes from the code's top (its in-plane direction is -v).
    ``rotate_deg`` turns the code counter-clockwise (as seen from outside) in steps of 90°, so
    the light then comes from its right (90), bottom (180) or left (270).

    Returns
    -------
    frame : Frame
    light_axis : int
        0 light from the top (-v), 1 from the right (+u), 2 from the bottom (+v), 3 from the left.
    """
    steps = rotate_deg / 90.0
    if not np.isfinite(steps) or abs(steps - round(steps)) > 1e-9:
        raise OptionError(f"--rotate must be a multiple of 90 degrees (got {rotate_deg}): the "
                          "carving needs the light along a grid axis; turn the light with "
                          "--light-azimuth instead")
    k = int(round(steps)) % 4
    normal = _unit(normal)
    toward_light = in_plane_direction(normal, azimuth_deg)
    # Unrotated code: -v points toward the light, u = N x v keeps u x v = -N.
    v = -toward_light
    u = _unit(np.cross(normal, v))
    for _ in range(k):
        # Turning the code counter-clockwise by 90° (seen from outside): u -> old -v, v -> old u.
        u, v = -v, u
    frame = Frame(origin=np.asarray(origin, dtype=np.float64), normal=normal, u=u, v=v)
    return frame, k


def snap_to_surface(mesh: trimesh.Trimesh, at, max_distance_mm: float) -> tuple[np.ndarray, int]:
    """Nearest surface point to ``at`` and its face; an error farther than ``max_distance_mm``."""
    point = np.asarray(at, dtype=np.float64).reshape(3)
    if not np.all(np.isfinite(point)):
        raise OptionError("--at must be three finite numbers X,Y,Z in mm")
    triangles = mesh.triangles
    # Only faces whose bounding box is near the point need the exact closest-point test.
    lower = triangles.min(axis=1) - max_distance_mm
    upper = triangles.max(axis=1) + max_distance_mm
    near = np.flatnonzero(np.all((point >= lower) & (point <= upper), axis=1))
    if len(near) == 0:
        # Far from every face: the exact nearest point, over all faces, for the message.
        closest = trimesh.triangles.closest_point(triangles, np.repeat(point[None], len(triangles), 0))
        nearest = closest[np.argmin(np.linalg.norm(closest - point, axis=1))]
        raise PlacementError(_off_surface_message(point, nearest, max_distance_mm))
    closest = trimesh.triangles.closest_point(triangles[near], np.repeat(point[None], len(near), 0))
    distance = np.linalg.norm(closest - point, axis=1)
    best = int(np.argmin(distance))
    if distance[best] > max_distance_mm:
        raise PlacementError(_off_surface_message(point, closest[best], max_distance_mm))
    return closest[best], int(near[best])


def _off_surface_message(point, nearest, limit) -> str:
    d = float(np.linalg.norm(np.asarray(nearest) - point))
    p = ",".join(f"{c:.2f}" for c in point)
    q = ",".join(f"{c:.2f}" for c in nearest)
    return (f"--at {p} is {d:.2f} mm from the surface (more than one module, {limit:.2f} mm); "
            f"the nearest surface point is {q}: use a point on the surface")


def region_normal(mesh: trimesh.Trimesh, origin: np.ndarray, seed_face: int, radius_mm: float,
                  iterations: int = 3) -> np.ndarray:
    """Area-weighted mean normal of the surface patch around ``origin`` (§4.1).

    The patch is the set of faces connected to ``seed_face`` whose projection along the current
    estimate of N falls within ``radius_mm`` of the origin; the estimate is refined a few times
    because the patch depends on N.
    """
    centers = mesh.triangles_center
    areas = mesh.area_faces
    # First estimate: every face connected to the seed within a ball, so a seed face on a small
    # step (a letter's wall) does not decide the direction.
    ball = np.linalg.norm(centers - origin, axis=1) <= radius_mm
    patch = connected_faces(mesh, ball, seed_face)
    weighted = (mesh.face_normals[patch] * areas[patch, None]).sum(axis=0)
    normal = _unit(weighted) if np.linalg.norm(weighted) > 1e-12 else \
        _unit(mesh.face_normals[seed_face])
    for _ in range(iterations):
        offset = centers - origin
        along = offset @ normal
        lateral = np.linalg.norm(offset - along[:, None] * normal, axis=1)
        candidate = (lateral <= radius_mm) & (np.abs(along) <= 2.0 * radius_mm)
        patch = connected_faces(mesh, candidate, seed_face)
        # Steps (engraved lettering, walls) do not tilt the code: only faces that face the
        # scanner count toward the mean.
        patch = patch[mesh.face_normals[patch] @ normal > FACING_FOR_NORMAL]
        weighted = (mesh.face_normals[patch] * areas[patch, None]).sum(axis=0)
        if np.linalg.norm(weighted) < 1e-12:
            raise PlacementError("the surface around --at has no common facing direction (a thin "
                                 "edge or spike); choose a flatter spot")
        normal = _unit(weighted)
    return normal


def area_weighted_normal(mesh, faces: np.ndarray, current: np.ndarray) -> np.ndarray:
    """The mean normal of ``faces`` weighted by area, over those facing ``current`` (§4.1:
    the region's own normal, once the region is known)."""
    faces = faces[mesh.face_normals[faces] @ current > FACING_FOR_NORMAL]
    weighted = (mesh.face_normals[faces] * mesh.area_faces[faces, None]).sum(axis=0)
    return weighted / np.linalg.norm(weighted)


def connected_faces(mesh: trimesh.Trimesh, candidate: np.ndarray, seed_face: int) -> np.ndarray:
    """Indices of the faces in ``candidate`` (bool mask) connected to ``seed_face`` through
    edges shared by candidate faces."""
    import scipy.sparse
    from scipy.sparse.csgraph import connected_components

    candidate = np.asarray(candidate, dtype=bool).copy()
    candidate[seed_face] = True
    pairs = mesh.face_adjacency
    keep = candidate[pairs[:, 0]] & candidate[pairs[:, 1]]
    pairs = pairs[keep]
    n = len(mesh.faces)
    graph = scipy.sparse.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    return np.flatnonzero(candidate & (labels == labels[seed_face]))


def _unit(vector) -> np.ndarray:
    vector = np.asarray(vector, dtype=np.float64)
    norm = np.linalg.norm(vector)
    if norm == 0 or not np.isfinite(norm):
        raise PlacementError("degenerate direction (zero-length normal); choose another spot")
    return vector / norm
