"""The simulator's readability checks (readability.py): finder patterns judged against a local
threshold, and the share of the error correction left for the camera."""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from shadowqr.simulate import readability
from shadowqr.code import qr

PAYLOAD = "https://example.com/p/42"
S = 5
WHITE, BLACK = 0.9, 0.3


def _image(grid) -> np.ndarray:
    """The ideal simulated image: flat module blocks, quiet zone included."""
    values = np.where(grid.padded_dark(), BLACK, WHITE)
    return np.kron(values, np.ones((S, S)))


def _module(image, r, c, value):
    image[r * S:(r + 1) * S, c * S:(c + 1) * S] = value


def test_a_clean_image_passes_every_check():
    grid = qr.encode(PAYLOAD, version=3)
    readable = readability.readability(_image(grid), grid, S)
    assert readable.module_errors == 0 and readable.finder_errors == 0
    assert readable.decoded and readability.failure_reason(readable) is None


def test_a_dim_finder_ring_module_fails_even_when_error_correction_would_read_the_code():
    """One module of a finder's light ring darker than its surroundings: no Reed-Solomon
    block notices (function patterns carry no data), yet the finder is broken."""
    grid = qr.encode(PAYLOAD, version=3)
    q = grid.quiet_zone
    image = _image(grid)
    _module(image, q + 5, q + 3, 0.5)          # bottom row of the top-left finder's light ring
    readable = readability.readability(image, grid, S)
    assert readable.finder_errors == 1
    assert readable.rs_decoded
    reason = readability.failure_reason(readable)
    assert reason is not None and "finder-pattern" in reason
    # A ring corner is off the scan lines through the finder's centre, where a decoder
    # measures the 1:1:3:1:1 runs: not counted.
    corner = _image(grid)
    _module(corner, q + 1, q + 5, 0.5)
    assert readability.readability(corner, grid, S).finder_errors == 0
    # The same darkening on a data module is left to the error correction.
    data = _image(grid)
    rows, cols = np.nonzero(~grid.function & ~grid.dark)
    _module(data, q + rows[0], q + cols[0], 0.5)
    assert readability.readability(data, grid, S).finder_errors == 0


def test_a_finder_corner_dimmed_evenly_still_counts_as_found():
    """Curvature that dims a whole corner (a gradient a decoder's local binarizer follows)
    is not a finder error, although the global threshold calls its light modules dark."""
    grid = qr.encode(PAYLOAD, version=3)
    q = grid.quiet_zone
    image = _image(grid)
    corner = (q + 9) * S
    image[:corner, :corner] *= 0.6                       # light 0.54, dark 0.18
    readable = readability.readability(image, grid, S)
    assert readable.finder_errors == 0
    assert readable.module_errors > 0                    # the global threshold is 0.6


def test_reserve_problem_asks_for_unused_correction_capacity():
    grid = qr.encode(PAYLOAD, version=3)
    readable = readability.readability(_image(grid), grid, S)
    capacity = grid.block_capacity                       # one block of 13 for 3-M
    assert capacity.tolist() == [13]
    ok = replace(readable, block_errors=np.array([9]))
    assert readability.reserve_problem(ok, capacity, 0.25) is None          # floor(0.75 * 13) = 9
    over = replace(readable, block_errors=np.array([10]))
    reason = readability.reserve_problem(over, capacity, 0.25)
    assert reason is not None and "25%" in reason and "[10]" in reason
    assert readability.reserve_problem(over, capacity, 0.0) is None
    two = replace(readable, block_errors=np.array([6, 7]))
    assert readability.reserve_problem(two, np.array([8, 8]), 0.25) is not None
    assert readability.reserve_problem(two, np.array([8, 10]), 0.25) is None
