"""QR stage: segno's symbol, the module map, reading codewords back, Reed-Solomon checks.

The expected codeword streams are built here from the standard (ISO/IEC 18004:2015 7.4.5 byte
mode, 7.4.9 terminator, 7.4.10 padding, 7.5.2 error correction, 7.6 interleaving),
independently of segno and of ``shadowqr.code.qr``'s own interleaving.

segno (1.6.6) departs from 7.4.10 in one way: when the bit stream after the terminator already
ends on a codeword boundary it still appends eight 0 bits, i.e. one 0x00 codeword before the
pad codewords (``write_padding_bits`` adds ``8 - length % 8`` bits). The symbol stays valid
(decoders stop at the terminator); the tests accept either stream, each checked exactly.
"""
from __future__ import annotations

import itertools

import numpy as np
import pytest
import segno
import zxingcpp

from shadowqr.code import qr, rs
from shadowqr.errors import OptionError, PayloadError, UserError

ECCS = ("L", "M", "Q", "H")
PLACEMENT_VERSIONS = (1, 2, 3, 4, 6, 7, 10, 15, 25, 40)
ALPHABET = "abcdefghijklmnopqrstuvwxyz0123456789 .-"

# ISO/IEC 18004:2015 Table 1: total codewords and remainder bits per version.
TABLE_1 = {1: (26, 0), 2: (44, 7), 3: (70, 7), 4: (100, 7), 5: (134, 7), 6: (172, 7),
           7: (196, 0), 10: (346, 0), 14: (581, 3), 15: (655, 3), 21: (1156, 4),
           25: (1588, 4), 28: (1921, 3), 35: (2876, 0), 40: (3706, 0)}


def _text(length: int, seed: int = 0) -> str:
    """Lowercase text, so segno uses byte mode (7.4.5)."""
    rng = np.random.default_rng(seed)
    chars = rng.choice(list(ALPHABET), size=length)
    chars[0] = "x"
    return "".join(chars)


def _byte_mode_data(payload: str, version: int, n_data: int, segno_zero: bool) -> list[int]:
    """Data codewords of a single byte-mode segment (7.4.5, 7.4.9, 7.4.10); ``segno_zero``
    adds segno's extra 0x00 codeword when the stream already ends on a codeword boundary."""
    raw = payload.encode("iso-8859-1")
    bits = "0100" + format(len(raw), "08b" if version <= 9 else "016b")
    bits += "".join(format(b, "08b") for b in raw)
    capacity = 8 * n_data
    bits += "0" * min(4, capacity - len(bits))
    bits += "0" * (-len(bits) % 8)
    if segno_zero and len(bits) < capacity:
        bits += "0" * 8
    words = [int(bits[i:i + 8], 2) for i in range(0, len(bits), 8)]
    words += [(0xEC, 0x11)[i % 2] for i in range(n_data - len(words))]
    assert len(words) == n_data
    return words


def _final_message(payload: str, grid, segno_zero: bool) -> tuple[list[list[int]], list[int]]:
    """Per-block data codewords and the final interleaved codeword sequence (7.5, 7.6)."""
    data = _byte_mode_data(payload, grid.version, int(grid.block_data_codewords.sum()),
                           segno_zero)
    blocks, ecs, start = [], [], 0
    for k, e in zip(grid.block_data_codewords, grid.block_ec_codewords):
        block = data[start:start + int(k)]
        start += int(k)
        blocks.append(block)
        ecs.append(list(rs.encode(np.array(block, dtype=np.uint8), int(e))[int(k):]))
    sequence = [w for col in itertools.zip_longest(*blocks) for w in col if w is not None]
    sequence += [w for col in zip(*ecs) for w in col]
    return blocks, sequence


def _mask_formula(mask: int, i: int, j: int) -> bool:
    """ISO/IEC 18004:2015 7.8.2 Table 10, evaluated module by module."""
    return [
        (i + j) % 2 == 0,
        i % 2 == 0,
        j % 3 == 0,
        (i + j) % 3 == 0,
        (i // 2 + j // 3) % 2 == 0,
        (i * j) % 2 + (i * j) % 3 == 0,
        ((i * j) % 2 + (i * j) % 3) % 2 == 0,
        ((i + j) % 2 + (i * j) % 3) % 2 == 0,
    ][mask]


def _segno_matrix(payload, version, ecc, mask):
    code = segno.make_qr(payload, version=version, error=ecc, mask=mask, boost_error=False)
    return np.array([list(row) for row in code.matrix], dtype=bool)


PLACEMENT_CASES = [(v, e, (v + 3 * i) % 8) for v in PLACEMENT_VERSIONS for i, e in enumerate(ECCS)]


@pytest.mark.parametrize("version,ecc,mask", PLACEMENT_CASES)
def test_replacing_codewords_reproduces_segno(version, ecc, mask):
    length = min(qr.byte_capacity(version, ecc), 30 + 7 * version)
    if version == 3:
        length = qr.byte_capacity(version, ecc)  # data fills the symbol: no pad codewords
    payload = _text(length, seed=version)
    grid = qr.encode(payload, version=version, ecc=ecc, mask=mask)
    assert (grid.version, grid.ecc, grid.mask, grid.payload) == (version, ecc, mask, payload)
    assert np.array_equal(grid.dark, _segno_matrix(payload, version, ecc, mask))
    matches = []
    for segno_zero in (False, True):
        _, sequence = _final_message(payload, grid, segno_zero)
        n = grid.size
        rebuilt = np.zeros((n, n), dtype=bool)
        for i in range(n):
            for j in range(n):
                if grid.function[i, j]:
                    rebuilt[i, j] = grid.dark[i, j]
                    continue
                cw, bit = int(grid.codeword_index[i, j]), int(grid.bit_index[i, j])
                value = bool(sequence[cw] >> bit & 1) if cw >= 0 else False  # remainder: 0
                rebuilt[i, j] = value ^ _mask_formula(mask, i, j)
        matches.append(np.array_equal(rebuilt, grid.dark))
        if matches[-1]:
            break
    assert matches[-1]


@pytest.mark.parametrize("version,ecc", [(1, "M"), (5, "Q"), (7, "H"), (15, "L"), (40, "H")])
def test_map_is_a_bijection_onto_the_codeword_bits(version, ecc):
    grid = qr.encode("map check", version=version, ecc=ecc, mask=0)
    total = int(grid.block_data_codewords.sum() + grid.block_ec_codewords.sum())
    data = grid.codeword_index >= 0
    pairs = grid.codeword_index[data].astype(np.int64) * 8 + grid.bit_index[data]
    assert np.array_equal(np.sort(pairs), np.arange(8 * total))
    assert np.array_equal(data, grid.bit_index >= 0)
    assert np.array_equal(data, grid.block_index >= 0)
    assert not (data & grid.function).any()
    remainder = ~grid.function & ~data
    assert remainder.sum() == TABLE_1.get(version, (0, remainder.sum()))[1]
    # Every codeword lies in a single block, and each block holds k + ec codewords.
    per_block = np.bincount(grid.block_index[data], minlength=grid.block_ec_codewords.size)
    assert np.array_equal(per_block, 8 * (grid.block_data_codewords + grid.block_ec_codewords))


@pytest.mark.parametrize("version,ecc", [(1, "H"), (3, "Q"), (5, "Q"), (13, "M"), (25, "L")])
def test_read_back_matches_encoded_bitstream(version, ecc):
    payload = _text(min(qr.byte_capacity(version, ecc), 60), seed=1)
    grid = qr.encode(payload, version=version, ecc=ecc)
    read = qr.block_codewords(grid)
    candidates = [_final_message(payload, grid, segno_zero)[0] for segno_zero in (False, True)]
    blocks = next(c for c in candidates if [list(r[:len(b)]) for r, b in zip(read, c)] == c)
    assert len(read) == len(blocks)
    for got, want, k, e in zip(read, blocks, grid.block_data_codewords, grid.block_ec_codewords):
        assert got.dtype == np.uint8 and got.size == k + e
        assert list(got[:k]) == want
        assert list(got[k:]) == list(rs.encode(np.array(want, dtype=np.uint8), int(e))[k:])
        decoded, n_err = rs.decode(got, int(e))
        assert n_err == 0 and list(decoded) == want
    ok, errors = qr.rs_check(grid, grid.dark)
    assert ok
    assert errors.dtype == np.int32 and not errors.any()


def test_unmask_only_touches_the_encoding_region():
    grid = qr.encode("unmask", version=2, ecc="M", mask=5)
    bits = qr.unmask(grid, grid.dark)
    assert np.array_equal(bits[grid.function], grid.dark[grid.function])
    assert np.array_equal(qr.unmask(grid, bits), grid.dark)
    with pytest.raises(ValueError):
        qr.unmask(grid, np.zeros((21, 21), dtype=bool))


def _flip_codewords(grid, block: int, k: int, rng, bits_per_codeword: int = 1) -> np.ndarray:
    """Copy of ``grid.dark`` with ``bits_per_codeword`` modules flipped in each of ``k``
    distinct codewords of ``block``."""
    sampled = grid.dark.copy()
    in_block = grid.block_index == block
    codewords = np.unique(grid.codeword_index[in_block])
    for cw in rng.choice(codewords, size=k, replace=False):
        modules = np.argwhere(grid.codeword_index == cw)
        for r, c in modules[rng.choice(len(modules), size=bits_per_codeword, replace=False)]:
            sampled[r, c] ^= True
    return sampled


@pytest.mark.parametrize("version,ecc,block", [(1, "L", 0), (5, "Q", 3), (10, "H", 6),
                                               (22, "H", 17), (40, "M", 48)])
def test_flipped_codewords_are_counted_and_corrected_up_to_capacity(version, ecc, block):
    grid = qr.encode("flip test", version=version, ecc=ecc, mask=2)
    capacity = int(grid.block_capacity[block])
    rng = np.random.default_rng(version)
    for k in sorted({0, 1, capacity // 2, capacity, capacity + 1, capacity + 3}):
        sampled = _flip_codewords(grid, block, k, rng, bits_per_codeword=1 + k % 3)
        ok, errors = qr.rs_check(grid, sampled)
        expected = np.zeros_like(errors)
        expected[block] = k
        assert np.array_equal(errors, expected)
        assert ok == (k <= capacity)
        received = qr.read_codewords(grid, sampled)[block]
        decoded, n_err = rs.decode(received, int(grid.block_ec_codewords[block]))
        if k <= capacity:
            intended = qr.block_codewords(grid)[block]
            assert n_err == k
            assert np.array_equal(decoded, intended[:grid.block_data_codewords[block]])


def test_function_and_remainder_flips_do_not_count():
    grid = qr.encode("function flips", version=3, ecc="M", mask=1)
    sampled = grid.dark ^ (grid.function | (grid.codeword_index < 0))
    ok, errors = qr.rs_check(grid, sampled)
    assert ok and not errors.any()


def test_function_module_counts_match_table_1():
    for version, (codewords, remainder) in TABLE_1.items():
        n = 17 + 4 * version
        function = qr.function_mask(version)
        assert function.shape == (n, n) and function.dtype == bool
        assert n * n - function.sum() == 8 * codewords + remainder
        for ecc in ECCS:
            data, ec = qr.ec_blocks(version, ecc)
            assert (data + ec).sum() == codewords
    assert qr.function_mask(1).sum() == 441 - 208
    assert qr.function_mask(2).sum() == 625 - 359


def test_function_mask_matches_segno_module_types():
    # segno's verbose iterator labels each module; it also labels (8, n-9), left of the
    # top-right format information, as format information although segno's encoder places
    # data there (7.9.1 reserves only row 8, columns n-8..n-1), so that module is excluded.
    from segno import consts

    for version in (1, 2, 6, 7, 8, 20, 32, 40):
        code = segno.make_qr("types", version=version, error="L", mask=0, boost_error=False)
        types = np.array(list(code.matrix_iter(border=0, verbose=True)))
        segno_function = ~np.isin(types, [consts.TYPE_DATA_LIGHT, consts.TYPE_DATA_DARK])
        n = 17 + 4 * version
        diff = np.argwhere(segno_function != qr.function_mask(version))
        assert [tuple(d) for d in diff] == [(8, n - 9)]


def test_block_structure_matches_table_9():
    cases = {
        (1, "M"): ([16], 10),
        (3, "Q"): ([17, 17], 18),
        (5, "Q"): ([15, 15, 16, 16], 18),
        (7, "H"): ([13, 13, 13, 13, 14], 26),
        (10, "L"): ([68, 68, 69, 69], 18),
        (22, "H"): ([13] * 34, 24),
        (40, "H"): ([15] * 20 + [16] * 61, 30),
    }
    for (version, ecc), (data, ec) in cases.items():
        grid = qr.encode("t", version=version, ecc=ecc, mask=0)
        assert grid.block_data_codewords.dtype == np.int32
        assert list(grid.block_data_codewords) == data
        assert list(grid.block_ec_codewords) == [ec] * len(data)
        assert list(grid.block_capacity) == [ec // 2] * len(data)


def test_block_table_matches_segno_internals():
    consts = pytest.importorskip("segno.consts")
    if not hasattr(consts, "ECC"):
        pytest.skip("segno.consts.ECC not available")
    for version in range(1, 41):
        for ecc in ECCS:
            data, ec = qr.ec_blocks(version, ecc)
            groups = consts.ECC[version][consts.ERROR_MAPPING[ecc]]
            want = [g.num_data for g in groups for _ in range(g.num_blocks)]
            assert list(data) == want
            assert list(ec) == [g.num_total - g.num_data for g in groups for _ in
                                range(g.num_blocks)]


def test_interleave_order_example():
    # 7.6: data codewords column by column across blocks (short blocks first), then EC.
    block, position = qr.interleave_order([2, 3], [2, 2])
    assert list(block) == [0, 1, 0, 1, 1, 0, 1, 0, 1]
    assert list(position) == [0, 0, 1, 1, 2, 2, 3, 3, 4]


@pytest.mark.parametrize("version,ecc,length", [(1, "L", 10), (2, "M", 26), (7, "Q", 80),
                                                (15, "H", 200), (40, "L", 1500)])
def test_zxing_round_trip(version, ecc, length):
    payload = _text(length, seed=length)
    grid = qr.encode(payload, version=version, ecc=ecc)
    image = np.where(grid.padded_dark(), 0, 255).astype(np.uint8)
    image = np.kron(image, np.ones((8, 8), dtype=np.uint8))
    assert image.shape == (8 * grid.total_modules,) * 2
    result = zxingcpp.read_barcode(image)
    assert result is not None and result.text == payload


def test_automatic_version_and_mask():
    grid = qr.encode("https://example.com/shadowqr", ecc="Q")
    code = segno.make_qr("https://example.com/shadowqr", error="Q", boost_error=False)
    assert grid.version == code.version and grid.mask == code.mask and grid.ecc == "Q"
    assert grid.quiet_zone == 4 and grid.total_modules == grid.size + 8
    assert grid.codeword_index.dtype == np.int32 and grid.bit_index.dtype == np.int8
    assert grid.block_index.dtype == np.int32 and grid.dark.dtype == bool


def test_boost_error_reports_the_level_used():
    grid = qr.encode("hi", version=5, ecc="l", boost_error=True)
    assert grid.ecc == "H"
    assert qr.encode("hi", version=5, ecc="l").ecc == "L"


def test_payload_too_long_for_version():
    with pytest.raises(PayloadError, match=r"version 2 at ECC M, which holds 26 bytes") as err:
        qr.encode("x" * 120, version=2, ecc="M")
    assert "\n" not in str(err.value) and "--version 7" in str(err.value)
    assert isinstance(err.value, UserError)
    qr.encode("x" * 26, version=2, ecc="M")
    with pytest.raises(PayloadError):
        qr.encode("x" * 27, version=2, ecc="M")


def test_payload_too_long_for_any_version():
    with pytest.raises(PayloadError, match="any QR version") as err:
        qr.encode("x" * 3000, ecc="L")
    assert "2953 / 2331 / 1663 / 1273 bytes" in str(err.value)
    assert "--ecc" not in str(err.value) and "shorter text" in str(err.value)
    # Too long at M but not at L: only the level that holds it is suggested.
    with pytest.raises(PayloadError, match="it fits with --ecc L ") as err:
        qr.encode("x" * 2500, ecc="M")
    assert "--ecc Q" not in str(err.value)
    # Digits are counted as digits (numeric mode holds 7089 at version 40-L).
    with pytest.raises(PayloadError, match="7089 / 5596 / 3993 / 3057 digits"):
        qr.encode("1" * 7100, ecc="L")
    with pytest.raises(PayloadError, match="empty"):
        qr.encode("")


@pytest.mark.parametrize("version", [1, 9, 10, 26, 27, 40])
@pytest.mark.parametrize("ecc", ["L", "M", "Q", "H"])
@pytest.mark.parametrize("unit, make", [("digits", lambda n: "7" * n),
                                        ("characters", lambda n: "A" * n),
                                        ("bytes", lambda n: "a" * n)])
def test_capacity_is_what_segno_fits(version, ecc, unit, make):
    """The capacity quoted in messages is exact: segno fits that many, not one more."""
    import segno

    n = qr.capacity(version, ecc, unit)
    assert segno.make_qr(make(n), version=version, error=ecc, boost_error=False)
    with pytest.raises(segno.DataOverflowError):
        segno.make_qr(make(n + 1), version=version, error=ecc, boost_error=False)


@pytest.mark.parametrize("kwargs", [{"version": 0}, {"version": 41}, {"version": 2.0},
                                    {"version": True}, {"ecc": "X"}, {"ecc": ""},
                                    {"mask": -1}, {"mask": 8}])
def test_bad_options(kwargs):
    with pytest.raises(OptionError):
        qr.encode("hello", **kwargs)
