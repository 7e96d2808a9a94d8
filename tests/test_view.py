"""The tilted phone of the simulator (``simulate.view``): what a phone leaning off the normal
sees of the shaded height field, and the judge's tilt window built on it."""
from __future__ import annotations

import numpy as np
import pytest

from shadowqr.datatypes import ShadeConfig
from shadowqr.simulate import shade
from shadowqr.simulate.view import PhoneView, phone_view

S = 6           # samples a module
DX = 0.2        # mm a sample: 1.2 mm modules
N = 12          # modules a side
LAMP = np.array([np.cos(np.radians(20)), 0.0, np.sin(np.radians(20))])  # from +u, 20° high


def _shader():
    return shade.Shader(DX, S, ShadeConfig())


def _picture(carved, tilt, toward, original=None):
    shader = _shader()
    original = np.zeros_like(carved) if original is None else original
    lit = shader.images(original, carved, LAMP)
    return lit.Qad, phone_view(shader, carved, lit, LAMP, PhoneView(tilt, toward, 200.0))


@pytest.mark.parametrize("toward", [(1, 0), (-1, 0), (0, 1), (0, -1)])
@pytest.mark.parametrize("tilt", [0.0, 15.0])
def test_a_flat_surface_looks_the_same_from_any_tilt(tilt, toward):
    flat = np.zeros((N * S, N * S))
    square, seen = _picture(flat, tilt, toward)
    assert np.array_equal(square, seen)


def _pit():
    h = np.zeros((N * S, N * S))
    h[:, 5 * S:6 * S] = -1.0        # one column of modules 1 mm deep: in shadow at 20°
    return h


def _dark(row):
    return int(np.count_nonzero(row < 0.6))


def test_toward_the_lamp_the_lit_wall_covers_part_of_a_pit():
    square, seen = _picture(_pit(), 15.0, (1, 0))
    row = N * S // 2
    assert _dark(square[row]) == S
    # The pit's wall facing the lamp (and the phone) is lit above its shadow line, and it
    # hides what is behind it: fewer dark samples, a bright one where the pit began.
    assert _dark(seen[row]) < S
    assert seen[row, 5 * S] > 0.9


def test_away_from_the_lamp_the_shadowed_wall_widens_a_pit():
    square, seen = _picture(_pit(), 15.0, (-1, 0))
    row = N * S // 2
    # Seen from the far side, the wall in shadow shows beside the pit's floor.
    assert _dark(seen[row]) >= S
    assert seen[row].min() < square[row].min()


def test_sideways_a_pit_along_the_tilt_does_not_change():
    square, seen = _picture(_pit(), 15.0, (0, 1))
    middle = slice(2 * S, (N - 2) * S)          # away from the grid's ends along v
    # (The perspective across the tilt shows a sliver of the pit's walls: a thousandth.)
    assert np.allclose(square[middle], seen[middle], atol=0.01)


def test_relief_moves_by_its_height_times_the_tilts_tangent():
    h = np.zeros((N * S, N * S))
    h[:, 6 * S:7 * S] = -0.5          # a shallow dark groove, half a millimetre deep
    square, seen = _picture(h, 20.0, (0, 1))   # across the lamp: the groove's walls stay dark
    cols = np.arange(N * S)
    row = N * S // 2

    def centre(values):
        weight = 1.0 - values
        return float((weight * cols).sum() / weight.sum())

    # The least-squares plane of this field sits a little below 0: the groove is 0.5 mm less
    # that offset below the plane the decoder rectifies on.
    offset = h.mean()
    assert square[row].min() < 0.6
    shift_mm = (centre(seen[:, 6 * S + S // 2]) - centre(square[:, 6 * S + S // 2])) * DX
    assert shift_mm == pytest.approx(0.0, abs=DX)          # along u nothing moves ...
    seen_u = _picture(h, 20.0, (1, 0))[1][row]
    moved_mm = (centre(seen_u) - centre(square[row])) * DX
    # ... along u a pit moves toward the phone by depth x tan(tilt) (perspective adds ~1 %).
    assert moved_mm == pytest.approx((0.5 + offset) * np.tan(np.radians(20.0)), abs=0.6 * DX)


@pytest.mark.parametrize("edge, expected", [(-1.0, 0.0), (2.5, 2.5), (7.4, 5.0), (20.0, 20.0),
                                            (99.0, 20.0)])
def test_largest_finds_the_last_level_that_holds(edge, expected):
    from shadowqr.carving.judge import largest

    levels = np.arange(1, 9) * 2.5
    calls = []

    def holds(level):
        calls.append(level)
        return level <= edge

    assert largest(levels, holds) == expected
    assert len(calls) <= 4          # bisection: log2(8) + 1 checks, not one a level
