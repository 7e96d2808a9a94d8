"""The mean carving depth D̄ measured on the output mesh (by ray casting), to check the report's
number against the geometry actually written."""
from __future__ import annotations

import numpy as np
import trimesh

from shadowqr.surface.sampling import sample_centres

#: |Δh| above this counts as carved when measuring D̄ on the output mesh (mm).
MESH_TOL_MM = 1e-6
#: A second, coarser threshold: re-triangulating a curved region moves its uncarved surface by
#: up to a few µm (chord error), which the 1e-6 mm threshold counts as carving.
MESH_TOL_COARSE_MM = 0.01


def _heights(mesh: trimesh.Trimesh, origin, normal, points_above, up: float):
    """Height along N of the first surface below each point (NaN where the ray misses)."""
    directions = np.repeat(-normal[None], len(points_above), axis=0)
    loc, index_ray, _ = mesh.ray.intersects_location(points_above, directions,
                                                     multiple_hits=False)
    h = np.full(len(points_above), np.nan)
    h[index_ray] = (loc - origin) @ normal
    return h


def mesh_mean_depth(original: trimesh.Trimesh, result) -> dict:
    """Ray-cast original and carved mesh along -N at the region's sample centres (module/5
    spacing, quiet zone included); mean |Δh| where |Δh| > MESH_TOL_MM."""
    rep = result.report
    frame = rep["frame"]
    origin, normal = np.array(frame["origin"]), np.array(frame["normal"])
    u, v = np.array(frame["u"]), np.array(frame["v"])
    m = rep["qr"]["module_size_mm"]
    total = rep["qr"]["modules"] + 2 * rep["qr"]["quiet_zone_modules"]
    xs = sample_centres(total, m, 5)
    gx, gy = np.meshgrid(xs, xs)
    up = total * m + 10.0      # well above the region; nothing else lies along +N (checked)
    points = origin + gx.ravel()[:, None] * u + gy.ravel()[:, None] * v + up * normal
    h0 = _heights(original, origin, normal, points, up)
    h1 = _heights(result.mesh, origin, normal, points, up)
    ok = np.isfinite(h0) & np.isfinite(h1)
    # The report's carved samples (same grid: rows along v, columns along u).
    reported = (np.abs(np.asarray(result.images["depth"])) > 1e-9).ravel()
    same = reported.shape == ok.shape
    full = h1 - h0
    dh = full[ok]
    carved = np.abs(dh) > MESH_TOL_MM
    coarse = np.abs(dh) > MESH_TOL_COARSE_MM
    on_reported = ok & reported if same else np.zeros_like(ok)
    off_reported = ok & ~reported if same else np.zeros_like(ok)
    return {"mean": float(np.abs(dh[carved]).mean()) if carved.any() else 0.0,
            "mean_coarse": float(np.abs(dh[coarse]).mean()) if coarse.any() else 0.0,
            "mean_reported": float(np.abs(full[on_reported]).mean()) if on_reported.any()
            else float("nan"),
            "max_off_reported": float(np.abs(full[off_reported]).max()) if off_reported.any()
            else 0.0,
            "carved_samples": int(carved.sum()), "coarse_samples": int(coarse.sum()),
            "max_in": float(max(0.0, -dh.min())) if dh.size else 0.0,
            "max_out": float(max(0.0, dh.max())) if dh.size else 0.0,
            "missed": int((~ok).sum()), "samples": int(ok.size)}
