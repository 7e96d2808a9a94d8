"""The face the part stands on, and how a spot prints and shows given which way is up.

A code on the bed face sticks its relief out below the part: it no longer stands flat and
needs support to print. With ``--print-up`` given, the bed face is the surface facing -U at the
model's lowest extent along U. With 'auto' it is the same for the resting pose: of trimesh's
stable poses (resting on a convex hull face with the centre of mass above it), the one whose up
is nearest the model's own +Z (within ``AUTO_UP_CONE_DEG``), else the most probable. Models are
almost always saved standing as they are meant to stand (slicers put -Z on the bed); the most
probable pose alone lays the bundled bunny on its side (0.25 against 0.14 for its feet).
"""
from __future__ import annotations

import math
import weakref
from dataclasses import dataclass

import numpy as np
import trimesh

#: Surface facing within this of -U, within this of the lowest extent along U, is the bed's.
BED_ANGLE_DEG = 5.0
BED_HEIGHT_MM = 0.2
#: 'auto': a stable pose whose up lies within this of the model's +Z is preferred.
AUTO_UP_CONE_DEG = 45.0
#: Vertices of the resting pose's hull, at most (evenly picked beyond it).
HULL_POINTS = 1500
#: Score terms (degrees of minimal elevation): layers cut obliquely make stairs (``|sin 2a|``,
#: a the angle between the normal and U); a face turned down is hidden and prints as overhang.
STAIRS_WEIGHT = 1.0
DOWN_WEIGHT = 2.0


@dataclass(frozen=True, eq=False)
class Bed:
    """The bed face of a model: ``up`` (model axes), the lowest extent along it, the samples
    of the surface lying on it and its size (mm, two in-plane extents); ``given``: from
    ``--print-up`` (else the resting pose)."""

    up: np.ndarray
    low_mm: float
    points: np.ndarray
    size_mm: tuple[float, float]
    given: bool

    def note(self) -> str | None:
        """The one line ``place`` prints (None when no surface lies on the bed)."""
        if len(self.points) == 0:
            return None
        why = "--print-up" if self.given else "its resting pose; --print-up picks another"
        return (f"left out the base ({direction_label(-self.up)}, {self.size_mm[0]:.0f} × "
                f"{self.size_mm[1]:.0f} mm): the part stands on it ({why})")

    def on_bed(self, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
        """(k,) bool: surface points lying on the bed face."""
        return (normals @ -self.up >= math.cos(math.radians(BED_ANGLE_DEG))) & \
            (points @ self.up <= self.low_mm + BED_HEIGHT_MM)

    def overlaps(self, frame, half_mm: float, module_mm: float) -> bool:
        """Whether the square of half side ``half_mm`` in ``frame`` (and a module around it)
        covers surface of the bed face."""
        if len(self.points) == 0:
            return False
        offset = self.points - np.asarray(frame.origin, dtype=np.float64)
        reach = half_mm + module_mm
        return bool(np.any((np.abs(offset @ frame.u) <= reach)
                           & (np.abs(offset @ frame.v) <= reach)
                           & (np.abs(offset @ frame.normal) <= module_mm)))


def find_bed(model, up_model) -> Bed | None:
    """The bed face of ``model`` (a ``surface.model.Model``) for ``up_model`` (a unit vector,
    or None for 'auto'); None when 'auto' finds no resting pose (an empty or flat mesh)."""
    given = up_model is not None
    up = np.asarray(up_model, dtype=np.float64) if given else _resting_up_of(model)
    if up is None:
        return None
    up = up / np.linalg.norm(up)
    low = float(np.min(np.asarray(model.mesh.vertices) @ up))
    sample, mesh = model.surface_sample, model.mesh
    bed = Bed(up=up, low_mm=low, points=np.zeros((0, 3)), size_mm=(0.0, 0.0), given=given)
    # The size from the bed's own faces' corners (the samples stop short of the edges).
    corners = np.asarray(mesh.vertices)[np.asarray(mesh.faces)]
    faces = bed.on_bed(corners.mean(axis=1),
                       np.asarray(mesh.face_normals))
    faces &= np.all(corners @ up <= low + BED_HEIGHT_MM, axis=1)
    size = _extents(corners[faces].reshape(-1, 3), up)
    points = sample.points[bed.on_bed(sample.points, sample.normals)]
    return Bed(up=up, low_mm=low, points=points, size_mm=size, given=given)


#: The resting pose of each prepared model, found once: every spot search of a command (each
#: layout, each size, ``place`` and ``--at auto``) asks for it again.
_RESTING = weakref.WeakKeyDictionary()


def _resting_up_of(model) -> np.ndarray | None:
    if model not in _RESTING:
        _RESTING[model] = resting_up(model.mesh)
    return _RESTING[model]


def resting_up(mesh) -> np.ndarray | None:
    """The up (model axes) of the pose the part rests in (see the module docstring)."""
    try:
        centre = mesh.center_mass if mesh.is_watertight else mesh.centroid
        transforms, probabilities = _hull(mesh).compute_stable_poses(center_mass=centre)
    except Exception:       # a degenerate hull (flat or tiny mesh) has no pose
        return None
    if len(transforms) == 0:
        return None
    ups = np.array([np.asarray(t)[:3, :3].T @ (0.0, 0.0, 1.0) for t in transforms])
    near = ups[:, 2] >= math.cos(math.radians(AUTO_UP_CONE_DEG))
    if near.any():
        return ups[int(np.argmax(np.where(near, ups[:, 2], -np.inf)))]
    return ups[int(np.argmax(probabilities))]


def _hull(mesh):
    """The convex hull the part rests on (a pose depends on it alone), rebuilt from
    ``HULL_POINTS`` of its vertices, evenly picked, when it is larger: trimesh's pose search
    takes seconds a thousand hull faces (minutes on a finely meshed sphere)."""
    hull = mesh.convex_hull
    vertices = np.asarray(hull.vertices)
    if len(vertices) <= HULL_POINTS:
        return hull
    picked = vertices[np.linspace(0, len(vertices) - 1, HULL_POINTS).astype(np.int64)]
    return trimesh.convex.convex_hull(picked)


def print_penalty(normal, up) -> float:
    """How badly a spot facing ``normal`` prints and shows with ``up`` up (score units)."""
    c = float(np.clip(np.dot(normal, up), -1.0, 1.0))
    stairs = 2.0 * abs(c) * math.sqrt(max(0.0, 1.0 - c * c))
    return STAIRS_WEIGHT * stairs + DOWN_WEIGHT * max(0.0, -c)


def direction_label(vector) -> str:
    """'−Z', '+X', … for an axis, else the components."""
    v = np.asarray(vector, dtype=np.float64)
    k = int(np.argmax(np.abs(v)))
    if abs(v[k]) > 1.0 - 1e-6:
        return ("+" if v[k] > 0 else "−") + "XYZ"[k]
    return "(" + ", ".join(f"{c:+.2f}" for c in v) + ")"


def _extents(points: np.ndarray, up: np.ndarray) -> tuple[float, float]:
    """The sides (mm, longer first) of the smallest rectangle around ``points`` in the plane
    normal to ``up``."""
    if len(points) < 3:
        return (0.0, 0.0)
    a = np.cross(up, (1.0, 0.0, 0.0) if abs(up[0]) < 0.9 else (0.0, 1.0, 0.0))
    a /= np.linalg.norm(a)
    b = np.cross(up, a)
    try:
        _, sides = trimesh.bounds.oriented_bounds_2D(np.column_stack([points @ a, points @ b]))
    except Exception:       # collinear corners: no rectangle
        return (0.0, 0.0)
    return float(max(sides)), float(min(sides))
