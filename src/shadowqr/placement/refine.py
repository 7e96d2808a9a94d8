"""The local search around the best spot: on a scanned surface the minimal elevation changes
by degrees over a few millimetres, which neither the candidate spacing nor the coarse tier
resolves."""
from __future__ import annotations

import math

import numpy as np

from ..errors import PlacementError
from ..surface import orient

#: The pattern search: probes on a ring, its steps (region sides), moves a step, the score a
#: move must gain, and the spots it moved through that are checked exactly.
REFINE_PROBES = 6
REFINE_STEPS = (0.12, 0.06)
REFINE_MOVES = 2
REFINE_GAIN = 0.1
REFINE_EXACT = 3
#: The most probes one local search numbers (a ring for every move of every step).
MAX_PROBES = len(REFINE_STEPS) * REFINE_MOVES * REFINE_PROBES
#: Minimal elevations below this (degrees) count as flat: nothing to refine.
FLAT_DEG = 0.5


def rank_key(spot: dict):
    return (spot["score"], spot["_index"])


def refine(search, best: dict, first_index: int) -> dict:
    """Local pattern search around the best spot: ``REFINE_PROBES`` points on a ring
    ``step`` region sides away, for each step of ``REFINE_STEPS``, judged by the exact tier
    in its ``fine`` mode; the search moves to the best probe while it improves the score by
    ``REFINE_GAIN``, at most ``REFINE_MOVES`` times a step, and stops when the first ring
    brings nothing (a uniform surface: a sphere, a plane). The spots it moved through are
    then checked exactly, best first, until one beats ``best`` (at most
    ``REFINE_EXACT``). A spot needing no elevation at all is kept as it is.

    On a scanned surface the minimal elevation changes by degrees over a few millimetres,
    which neither the candidate spacing nor the coarse tier resolves."""
    if best["min_elevation_deg"] < FLAT_DEG:
        return best
    # Probes stay within this of the start: one set of faces serves them all.
    wander = 2.0 * search.half * sum(REFINE_MOVES * step for step in REFINE_STEPS)
    local = search.local(np.asarray(best["at"]),
                        search.reach(False, True) + wander + 2.0 * search.m)
    try:
        current = search.exact(best, fine=True, local=local)
    except PlacementError:
        return best
    visited = []
    index = first_index
    for level, step in enumerate(REFINE_STEPS):
        radius = step * 2.0 * search.half
        moves = 0
        for _ in range(REFINE_MOVES):
            centre = np.asarray(current["at"])
            u, v = orient.reference_axes(np.asarray(current["normal"]))
            # Finer rings are turned half a probe, so they look between the coarser ones.
            angles = 2.0 * math.pi * (np.arange(REFINE_PROBES) + 0.5 * (level % 2)) \
                / REFINE_PROBES
            moved = None
            for a in angles:
                index += 1
                spot = probe(search, centre + radius * (math.cos(a) * u + math.sin(a) * v),
                                   radius, index, local)
                if spot is not None and spot["score"] < current["score"] - REFINE_GAIN and \
                        (moved is None or rank_key(spot) < rank_key(moved)):
                    moved = spot
            if moved is None:
                break
            current = moved
            visited.append(moved)
            moves += 1
        if level == 0 and moves == 0:
            break
    winner = best
    for item in sorted(visited, key=rank_key)[:REFINE_EXACT]:
        try:
            spot = search.exact(dict(item, azimuth_deg=item["_azimuth"]))
        except PlacementError:
            continue
        if rank_key(spot) < rank_key(winner):
            winner = spot
            break
    return winner

def probe(search, target, radius: float, index: int, local) -> dict | None:
    """The exact tier (fine mode) at the surface point nearest ``target``; None where it
    fails."""
    try:
        point, face = orient.snap_to_surface(search.flat, target, radius)
    except PlacementError:
        return None
    normals, spread, folded = search.neighbourhoods(point[None],
                                                   search.topology.face_normals[face])
    if folded[0] or not search.allowed(point[None], normals)[0]:
        return None
    try:
        return search.exact(search.coarse(index, point, normals[0], float(spread[0])),
                           fine=True, local=local)
    except PlacementError:
        return None
