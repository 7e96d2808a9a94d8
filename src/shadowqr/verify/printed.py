"""``verify --printed``: the code as a printer makes it, not as the mesh describes it.

A chunk of the carved mesh around the code is sliced with PrusaSlicer at the report's printer
and orientation; the extrusions near the code are rebuilt bead by bead (see
:mod:`shadowqr.verify.toolpaths`), moved back to the model's axes and checked by the same
path tracer, camera and decoders as the ideal mesh. See docs/method/printed.md.
"""
from __future__ import annotations

import io
import math
import time
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from ..errors import InputError
from ..fabrication.orientation import up_rotation
from ..fabrication.printed import is_ideal
from ..fabrication.printers import PRINTERS, PrintProfile
from .render import frame_from_report, select_variant
from .run import run_verification
from .slicer import SLICER_TIMEOUT_S, slice_mesh, slice_settings, slicer_path
from .toolpaths import Toolpaths, bead_mesh, gcode_settings, parse_gcode

__all__ = ["PrintedCheck", "check_printed", "decision", "decided", "layered", "up_rotation",
           "surface_heights", "code_chunk"]

#: The chunk reaches this far beyond the rendered view on each side (mm): its cut walls, and
#: the perimeters PrusaSlicer lays along them, stay out of the picture.
CHUNK_MARGIN_MM = 3.0
#: ... and this far behind the lowest point of the surface: room for the perimeters and solid
#: layers a printer lays under a surface.
CHUNK_DEPTH_MM = 3.0
#: Beads lower than this below the lowest point of the surface are inside the part: dropped.
HIDDEN_BELOW_MM = 1.0
#: Where the chunk is put on the bed (mm): inside any common printer's bed.
BED_CENTRE_MM = (100.0, 100.0)


@dataclass
class PrintedCheck:
    """What :func:`check_printed` returns: the JSON-ready verdict and its images."""

    verdict: dict
    images: dict = field(default_factory=dict)


def layered(report: dict) -> bool:
    """Whether the report's printer lays steps the ideal mesh does not have (FDM): its
    ``print.layer_mm`` or ``line_mm`` above what the simulator treats as ideal."""
    block = report.get("print") or {}
    if block.get("layer_mm") is None:
        return False
    return not is_ideal(PrintProfile("report", float(block["layer_mm"]),
                                     float(block.get("line_mm") or 0.0), 0.0))


def decision(verdict: dict, report: dict) -> dict:
    """Which check decides whether the part scans: ``{"passed", "by"}``.

    A layered printer (FDM) never makes the ideal mesh, so once the part as printed was
    checked (``verdict["printed"]``) it alone decides; for a resin print, or without the
    printed check, the ideal mesh decides (and, with it, the printed check too)."""
    printed = verdict.get("printed")
    if printed is None:
        return {"passed": bool(verdict["passed"]), "by": "the ideal mesh"}
    if layered(report):
        return {"passed": bool(printed["passed"]), "by": "the part as printed"}
    return {"passed": bool(verdict["passed"]) and bool(printed["passed"]),
            "by": "the ideal mesh and the part as printed"}


def decided(verdict: dict, printed: dict, report: dict) -> dict:
    """``verdict`` (the ideal mesh's) with the printed check's verdict ``printed`` added and
    ``passed``/``reason`` those of the :func:`decision`: what every face reports."""
    out = {**verdict, "printed": printed}
    out["decision"] = choice = decision(out, report)
    if choice["by"] == "the part as printed":
        out["reason"] = (f"{printed['reason']} (decided by the part as printed; the ideal "
                         f"mesh: {verdict['reason']})")
    elif not printed["passed"]:
        out["reason"] = f"{verdict['reason']}; {printed['reason']}"
    out["passed"] = choice["passed"]
    return out


def _frame_axes(view) -> np.ndarray:
    """(3, 3) rows u, v, normal: model -> frame coordinates (relative to the origin)."""
    return np.stack([view.u, view.v, view.normal])


def surface_heights(vertices, faces, view, half_mm: float, n: int = 48) -> np.ndarray:
    """(n, n) height along the code's normal of the first surface a ray from above meets, on
    a grid over |u|, |v| <= half_mm; NaN where a ray meets nothing. Mitsuba's ray caster, so
    a million bead triangles take a second."""
    mi = _mitsuba()
    local = (np.asarray(vertices, np.float64) - view.origin).astype(np.float32)
    shape = _mi_mesh(mi, local, np.asarray(faces, np.uint32))
    scene = mi.load_dict({"type": "scene", "mesh": shape})
    heights = local.astype(np.float64) @ view.normal
    top = float(heights.max()) + 1.0
    g = (np.arange(n) + 0.5) / n * 2 * half_mm - half_mm
    uu, vv = np.meshgrid(g, g)
    origins = (uu.ravel()[:, None] * view.u + vv.ravel()[:, None] * view.v
               + top * view.normal)
    t = _ray_distances(mi, scene, origins, -view.normal)
    return np.where(np.isfinite(t), top - t, np.nan).reshape(n, n)


def _mitsuba():
    select_variant()
    import mitsuba as mi

    return mi


def _mi_mesh(mi, local: np.ndarray, faces: np.ndarray):
    shape = mi.Mesh("shadowqr_heights", len(local), len(faces), has_vertex_normals=False)
    params = mi.traverse(shape)
    params["vertex_positions"] = type(params["vertex_positions"])(local.ravel())
    params["faces"] = type(params["faces"])(faces.ravel())
    params.update()
    return shape


def _ray_distances(mi, scene, origins: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """Distance to the first hit of each ray (inf on a miss)."""
    d = [float(x) for x in direction]
    if mi.variant().startswith("scalar"):
        out = []
        for o in origins:
            si = scene.ray_intersect(mi.Ray3f(mi.Point3f(*map(float, o)), mi.Vector3f(*d)))
            out.append(float(si.t) if si.is_valid() else math.inf)
        return np.asarray(out)
    o = mi.Point3f(*(origins[:, i].astype(np.float32) for i in range(3)))
    si = scene.ray_intersect(mi.Ray3f(o, mi.Vector3f(*d)))
    t = np.array(si.t, dtype=np.float64)
    return np.where(np.array(si.is_valid(), dtype=bool), t, math.inf)


def code_chunk(mesh, view, half_mm: float, low_mm: float, high_mm: float):
    """The part of ``mesh`` inside the box |u|, |v| <= half_mm, low <= height <= high (frame
    coordinates): what is sliced. InputError when the mesh is not a closed solid."""
    import trimesh

    solid = mesh if isinstance(mesh, trimesh.Trimesh) else trimesh.Trimesh(*mesh,
                                                                           process=False)
    transform = np.eye(4)
    # Columns u, -v, normal: the frame is left-handed (u x v = -normal), a box's is not.
    transform[:3, :3] = np.stack([view.u, -view.v, view.normal], axis=1)
    transform[:3, 3] = view.origin + 0.5 * (low_mm + high_mm) * view.normal
    box = trimesh.creation.box((2 * half_mm, 2 * half_mm, high_mm - low_mm), transform)
    try:
        chunk = trimesh.boolean.intersection([solid, box], engine="manifold")
    except Exception as exc:  # manifold3d refuses anything but a closed, manifold solid
        raise InputError(f"--printed cuts the code's part out of the mesh, which needs a "
                         f"closed solid: {exc}; repair the mesh first") from None
    if chunk is None or len(chunk.faces) == 0:
        raise InputError("--printed found no solid around the code; is the report this "
                         "mesh's?")
    return chunk


@dataclass(frozen=True)
class _Printer:
    name: str
    layer_mm: float
    line_mm: float
    words: str


def _printer(report: dict, name: str | None) -> _Printer:
    """The printer to slice for: ``name`` if given, else the report's print block, else fdm."""
    block = report.get("print") or {}
    if name is None and block.get("layer_mm") and block.get("line_mm"):
        return _Printer(str(block.get("printer", "report")), float(block["layer_mm"]),
                        float(block["line_mm"]), "the report's printer")
    key = name or "fdm"
    if key not in PRINTERS:
        from ..errors import OptionError
        raise OptionError(f"--printer must be one of {', '.join(PRINTERS)}, got {name!r}")
    p = PRINTERS[key]
    words = "--printer" if name else "fdm: the report names no printer"
    return _Printer(p.name, p.layer_mm, p.line_mm, words)


def _orientation(report: dict, view) -> tuple[np.ndarray | None, str]:
    """The model direction that points up on the bed (None = +Z as it stands) and words."""
    up = (report.get("print") or {}).get("up_model")
    if up is None:
        words = ("printed as the model stands, +Z up: the report's print.up_model is unresolved "
                 "(--print-up auto)")
        direction = np.array([0.0, 0.0, 1.0])
    else:
        direction = np.asarray(up, np.float64) / np.linalg.norm(up)
        words = f"printed with model direction ({', '.join(f'{x:.3f}' for x in direction)}) up"
    tilt = math.degrees(math.acos(float(np.clip(direction @ view.normal, -1, 1))))
    words += f"; the code's normal is {tilt:.1f}° from the bed's up"
    if tilt > 120:
        words += " (it faces the bed: a real print needs supports there, none were sliced)"
    return (None if up is None else direction), words


def _stl(vertices: np.ndarray, faces: np.ndarray) -> bytes:
    import trimesh

    buffer = io.BytesIO()
    trimesh.Trimesh(vertices, faces, process=False).export(buffer, file_type="stl")
    return buffer.getvalue()


def _placed(chunk, rotation: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(vertices on the bed, t): bed = rotation @ model + t, centred on the bed, lowest at 0."""
    rotated = np.asarray(chunk.vertices, np.float64) @ rotation.T
    low, high = rotated.min(axis=0), rotated.max(axis=0)
    t = np.array([BED_CENTRE_MM[0] - 0.5 * (low[0] + high[0]),
                  BED_CENTRE_MM[1] - 0.5 * (low[1] + high[1]), -low[2]])
    return rotated + t, t


def _visible_beads(paths: Toolpaths, rotation, t, view, lowest_mm: float) -> Toolpaths:
    """The surface-type beads not deeper than ``lowest_mm`` along the code's normal."""
    paths = paths.of_types()
    axes = _frame_axes(view)
    heights = [((p - t) @ rotation - view.origin) @ axes[2] for p in (paths.start, paths.end)]
    return paths.select(np.maximum(*heights) >= lowest_mm)


def _backing(view, half_mm: float, low_mm: float, high_mm: float):
    """A plate under the beads, so no light comes from inside the part where beads were
    dropped (vertices, faces in model axes)."""
    import trimesh

    transform = np.eye(4)
    transform[:3, :3] = np.stack([view.u, -view.v, view.normal], axis=1)
    transform[:3, 3] = view.origin + 0.5 * (low_mm + high_mm) * view.normal
    plate = trimesh.creation.box((2 * half_mm, 2 * half_mm, high_mm - low_mm), transform)
    return np.asarray(plate.vertices), np.asarray(plate.faces)


def _deviation(printed: np.ndarray, ideal: np.ndarray, layer_mm: float) -> dict:
    """How far the bead surface lies from the ideal one along the normal, over the code."""
    d = (printed - ideal)[np.isfinite(printed) & np.isfinite(ideal)]
    if d.size == 0:
        return {"samples": 0}
    a = np.abs(d)
    return {"samples": int(d.size), "mean_mm": float(d.mean()),
            "median_abs_mm": float(np.median(a)), "p90_abs_mm": float(np.percentile(a, 90)),
            "within_half_layer": float(np.mean(a <= 0.5 * layer_mm + 1e-6))}


def _slice(mesh, view, printer: _Printer, report: dict, slicer_config, timeout_s, timings):
    """Cut the chunk, put it on the bed, slice it: (G-code, rotation, t, lowest height,
    orientation words, settings, note)."""
    t0 = time.perf_counter()
    vertices, faces = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    half = _view_half(view) + CHUNK_MARGIN_MM
    ideal = surface_heights(vertices, faces, view, half)
    if not np.isfinite(ideal).any():
        raise InputError("--printed found no surface over the code; is the report this mesh's?")
    low, high = float(np.nanmin(ideal)), float(np.nanmax(ideal))
    chunk = code_chunk(mesh, view, half, low - CHUNK_DEPTH_MM, high + 1.0)
    up, words = _orientation(report, view)
    rotation = up_rotation(up)
    placed, t = _placed(chunk, rotation)
    settings, note = slice_settings(printer.layer_mm, printer.line_mm, slicer_config)
    timings["cut"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    gcode = slice_mesh(_stl(placed, np.asarray(chunk.faces)), settings, timeout_s=timeout_s)
    timings["slice"] = time.perf_counter() - t0
    return gcode, rotation, t, low, words, settings, note, len(chunk.faces)


def _view_half(view) -> float:
    """Half the side the verification camera sees (code, quiet zone and one module)."""
    from .render import RenderSettings

    return 0.5 * (view.total_modules + 2.0 * RenderSettings().margin_modules) \
        * view.module_size_mm


def _printed_mesh(gcode: str, rotation, t, view, low: float):
    """(vertices, faces, beads, G-code layer and width): the rebuilt surface in model axes."""
    beads = _visible_beads(parse_gcode(gcode), rotation, t, view, low - HIDDEN_BELOW_MM)
    if len(beads) == 0:
        raise InputError("--printed: the slicer laid no line near the code (is the code "
                         "region thinner than one line?)")
    vertices, faces = bead_mesh(beads)
    vertices = (vertices - t) @ rotation
    plate_v, plate_f = _backing(view, _view_half(view) + CHUNK_MARGIN_MM,
                                low - CHUNK_DEPTH_MM, low - HIDDEN_BELOW_MM - 0.5)
    vertices = np.concatenate([vertices, plate_v])
    faces = np.concatenate([faces, plate_f + len(beads) * 16]).astype(np.uint32)
    return vertices, faces, beads


def _bead_stats(beads: Toolpaths) -> dict:
    outer = beads.of_types(("External perimeter",))
    counts = np.bincount(beads.kind, minlength=len(beads.types))
    return {"layer_mm": float(np.median(beads.height)),
            "width_mm": float(np.median(beads.width)),
            "external_perimeter_width_mm": (float(np.median(outer.width)) if len(outer)
                                            else None),
            "beads": len(beads),
            "beads_by_type": {name: int(c) for name, c in zip(beads.types, counts) if c}}


def _conditions(verdict: dict) -> list[dict]:
    keys = ("elevation_deg", "elevation_offset_deg", "azimuth_offset_deg", "decoded",
            "decoded_by", "ok", "contrast")
    return [{k: c[k] for k in keys} for c in verdict["conditions"]]


def toolpath_surface(mesh, report: dict, *, printer: str | None = None, slicer_config=None,
                     timeout_s: float = SLICER_TIMEOUT_S) -> tuple[np.ndarray, np.ndarray]:
    """(vertices, faces) in model axes: the code's chunk of ``mesh`` sliced as the report
    prints it and rebuilt bead by bead (what ``check_printed`` renders)."""
    view = frame_from_report(report)
    gcode, rotation, t, low, *_ = _slice(mesh, view, _printer(report, printer), report,
                                         slicer_config, timeout_s, {})
    vertices, faces, _ = _printed_mesh(gcode, rotation, t, view, low)
    return vertices, faces


def check_printed(mesh, report: dict, *, seed: int = 0, spp: int = 32,
                  elevation_offsets_deg: Sequence[float] = (-2.5, 0.0, 2.5),
                  printer: str | None = None, slicer_config=None,
                  timeout_s: float = SLICER_TIMEOUT_S) -> PrintedCheck:
    """Slice the code's chunk of ``mesh`` (trimesh, model axes, mm), rebuild its toolpath
    surface and verify that like the ideal mesh (design light + elevation offsets, ambient).

    ``printer`` overrides the report's print block (a name of ``PRINTERS``);
    ``slicer_config`` (a PrusaSlicer .ini) replaces every slicer setting. The verdict:
    ``{"passed", "reason", "printer", "orientation", "slicer", "gcode", "conditions",
    "reads_at_offsets", "ambient", "surface_deviation", "chunk_faces", "surface_faces",
    "timings_s"}``; ``images`` the photos, named ``printed_photo_*``.
    """
    t_start = time.perf_counter()
    executable = slicer_path()
    view = frame_from_report(report)
    chosen = _printer(report, printer)
    timings: dict[str, float] = {}
    gcode, rotation, t, low, words, settings, note, chunk_faces = _slice(
        mesh, view, chosen, report, slicer_config, timeout_s, timings)
    t0 = time.perf_counter()
    vertices, faces, beads = _printed_mesh(gcode, rotation, t, view, low)
    timings["rebuild"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    code_half = 0.5 * (view.total_modules - 8) * view.module_size_mm
    stats = _bead_stats(beads)
    deviation = _deviation(surface_heights(vertices, faces, view, code_half),
                           surface_heights(mesh.vertices, mesh.faces, view, code_half),
                           stats["layer_mm"])
    checked = run_verification((vertices, faces), report, seed=seed, spp=spp,
                               elevation_offsets_deg=elevation_offsets_deg)
    timings["render"] = time.perf_counter() - t0
    timings["total"] = time.perf_counter() - t_start
    v = checked.verdict
    conditions = _conditions(v)
    verdict = {
        "passed": bool(v["passed"]),
        "reason": f"as printed on {chosen.name} ({words.split(';')[0]}): {v['reason']}",
        "printer": {"name": chosen.name, "layer_mm": chosen.layer_mm,
                    "line_mm": chosen.line_mm, "source": chosen.words},
        "orientation": {"up_model": None if (report.get("print") or {}).get("up_model") is None
                        else [float(x) for x in rotation[2]], "words": words},
        "slicer": {"executable": executable, "settings": settings.to_dict(), "note": note,
                   "gcode_settings": gcode_settings(gcode)},
        "gcode": stats,
        "conditions": conditions,
        "reads_at_offsets": sorted(c["elevation_offset_deg"] for c in conditions if c["ok"]),
        "all_read": all(c["ok"] for c in conditions),
        "ambient": v["ambient"],
        "surface_deviation": deviation,
        "chunk_faces": int(chunk_faces), "surface_faces": int(len(faces)),
        "timings_s": {k: round(x, 2) for k, x in timings.items()},
    }
    images = {f"printed_{k}": a for k, a in checked.images.items() if k.startswith("photo_")}
    return PrintedCheck(verdict=verdict, images=images)
