"""The alignment mark (``--mark arrow``): a small, shallow arrow engraved beside the code,
outside its quiet zone, pointing toward the lamp, so the printed part itself says where the
light goes.

The mark is a second, small square region on the surface: the code's normal and axes, its
centre moved along the lamp's in-plane direction, ``GAP_MODULES`` beyond the quiet zone's edge
-- on the lamp's side (the arrow then points away from the code, at the lamp), or on the far
side when there is no room there (it then points across the code, at the lamp). It is sampled
and rebuilt by the code's own machinery (``sampling.SurfacePatch``, ``sampling.sample``,
``build.build``) on the mesh the code is already carved into, and never takes a face of the
code's lattice. The arrow is drawn in square cells with the code's walls between them, so it
is a flat-floored engraving with near-vertical sides whose narrowest part (one cell, the tip)
is at least ``--min-feature`` wide, sunk ``mark_depth_mm`` along the normal.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import trimesh

from ..datatypes import Carving, Frame, Heightfield, Light, uncanonical
from ..errors import PlacementError, ShadowQRError
from ..simulate import shade
from ..surface import orient, sampling, shell, spot as spots
from . import build, printability

#: The arrow in cells: its length, the rows of its head (whose sides run at 45°, one cell a
#: row, so the head reads as a clean staircase), the width of its shaft (odd, so it is
#: centred) and the plain border around it inside the mark's square.
ARROW_CELLS = 15
HEAD_ROWS = 6
SHAFT_CELLS = 3
BORDER_CELLS = 2
#: Cells a module: the arrow is 5 modules long (never a cell narrower than --min-feature plus
#: a wall, so a coarse printer gets a larger arrow).
CELLS_PER_MODULE = 3
#: Samples along a cell side (its flat floor and its walls need no more).
SAMPLES_PER_CELL = 3
#: Untouched surface between the quiet zone's edge and the mark's square, in modules.
GAP_MODULES = 1.0
#: The surface under the mark may tilt this far from the code's normal: the engraving is cut
#: along the code's normal, and a steeper tilt slants its walls into overhangs.
MAX_TILT_DEG = 25.0


@dataclass(frozen=True, eq=False)
class Mark:
    """A carved alignment mark: the mesh with it, where it is, and its report entry."""

    mesh: trimesh.Trimesh
    """The mesh with the code and the mark carved."""
    frame: Frame
    """The mark's frame (the code's normal and axes; origin: the mark's centre on the
    surface)."""
    field: Heightfield
    """The mark's square, sampled (its ``patch_faces`` are faces of the code-carved mesh)."""
    carving: Carving
    """The engraved heights on the mark's sample grid and lattice."""
    report: dict
    """``report["mark"]``: shape, side, centre, direction, sizes, depth, gap, appearance."""

    def faces_near_edits(self, code_origin: np.ndarray, code_reach_mm: float) -> np.ndarray:
        """(k,) int: the faces of ``mesh`` that may come within reach of the code's or the
        mark's edit (where the self-intersection check looks)."""
        triangles = np.asarray(self.mesh.triangles)
        reach = np.sqrt(2.0) * self.field.half_size_mm + 2.0 * self.field.module_size_mm + \
            float(np.abs(self.carving.displacement(self.field)).max())
        return np.union1d(sampling.faces_near(triangles, code_origin, code_reach_mm),
                          sampling.faces_near(triangles, self.frame.origin, reach))


def arrow_cells() -> np.ndarray:
    """(n, n) bool, n = ``ARROW_CELLS + 2 * BORDER_CELLS``: the arrow's cells with its tip at
    row 0 (the canonical orientation of ``datatypes.canonical``: toward the light)."""
    n = ARROW_CELLS + 2 * BORDER_CELLS
    cells = np.zeros((n, n), dtype=bool)
    centre = n // 2
    for row in range(ARROW_CELLS):
        half = row if row < HEAD_ROWS else SHAFT_CELLS // 2
        cells[BORDER_CELLS + row, centre - half:centre + half + 1] = True
    return cells


def cell_size_mm(options) -> float:
    """Side of one arrow cell: a third of a module, never narrower than a printable feature
    between two walls."""
    return max(options.module_size_mm / CELLS_PER_MODULE,
               options.min_feature_mm + options.wall_mm)


def toward_lamp(normal: np.ndarray, lamp: Light) -> np.ndarray:
    """(3,) unit: the lamp's direction in the surface plane (where the arrow points)."""
    direction = lamp.direction - (lamp.direction @ normal) * normal
    return direction / np.linalg.norm(direction)


def carve_mark(mesh: trimesh.Trimesh, code, lamp: Light, options) -> Mark:
    """Engrave the arrow beside the code into ``mesh`` (the code already carved into it).

    Parameters
    ----------
    mesh : trimesh.Trimesh
        The code-carved mesh (``build.build``'s output).
    code : surface.spot.Spot
        The located code (its frame, region size and light axis).
    lamp : Light
    options : Options
        ``module_size_mm``, ``min_feature_mm``, ``wall_mm``, ``min_wall_mm``,
        ``mark_depth_mm`` and ``shade``.

    Raises
    ------
    PlacementError
        No usable surface beside the code on either side (off the mesh, too tilted, over an
        edge), or the engraving would cut into the ``--min-wall`` reserve.
    """
    topology = sampling.MeshTopology(mesh)
    side, frame, patch = _place(mesh, topology, code, lamp, _half_size_mm(options), options)
    field = sampling.sample(patch, ARROW_CELLS + 2 * BORDER_CELLS, cell_size_mm(options),
                            SAMPLES_PER_CELL, options.wall_mm)
    cells = uncanonical(arrow_cells(), code.region.light_axis)
    carving = _engrave(field, cells, options.mark_depth_mm)
    _check_wall(mesh, frame, field, carving, options)
    carved = build.build(mesh, frame, field, carving.vertex_heights_mm, patch.boundary_loop())
    entry = _report(code, frame, field, carving, side, lamp, options)
    entry["volume_change_mm3"] = round(_volume_change(mesh, carved, patch.faces), 4) \
        if mesh.is_watertight else None
    return Mark(mesh=carved, frame=frame, field=field, carving=carving, report=entry)


def _volume_change(mesh, carved, replaced: np.ndarray) -> float:
    """``carved.volume - mesh.volume`` from the edit alone: ``build`` keeps the untouched
    faces first and unchanged, so only the replaced and the new faces' signed volumes differ."""
    def signed(triangles):
        return float(np.einsum("ij,ij->", triangles[:, 0],
                               np.cross(triangles[:, 1], triangles[:, 2]))) / 6.0

    kept = len(mesh.faces) - len(replaced)
    new = np.asarray(carved.vertices)[np.asarray(carved.faces)[kept:]]
    return signed(new) - signed(np.asarray(mesh.vertices)[np.asarray(mesh.faces)[replaced]])


def check_room(mesh, topology, code, lamp: Light, options) -> None:
    """Refuse early (before the code is carved) when the uncarved surface beside the code has
    no room for the mark: the PlacementError ``carve_mark`` would raise at the end."""
    _place(mesh, topology, code, lamp, _half_size_mm(options), options)


def _half_size_mm(options) -> float:
    """Half the side of the mark's square."""
    return 0.5 * (ARROW_CELLS + 2 * BORDER_CELLS) * cell_size_mm(options)


def _place(mesh, topology, code, lamp: Light, half_mm: float, options):
    """``(side, frame, patch)`` of the mark's square: on the lamp's side of the code, else on
    the far side; a PlacementError naming both sides' problems when neither has room."""
    frame0 = code.frame
    direction = toward_lamp(frame0.normal, lamp)
    gap = GAP_MODULES * options.module_size_mm
    offset = code.field.half_size_mm + gap + half_mm
    problems = []
    for side, sign, where in (("lamp", 1.0, "on the lamp's side"),
                              ("far", -1.0, "on the far side")):
        centre = frame0.origin + sign * offset * direction
        try:
            frame, patch = _patch_at(mesh, topology, code, centre, half_mm, options)
        except PlacementError as exc:
            problems.append(f"{where} {exc}")
            continue
        return side, frame, patch
    raise PlacementError(
        f"no room for the alignment mark (a {2 * half_mm:.1f} mm square {gap:.1f} mm beyond "
        f"the quiet zone, toward or away from the lamp): {'; '.join(problems)}; move the code "
        "(--at), use a smaller --module-size, or use --mark none")


def _patch_at(mesh, topology, code, centre: np.ndarray, half_mm: float, options):
    """The mark's frame and patch centred (in the code's plane) at ``centre``; a
    PlacementError whose message says what is wrong with the surface there."""
    normal = code.frame.normal
    reach = 2.0 * half_mm
    locations, _, hit_faces = mesh.ray.intersects_location(
        (centre + reach * normal)[None], -normal[None], multiple_hits=True)
    heights = (np.asarray(locations).reshape(-1, 3) - centre) @ normal
    near = np.flatnonzero(np.abs(heights) <= reach)
    if len(near) == 0:
        raise PlacementError(f"there is no surface within {reach:.0f} mm of the code's plane "
                             "(it is off the model or curves away)")
    best = near[np.argmin(np.abs(heights[near]))]
    seed = int(hit_faces[best])
    if topology.face_normals[seed] @ normal < np.cos(np.radians(MAX_TILT_DEG)):
        raise PlacementError(f"the surface is tilted more than {MAX_TILT_DEG:g}° from the "
                             "code's")
    frame = replace(code.frame, origin=np.asarray(locations[best], dtype=np.float64))
    try:
        patch = sampling.SurfacePatch(mesh, frame, half_mm, seed,
                                      margin_mm=spots.patch_margin_mm(options),
                                      topology=topology)
    except PlacementError:
        raise PlacementError("the surface runs over an edge, folds or has a hole") \
            from None
    tilt = np.degrees(np.arccos(np.clip(
        orient.area_weighted_normal(mesh, patch.faces, normal) @ normal, -1.0, 1.0)))
    if tilt > MAX_TILT_DEG:
        raise PlacementError(f"the surface is tilted {tilt:.0f}° from the code's (more than "
                             f"{MAX_TILT_DEG:g}°)")
    corners = code.frame.to_frame(topology.triangles[patch.faces].reshape(-1, 3))
    inside = np.abs(corners[:, :2]).max(axis=1).reshape(-1, 3) < code.field.half_size_mm
    if inside.all(axis=1).any():
        raise ShadowQRError("internal error: the alignment mark's region reaches into the "
                            "code's; nothing was written; please report this model and --at")
    return frame, patch


def _engrave(field: Heightfield, cells: np.ndarray, depth_mm: float) -> Carving:
    """The arrow's cells sunk ``depth_mm`` along the normal, on both lattices (each cell is
    a module of ``field``: its walls are the lattice's narrow intervals)."""
    s = field.samples_per_module
    on_samples = np.kron(cells, np.ones((s, s), dtype=bool))
    on_lattice = np.kron(cells, np.ones((s + 1, s + 1), dtype=bool))
    return Carving(sample_heights_mm=field.heights_mm - depth_mm * on_samples,
                   vertex_heights_mm=field.vertex_heights_mm - depth_mm * on_lattice)


def _check_wall(mesh, frame: Frame, field: Heightfield, carving: Carving, options) -> None:
    """Refuse an engraving that leaves less than ``--min-wall`` behind it (``shell``'s limit,
    as for the code, on the samples and on the lattice)."""
    limit = shell.inward_limit_mm(mesh, frame, field, options.min_wall_mm)
    for depth, allowed in ((-carving.displacement(field), limit),
                           (field.vertex_heights_mm - carving.vertex_heights_mm,
                            shell.limit_on_lattice(limit, field))):
        allowed = np.maximum(np.nan_to_num(allowed, nan=0.0), 0.0)
        too_deep = (depth > shell.TOLERANCE_MM) & (depth > allowed + shell.TOLERANCE_MM)
        if too_deep.any():
            raise PlacementError(
                f"the alignment mark's {options.mark_depth_mm:g} mm engraving would leave less "
                f"than --min-wall {options.min_wall_mm:g} mm behind it (at most "
                f"{float(allowed[too_deep].min()):.2f} mm may be cut there); use a smaller "
                "--mark-depth, or --mark none")


def _report(code, frame: Frame, field: Heightfield, carving: Carving, side: str, lamp: Light,
            options) -> dict:
    """``report["mark"]``: what was carved where, measured on the carving itself."""
    cell = field.module_size_mm
    sunk = field.vertex_heights_mm - carving.vertex_heights_mm
    engraved = sunk > 1e-9
    gx, gy = np.meshgrid(field.vertex_x_mm, field.vertex_y_mm)
    points = frame.to_mesh(np.stack([gx[engraved], gy[engraved],
                                     carving.vertex_heights_mm[engraved]], axis=1))
    in_code = code.frame.to_frame(points)
    gap = np.abs(in_code[:, :2]).max(axis=1) - code.field.half_size_mm
    feature = printability.min_feature_mm(carving.vertex_heights_mm, field.vertex_x_mm,
                                          field.vertex_y_mm, field.vertex_heights_mm)
    disparity, darkening = _appearance(field, carving, frame, lamp, options)
    return {"shape": "arrow", "side": side,
            "center": [round(float(c), 6) for c in frame.origin],
            "points_to": [round(float(c), 9) for c in toward_lamp(frame.normal, lamp)],
            "length_mm": round(ARROW_CELLS * cell, 4),
            "width_mm": round((2 * HEAD_ROWS - 1) * cell, 4),
            "shaft_width_mm": round(SHAFT_CELLS * cell, 4),
            "cell_mm": round(cell, 4),
            "region_size_mm": round(2.0 * field.half_size_mm, 4),
            "depth_mm": round(float(sunk.max()), 6),
            "gap_to_quiet_zone_mm": round(float(gap.min()), 4),
            "min_feature_mm": None if feature["min_feature_mm"] is None
            else round(feature["min_feature_mm"], 4),
            "ambient_disparity": disparity, "ambient_darkening": darkening}


def _appearance(field: Heightfield, carving: Carving, frame: Frame, lamp: Light,
                options) -> tuple[float, float]:
    """The simulated look of the mark under ambient light (the code's shader, its occlusion
    reach kept in mm): RMS of Qa - U over the mark's square (the code's
    ``visual_disparity``), and how much darker the arrow's floor is on average (how well a
    person sees it)."""
    radius_mm = options.shade.ao_radius_modules * options.module_size_mm
    config = replace(options.shade, ao_radius_modules=radius_mm / field.module_size_mm)
    shader = shade.Shader(field.sample_spacing_mm, field.samples_per_module, config)
    images = shader.images(field.heights_mm, carving.sample_heights_mm,
                           frame.direction_in_frame(lamp.direction))
    difference = images.Qa - images.U
    floor = carving.displacement(field) < -1e-9
    return (round(float(np.sqrt(np.mean(difference ** 2))), 5),
            round(float(-difference[floor].mean()), 5))
