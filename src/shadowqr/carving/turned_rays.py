"""The rays of a lamp turned about the normal, walked toward it cell by cell (compiled).

``carve.turned_light_bound`` asks, for every dark lattice point of the finder patterns and each
turned lamp, how high the point may sit and still be shadowed by a white cell on the ray's way
in. The walk is one row a step with at most one column crossing between; it is compiled with
numba because the optimizer carves a few hundred trial plans per code, and as numpy over all
rays at once this walk was most of each carving (docs/speed.md).
"""
from __future__ import annotations

import numpy as np

_compiled = None


def highest_blocked(white: np.ndarray, rows: np.ndarray, cols: np.ndarray, coords: np.ndarray,
                    edges: np.ndarray, turns_rad: np.ndarray, tan_e: float,
                    reach: int) -> np.ndarray:
    """(len(turns_rad), len(rows)) the highest a lattice point ``(rows[p], cols[p])`` may be
    for the ray toward the lamp turned ``turns_rad[a]`` to meet a white cell above it within
    ``reach`` rows (-inf where none is met). ``white``: heights, -inf on dark cells;
    ``edges``: the cell borders around ``coords`` (canonical: the lamp beyond row 0)."""
    global _compiled
    if _compiled is None:
        import numba                       # imported on first use: the CLI starts faster

        _compiled = numba.njit(cache=True, nogil=True)(walk)
    return _compiled(np.ascontiguousarray(white, dtype=np.float64), rows.astype(np.int64),
                     cols.astype(np.int64), coords.astype(np.float64),
                     edges.astype(np.float64), np.sin(turns_rad), np.cos(turns_rad),
                     float(tan_e), int(reach))


def walk(white, rows, cols, coords, edges, sin_t, cos_t, tan_e, reach):
    """:func:`highest_blocked` as plain Python (``sin_t``, ``cos_t`` of the turns): what is
    compiled, and what a test compares the compiled walk with."""
    n = len(coords)
    out = np.full((len(sin_t), len(rows)), -np.inf)
    for a in range(len(sin_t)):
        s, c = sin_t[a], cos_t[a]
        s_div = 1.0 if s == 0 else s
        for p in range(len(rows)):
            row, col = rows[p], cols[p]
            x0, y0 = coords[col], coords[row]
            bound = -np.inf
            for _ in range(reach):
                t_out = (y0 - edges[row]) / c           # leaves its row toward row 0
                x = x0 + t_out * s
                col_out = col                           # the cell with edges[k] < x <= edges[k+1]
                while col_out + 1 <= n and edges[col_out + 1] < x:
                    col_out += 1
                while col_out >= 0 and edges[col_out] >= x:
                    col_out -= 1
                if col_out < 0 or col_out >= n or row <= 0:
                    break
                if col_out != col:                      # crosses a column inside this row
                    side = edges[min(col + 1, n)] if s > 0 else edges[col]
                    bound = max(bound, white[row, col_out] - (side - x0) / s_div * tan_e)
                row -= 1
                bound = max(bound, white[row, col_out] - t_out * tan_e)
                col = col_out
            out[a, p] = bound
    return out
