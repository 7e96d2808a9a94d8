"""Reed-Solomon coder over GF(256), ISO/IEC 18004:2015 7.5.2."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from shadowqr.code import rs


def test_annex_example_1m():
    # ISO/IEC 18004:2015 Annex I: "01234567" as version 1-M, 16 data and 10 EC codewords.
    data = bytes.fromhex("10200c566180ec11ec11ec11ec11ec11")
    full = rs.encode(np.frombuffer(data, dtype=np.uint8), 10)
    assert full[:16].tobytes() == data
    assert full[16:].tobytes() == bytes.fromhex("a524d4c1ed36c7872c55")


def test_generator_roots():
    # g(x) has alpha^0 .. alpha^(ec-1) as roots: every encoded block has zero syndromes, and
    # the generator itself (as a codeword of length ec+1) evaluates to zero at those roots.
    for n_ec in (7, 10, 13, 17, 22, 30):
        g = np.array(rs.generator_polynomial(n_ec), dtype=np.uint8)
        assert g[0] == 1 and g.size == n_ec + 1
        assert not rs.syndromes(g, n_ec).any()
        assert rs.syndromes(g, n_ec + 1)[n_ec] != 0


def test_no_errors_and_zero_ec():
    data = np.arange(20, dtype=np.uint8)
    out, n = rs.decode(rs.encode(data, 8), 8)
    assert n == 0 and np.array_equal(out, data)
    out, n = rs.decode(data, 0)
    assert n == 0 and np.array_equal(out, data)


def test_all_zero_block_with_errors():
    received = np.zeros(26, dtype=np.uint8)
    received[[0, 13, 25]] = [1, 200, 77]
    out, n = rs.decode(received, 10)
    assert n == 3 and not out.any()


def test_bad_block_length():
    with pytest.raises(ValueError):
        rs.decode(np.zeros(5, dtype=np.uint8), 6)


@st.composite
def _corrupted(draw, max_errors_of):
    k = draw(st.integers(1, 120))
    n_ec = draw(st.integers(2, 30))
    data = np.array(draw(st.lists(st.integers(0, 255), min_size=k, max_size=k)), dtype=np.uint8)
    n_err = draw(st.integers(*max_errors_of(n_ec)))
    pos = draw(st.lists(st.integers(0, k + n_ec - 1), min_size=n_err, max_size=n_err,
                        unique=True))
    mags = draw(st.lists(st.integers(1, 255), min_size=n_err, max_size=n_err))
    return data, n_ec, pos, mags


@settings(max_examples=150, deadline=None)
@given(_corrupted(lambda n_ec: (0, n_ec // 2)))
def test_corrects_up_to_capacity(case):
    data, n_ec, pos, mags = case
    codeword = rs.encode(data, n_ec)
    assert not rs.syndromes(codeword, n_ec).any()
    received = codeword.copy()
    received[pos] ^= np.array(mags, dtype=np.uint8)
    out, n = rs.decode(received, n_ec)
    assert out is not None
    assert np.array_equal(out, data)
    assert n == len(pos)


@settings(max_examples=100, deadline=None)
@given(_corrupted(lambda n_ec: (n_ec // 2 + 1, n_ec)))
def test_beyond_capacity_never_returns_the_original(case):
    # A bounded-distance decoder only outputs codewords within floor(ec/2) of what it got;
    # the sent codeword is farther away, so the result is a failure or a miscorrection.
    data, n_ec, pos, mags = case
    received = rs.encode(data, n_ec)
    received[pos] ^= np.array(mags, dtype=np.uint8)
    out, n = rs.decode(received, n_ec)
    if out is None:
        assert n == 0
    else:
        assert not np.array_equal(out, data)
        assert n <= n_ec // 2
