"""Does the code fit? A fast, necessary test before the expensive stages, and what would fit.

A code's region (symbol and quiet zone) is a square on the surface, turned by the light's
azimuth. Wherever the model shows no surface (an edge, a gap) or a surface facing away inside
that square, seen along the normal, the code cannot be carved there. Rays over the spot's
tangent plane find the largest square around it, in its best turn, that has surface under
every ray: milliseconds, where the full sampling and the layout search take seconds to minutes
for a large code.
"""
from __future__ import annotations

import collections
import logging
import math
import threading
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
import trimesh

from ..config import AUTO_MIN_MODULE_MM
from ..errors import PlacementError
from ..code.qr import ECC_LEVELS, smallest_version, symbol_size

#: Rays a side of the grid cast over a spot.
GRID_RAYS = 41
#: Turns of the square tried (it has a quarter turn's symmetry), and how much larger a square
#: in a turn between two of them may be before it meets the same ray (1 / cos 2.5° + sin 2.5°).
TURNS_DEG = np.arange(0.0, 90.0, 5.0)
TURN_SLACK = 1.05
#: Module sizes a suggestion may go down to: printable (resin) but below the readability floor.
SMALLEST_MODULE_MM = 0.8
#: A suggested code fills at most this share of the room found: the sampling needs a margin
#: around the region, and the room is measured between rays.
ROOM_SHARE = 0.9
#: A model is taken for a part drawn in metres or inches (``units_hint``) when, read in those
#: units, it is at most this large (mm, a large printer's bed) and the code fits it: a 30 mm
#: part in mm would be 762 mm in inches, no part anyone prints, so it gets no such advice.
UNIT_PART_MAX_MM = 500.0
UNIT_FACTORS = ((1000.0, "metres"), (25.4, "inches"))


@dataclass(frozen=True)
class Code:
    """What decides a code's size: its symbol and its module."""

    version: int
    ecc: str
    module_size_mm: float
    quiet_zone: int = 4

    @property
    def modules(self) -> int:
        """Modules a side, the quiet zone included."""
        return symbol_size(self.version) + 2 * self.quiet_zone

    @property
    def side_mm(self) -> float:
        return self.modules * self.module_size_mm

    def describe(self) -> str:
        return (f"{self.side_mm:.1f} mm square (version {self.version}-{self.ecc}: "
                f"{self.modules} modules of {self.module_size_mm:g} mm, quiet zone included)")


def room_mm(mesh: trimesh.Trimesh, origins: np.ndarray, normals: np.ndarray, limit_mm: float,
            rays: int = GRID_RAYS, refine: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """How large a square, centred on each spot and in its best turn, has a surface facing the
    scanner under every ray (seen along the spot's normal from outside the model).

    Each pass casts ``rays`` x ``rays`` rays over the square that holds every turn of the
    ``limit``-square; where the room found is smaller, the grid is cast again (at most
    ``refine`` times) over just that much, until its step is 2 % of the room.

    Returns
    -------
    lower, upper : (k,) float
        Side in mm, up to ``limit_mm``: ``upper`` is a square that certainly does not fit (it
        holds a ray that finds no surface, whatever its turn: the turns between the 5° steps
        are allowed for); ``lower`` the largest that fits between the rays, less two steps.
    """
    origins = np.atleast_2d(np.asarray(origins, dtype=np.float64))
    normals = np.atleast_2d(np.asarray(normals, dtype=np.float64))
    limits = np.full(len(origins), float(limit_mm))
    lower, upper = limits.copy(), np.full(len(origins), np.inf)
    todo = np.arange(len(origins))
    for _ in range(refine + 1):
        side, step = _largest_square(mesh, origins[todo], normals[todo], limits[todo], rays)
        short = side < limits[todo]
        lower[todo[short]] = np.maximum(0.0, side[short] - 2.0 * step[short])
        upper[todo[short]] = np.minimum(upper[todo[short]], TURN_SLACK * side[short])
        again = short & (step > 0.02 * side)
        limits[todo[again]] = side[again] + 2.0 * step[again]
        todo = todo[again]
        if len(todo) == 0:
            break
    return lower, upper


def _largest_square(mesh, origins, normals, sides, rays: int):
    """(side of the largest centred square holding no bad ray, in its best turn, at most
    ``sides``; the grid step) for each spot, from one batch of rays."""
    unit = np.linspace(-1.0, 1.0, rays)
    gx, gy = (a.ravel() for a in np.meshgrid(unit, unit))
    reach = 0.5 * np.sqrt(2.0) * np.asarray(sides, dtype=np.float64)   # every turn's corner
    bad = _bad_rays(mesh, origins, normals, reach, gx, gy)
    angles = np.radians(TURNS_DEG)[:, None]
    # Half side of the square, turned by each angle, through each grid point (unit grid).
    through = np.maximum(np.abs(gx * np.cos(angles) + gy * np.sin(angles)),
                         np.abs(-gx * np.sin(angles) + gy * np.cos(angles)))      # (T, P)
    nearest = np.where(bad[:, None, :], through[None], np.inf).min(axis=2)        # (k, T)
    side = np.minimum(2.0 * nearest.max(axis=1) * reach, sides)
    return side, 2.0 * reach / (rays - 1)


def _bad_rays(mesh, origins, normals, reach, gx, gy) -> np.ndarray:
    """(k, P) bool: the grid point ``(gx, gy) * reach`` of each spot's tangent plane has no
    surface facing the scanner below it. A miss is confirmed by a second ray a hair away (a
    ray through a shared edge can slip between two triangles)."""
    corners = np.array([[x, y, z] for x in mesh.bounds[:, 0] for y in mesh.bounds[:, 1]
                        for z in mesh.bounds[:, 2]])
    verdicts = []
    for nudge in (0.0, 1e-3):
        starts, directions = [], []
        for origin, normal, r in zip(origins, normals, reach):
            u, v = _tangent_axes(normal)
            top = float(((corners - origin) @ normal).max()) + 1.0
            x, y = r * (gx + nudge), r * (gy + 0.6 * nudge)
            starts.append(origin + top * normal + x[:, None] * u + y[:, None] * v)
            directions.append(np.repeat(-normal[None], len(gx), axis=0))
        hit = mesh.ray.intersects_first(np.concatenate(starts), np.concatenate(directions))
        hit = hit.reshape(len(origins), len(gx))
        facing = np.einsum("kpj,kj->kp", np.asarray(mesh.face_normals)[np.maximum(hit, 0)],
                           normals)
        verdicts.append((hit < 0) | (facing <= 0.0))
    return verdicts[0] & verdicts[1]


def check_fits_at(mesh, origin, normal, code: Code, payload: str, scale: float = 1.0) -> None:
    """PlacementError, with sizes and what would fit, when ``code`` cannot fit at ``origin``
    (``scale``: the one already applied, for the advice of a model in other units)."""
    lower, upper = (float(r[0]) for r in room_mm(mesh, origin, normal, 1.02 * code.side_mm))
    if upper >= code.side_mm:
        return
    raise PlacementError(
        f"the code does not fit here: it is {code.describe()}, but the surface around --at "
        f"ends or turns away within a square of {lower:.0f}-{upper:.0f} mm (in its best "
        f"turn); {what_fits(payload, code, ROOM_SHARE * lower)}"
        f"{units_hint(mesh, code, scale, origin, normal)}")


def roomiest(mesh, limit_mm: float, seed: int = 0, candidates: int = 200,
             enough_mm: float = math.inf) -> tuple[float, np.ndarray] | None:
    """``(side in mm, surface point)`` of the largest square (centred on a surface point, in
    its best turn) with surface facing the scanner under it, over ``candidates`` seeded points,
    measured up to ``limit_mm`` (``room_mm``, refined for the best 8); None without surface.
    A coarse estimate reaching ``enough_mm`` is returned at once."""
    points, faces = sample_surface_even(mesh, candidates, seed)
    if len(points) == 0:
        return None
    normals = np.asarray(mesh.face_normals)[faces]
    lower, upper = room_mm(mesh, points, normals, limit_mm, rays=21, refine=0)
    if upper.max() >= enough_mm:
        best = int(np.argmax(upper))
        return float(upper[best]), points[best]
    top = np.argsort(-upper, kind="stable")[:8]
    lower[top], _ = room_mm(mesh, points[top], normals[top], limit_mm)
    best = int(np.argmax(lower))
    return float(lower[best]), points[best]


def check_fits_somewhere(mesh, code: Code, payload: str, seed: int = 0,
                         candidates: int = 200, scale: float = 1.0) -> None:
    """PlacementError when no surface point of ``mesh`` has room for ``code``'s square
    (``scale``: the one already applied, for the advice of a model in other units)."""
    found = roomiest(mesh, 1.02 * code.side_mm, seed, candidates, enough_mm=code.side_mm)
    if found is None:
        raise PlacementError("the model has no surface to place a code on")
    room, point = found
    if room >= code.side_mm:
        return
    where = ", ".join(f"{c:.1f}" for c in point)
    raise PlacementError(
        f"no spot on this model has room for the code: it is {code.describe()}; the roomiest "
        f"surface found (near {where}) holds about a {room:.1f} mm square; "
        f"{what_fits(payload, code, ROOM_SHARE * room)}{units_hint(mesh, code, scale, seed=seed)}")


def units_hint(mesh, code: Code, scale: float = 1.0, at=None, normal=None,
               seed: int = 0) -> str:
    """The end of a "does not fit" refusal for a model drawn in metres or inches: "; the model
    is only N mm across: if it was drawn in inches, pass --scale 25.4" (with ``at``, the point
    scaled too), or "" when the model is no such part.

    It is one when its largest extent, read in those units, is at most ``UNIT_PART_MAX_MM``
    and ``code`` would fit it at that scale: at ``at`` (facing ``normal``), or anywhere."""
    across = float(np.max(mesh.extents))
    for factor, unit in UNIT_FACTORS:
        if across * factor > UNIT_PART_MAX_MM:
            continue
        side = code.side_mm / factor
        if normal is None:
            found = roomiest(mesh, 1.02 * side, seed, enough_mm=side)
            fits = found is not None and found[0] >= side
        else:
            fits = float(room_mm(mesh, at, normal, 1.02 * side)[1][0]) >= side
        if not fits:
            continue
        flags = f"--scale {scale * factor:g}"
        if at is not None:
            flags += " --at " + ",".join(f"{factor * c:.2f}" for c in np.asarray(at).ravel())
        return f"; the model is only {across:.3g} mm across: if it was drawn in {unit}, " \
            f"pass {flags}"
    return ""


def what_fits(payload: str, code: Code, side_mm: float) -> str:
    """The advice after a refusal: the settings whose code fits a ``side_mm`` square (the
    code's own version at its ECC, or the smallest version holding the payload at a lower
    ECC), readable module sizes first."""
    options = []
    for ecc in ECC_LEVELS[:ECC_LEVELS.index(code.ecc) + 1][::-1]:
        versions = [smallest_version(payload, ecc)]
        if ecc == code.ecc:
            versions.insert(0, code.version)
        for version in versions:
            if version is None:
                continue
            modules = symbol_size(version) + 2 * code.quiet_zone
            options.append((ecc, version, math.floor(10.0 * side_mm / modules) / 10.0))
    for floor in (AUTO_MIN_MODULE_MM, SMALLEST_MODULE_MM):
        for ecc, version, module in options:
            if module < floor:
                continue
            flags = f"--module-size {module:g}"
            if ecc != code.ecc:
                flags += f" --ecc {ecc}"
            if version != code.version:
                flags += f" --version {version}"
            caveat = "" if module >= AUTO_MIN_MODULE_MM else \
                f" (below {AUTO_MIN_MODULE_MM} mm, where printed codes read reliably)"
            return f"{flags} would fit{caveat}"
    version = smallest_version(payload, "L") or 40
    smallest = Code(version, "L", AUTO_MIN_MODULE_MM)
    return (f"no code holding this text fits: the smallest, version {version}-L, is "
            f"{smallest.side_mm:.1f} mm square at {AUTO_MIN_MODULE_MM} mm modules; choose a "
            "larger surface (or --scale), or a shorter text")


def sample_surface_even(mesh, count: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """trimesh's even sampling (points, faces), without its "only got n/m samples!" warning:
    rejection sampling comes short on thin parts (a trophy's stem), which is expected and
    harmless here (the searches use the points they get), and the user can do nothing about."""
    with _quiet_short_samples():
        return trimesh.sample.sample_surface_even(mesh, count, seed=seed)


class _ShortSampleFilter(logging.Filter):
    """Drops trimesh's short-sample warning in the threads sampling for shadowqr (counted, so
    nested calls nest), and nothing else: the user's own sampling elsewhere still warns."""

    def __init__(self):
        super().__init__()
        self.threads: collections.Counter = collections.Counter()

    def filter(self, record: logging.LogRecord) -> bool:
        return threading.get_ident() not in self.threads or \
            not record.getMessage().lower().startswith("only got")


_SAMPLE_LOGGER = logging.getLogger("trimesh.sample")
_SHORT_FILTER = _ShortSampleFilter()
_SHORT_LOCK = threading.Lock()


@contextmanager
def _quiet_short_samples():
    thread = threading.get_ident()
    with _SHORT_LOCK:
        if not _SHORT_FILTER.threads:
            _SAMPLE_LOGGER.addFilter(_SHORT_FILTER)
        _SHORT_FILTER.threads[thread] += 1
    try:
        yield
    finally:
        with _SHORT_LOCK:
            _SHORT_FILTER.threads[thread] -= 1
            if _SHORT_FILTER.threads[thread] <= 0:
                del _SHORT_FILTER.threads[thread]
            if not _SHORT_FILTER.threads:
                _SAMPLE_LOGGER.removeFilter(_SHORT_FILTER)


def _tangent_axes(normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    helper = np.array([1.0, 0.0, 0.0]) if abs(normal[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(normal, helper)
    u /= np.linalg.norm(u)
    return u, np.cross(normal, u)
