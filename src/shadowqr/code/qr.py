"""The QR stage: encode a payload with segno and map every module to what it carries.

``encode`` returns a :class:`~shadowqr.datatypes.ModuleGrid`: segno's module matrix plus, for each
module, whether it belongs to a function pattern and, for data modules, which codeword, bit
and Reed-Solomon block it carries. The readability check reads codewords back from a sampled
(binarised) module matrix through this map and runs the Reed-Solomon decoder on each block.

Clause numbers refer to ISO/IEC 18004:2015.
"""
from __future__ import annotations

import numpy as np
import segno

from . import rs
from ..errors import OptionError, PayloadError
from ..datatypes import ModuleGrid

ECC_LEVELS = ("L", "M", "Q", "H")

# Table 9 -- Error correction characteristics for QR Code (7.5.1): per version, for L, M, Q, H,
# (error-correction codewords per block, blocks of group 1, data codewords per group-1 block,
#  blocks of group 2, data codewords per group-2 block). Group-2 blocks carry one data codeword
# more than group-1 blocks and follow them in block order.
_EC_BLOCKS = {
    1: ((7, 1, 19, 0, 0), (10, 1, 16, 0, 0), (13, 1, 13, 0, 0), (17, 1, 9, 0, 0)),
    2: ((10, 1, 34, 0, 0), (16, 1, 28, 0, 0), (22, 1, 22, 0, 0), (28, 1, 16, 0, 0)),
    3: ((15, 1, 55, 0, 0), (26, 1, 44, 0, 0), (18, 2, 17, 0, 0), (22, 2, 13, 0, 0)),
    4: ((20, 1, 80, 0, 0), (18, 2, 32, 0, 0), (26, 2, 24, 0, 0), (16, 4, 9, 0, 0)),
    5: ((26, 1, 108, 0, 0), (24, 2, 43, 0, 0), (18, 2, 15, 2, 16), (22, 2, 11, 2, 12)),
    6: ((18, 2, 68, 0, 0), (16, 4, 27, 0, 0), (24, 4, 19, 0, 0), (28, 4, 15, 0, 0)),
    7: ((20, 2, 78, 0, 0), (18, 4, 31, 0, 0), (18, 2, 14, 4, 15), (26, 4, 13, 1, 14)),
    8: ((24, 2, 97, 0, 0), (22, 2, 38, 2, 39), (22, 4, 18, 2, 19), (26, 4, 14, 2, 15)),
    9: ((30, 2, 116, 0, 0), (22, 3, 36, 2, 37), (20, 4, 16, 4, 17), (24, 4, 12, 4, 13)),
    10: ((18, 2, 68, 2, 69), (26, 4, 43, 1, 44), (24, 6, 19, 2, 20), (28, 6, 15, 2, 16)),
    11: ((20, 4, 81, 0, 0), (30, 1, 50, 4, 51), (28, 4, 22, 4, 23), (24, 3, 12, 8, 13)),
    12: ((24, 2, 92, 2, 93), (22, 6, 36, 2, 37), (26, 4, 20, 6, 21), (28, 7, 14, 4, 15)),
    13: ((26, 4, 107, 0, 0), (22, 8, 37, 1, 38), (24, 8, 20, 4, 21), (22, 12, 11, 4, 12)),
    14: ((30, 3, 115, 1, 116), (24, 4, 40, 5, 41), (20, 11, 16, 5, 17), (24, 11, 12, 5, 13)),
    15: ((22, 5, 87, 1, 88), (24, 5, 41, 5, 42), (30, 5, 24, 7, 25), (24, 11, 12, 7, 13)),
    16: ((24, 5, 98, 1, 99), (28, 7, 45, 3, 46), (24, 15, 19, 2, 20), (30, 3, 15, 13, 16)),
    17: ((28, 1, 107, 5, 108), (28, 10, 46, 1, 47), (28, 1, 22, 15, 23), (28, 2, 14, 17, 15)),
    18: ((30, 5, 120, 1, 121), (26, 9, 43, 4, 44), (28, 17, 22, 1, 23), (28, 2, 14, 19, 15)),
    19: ((28, 3, 113, 4, 114), (26, 3, 44, 11, 45), (26, 17, 21, 4, 22), (26, 9, 13, 16, 14)),
    20: ((28, 3, 107, 5, 108), (26, 3, 41, 13, 42), (30, 15, 24, 5, 25), (28, 15, 15, 10, 16)),
    21: ((28, 4, 116, 4, 117), (26, 17, 42, 0, 0), (28, 17, 22, 6, 23), (30, 19, 16, 6, 17)),
    22: ((28, 2, 111, 7, 112), (28, 17, 46, 0, 0), (30, 7, 24, 16, 25), (24, 34, 13, 0, 0)),
    23: ((30, 4, 121, 5, 122), (28, 4, 47, 14, 48), (30, 11, 24, 14, 25), (30, 16, 15, 14, 16)),
    24: ((30, 6, 117, 4, 118), (28, 6, 45, 14, 46), (30, 11, 24, 16, 25), (30, 30, 16, 2, 17)),
    25: ((26, 8, 106, 4, 107), (28, 8, 47, 13, 48), (30, 7, 24, 22, 25), (30, 22, 15, 13, 16)),
    26: ((28, 10, 114, 2, 115), (28, 19, 46, 4, 47), (28, 28, 22, 6, 23), (30, 33, 16, 4, 17)),
    27: ((30, 8, 122, 4, 123), (28, 22, 45, 3, 46), (30, 8, 23, 26, 24), (30, 12, 15, 28, 16)),
    28: ((30, 3, 117, 10, 118), (28, 3, 45, 23, 46), (30, 4, 24, 31, 25), (30, 11, 15, 31, 16)),
    29: ((30, 7, 116, 7, 117), (28, 21, 45, 7, 46), (30, 1, 23, 37, 24), (30, 19, 15, 26, 16)),
    30: ((30, 5, 115, 10, 116), (28, 19, 47, 10, 48), (30, 15, 24, 25, 25), (30, 23, 15, 25, 16)),
    31: ((30, 13, 115, 3, 116), (28, 2, 46, 29, 47), (30, 42, 24, 1, 25), (30, 23, 15, 28, 16)),
    32: ((30, 17, 115, 0, 0), (28, 10, 46, 23, 47), (30, 10, 24, 35, 25), (30, 19, 15, 35, 16)),
    33: ((30, 17, 115, 1, 116), (28, 14, 46, 21, 47), (30, 29, 24, 19, 25), (30, 11, 15, 46, 16)),
    34: ((30, 13, 115, 6, 116), (28, 14, 46, 23, 47), (30, 44, 24, 7, 25), (30, 59, 16, 1, 17)),
    35: ((30, 12, 121, 7, 122), (28, 12, 47, 26, 48), (30, 39, 24, 14, 25), (30, 22, 15, 41, 16)),
    36: ((30, 6, 121, 14, 122), (28, 6, 47, 34, 48), (30, 46, 24, 10, 25), (30, 2, 15, 64, 16)),
    37: ((30, 17, 122, 4, 123), (28, 29, 46, 14, 47), (30, 49, 24, 10, 25), (30, 24, 15, 46, 16)),
    38: ((30, 4, 122, 18, 123), (28, 13, 46, 32, 47), (30, 48, 24, 14, 25), (30, 42, 15, 32, 16)),
    39: ((30, 20, 117, 4, 118), (28, 40, 47, 7, 48), (30, 43, 24, 22, 25), (30, 10, 15, 67, 16)),
    40: ((30, 19, 118, 6, 119), (28, 18, 47, 31, 48), (30, 34, 24, 34, 25), (30, 20, 15, 61, 16)),
}

# Annex E, Table E.1 -- row/column coordinates of the alignment pattern centres (6.3.6),
# versions 2..40 (version 1 has none).
_ALIGNMENT_POSITIONS = (
    (), (6, 18), (6, 22), (6, 26), (6, 30), (6, 34), (6, 22, 38), (6, 24, 42), (6, 26, 46),
    (6, 28, 50), (6, 30, 54), (6, 32, 58), (6, 34, 62), (6, 26, 46, 66), (6, 26, 48, 70),
    (6, 26, 50, 74), (6, 30, 54, 78), (6, 30, 56, 82), (6, 30, 58, 86), (6, 34, 62, 90),
    (6, 28, 50, 72, 94), (6, 26, 50, 74, 98), (6, 30, 54, 78, 102), (6, 28, 54, 80, 106),
    (6, 32, 58, 84, 110), (6, 30, 58, 86, 114), (6, 34, 62, 90, 118), (6, 26, 50, 74, 98, 122),
    (6, 30, 54, 78, 102, 126), (6, 26, 52, 78, 104, 130), (6, 30, 56, 82, 108, 134),
    (6, 34, 60, 86, 112, 138), (6, 30, 58, 86, 114, 142), (6, 34, 62, 90, 118, 146),
    (6, 30, 54, 78, 102, 126, 150), (6, 24, 50, 76, 102, 128, 154), (6, 28, 54, 80, 106, 132, 158),
    (6, 32, 58, 84, 110, 136, 162), (6, 26, 54, 82, 110, 138, 166), (6, 30, 58, 86, 114, 142, 170),
)


def alignment_positions(version: int) -> tuple[int, ...]:
    """Table E.1's row/column coordinates of the alignment pattern centres of ``version``."""
    return _ALIGNMENT_POSITIONS[version - 1]


# -- tables -----------------------------------------------------------------------------------


def symbol_size(version: int) -> int:
    """Modules per side of a QR Code symbol of ``version`` (6.3, Table 1): ``17 + 4 * version``."""
    return 17 + 4 * version


def ec_blocks(version: int, ecc: str) -> tuple[np.ndarray, np.ndarray]:
    """Block structure of a symbol (7.5.1, Table 9).

    Parameters
    ----------
    version : int
        1..40.
    ecc : str
        'L', 'M', 'Q' or 'H'.

    Returns
    -------
    data_codewords : (b,) ndarray of int32
        Data codewords per block, in block order (group 1 then group 2).
    ec_codewords : (b,) ndarray of int32
        Error-correction codewords per block (the same for every block of a symbol).
    """
    ec, n1, k1, n2, k2 = _EC_BLOCKS[version][ECC_LEVELS.index(ecc)]
    data = np.array([k1] * n1 + [k2] * n2, dtype=np.int32)
    return data, np.full(n1 + n2, ec, dtype=np.int32)


def byte_capacity(version: int, ecc: str) -> int:
    """Bytes a single byte-mode segment can hold (7.4.5; character count indicator of 8 bits
    for versions 1-9, 16 bits otherwise, Table 3)."""
    data, _ = ec_blocks(version, ecc)
    count_bits = 8 if version <= 9 else 16
    return (8 * int(data.sum()) - 4 - count_bits) // 8


def function_mask(version: int) -> np.ndarray:
    """Function-pattern modules of a symbol (6.3.3-6.3.6, 7.9, 7.10; Figure 2): everything but
    the encoding region's data and remainder modules.

    Parameters
    ----------
    version : int
        1..40.

    Returns
    -------
    (n, n) ndarray of bool
        True on finder patterns, separators, timing patterns, alignment patterns, format
        information, version information and the dark module; ``n = 17 + 4 * version``.
    """
    n = symbol_size(version)
    f = np.zeros((n, n), dtype=bool)
    # 6.3.3 finder patterns (7 x 7) with their 6.3.4 separators (one light module wide): the
    # 8 x 8 corners top-left, top-right and bottom-left.
    _at_finder_corners(f, np.ones((8, 8), dtype=bool))
    # 6.3.5 timing patterns: row 6 and column 6 between the separators.
    f[6, :] = True
    f[:, 6] = True
    # 6.3.6 alignment patterns (5 x 5) centred on every pair of Table E.1 coordinates, except
    # the three that would overlap a finder pattern.
    pos = _ALIGNMENT_POSITIONS[version - 1]
    if pos:
        last = pos[-1]
        for r in pos:
            for c in pos:
                if (r, c) in ((6, 6), (6, last), (last, 6)):
                    continue
                f[r - 2:r + 3, c - 2:c + 3] = True
    # 7.9.1 format information (Figure 25): row 8 / column 8 next to the top-left separator,
    # row 8 below the top-right separator, column 8 right of the bottom-left separator.
    f[8, :9] = True
    f[:9, 8] = True
    f[8, n - 8:] = True
    f[n - 7:, 8] = True
    # 7.9.1 the dark module at (4 * version + 9, 8), always dark.
    f[n - 8, 8] = True
    # 7.10 version information (versions 7 and up): two 6 x 3 blocks next to the top-right and
    # bottom-left separators.
    if version >= 7:
        f[:6, n - 11:n - 8] = True
        f[n - 11:n - 8, :6] = True
    return f


def finder_scan_lines(version: int) -> np.ndarray:
    """(n, n) bool: the modules of the three finder patterns (6.3.3) where decoders measure
    their 1:1:3:1:1 runs: each finder's middle three rows and columns, the horizontal and
    vertical scan lines through its 3 x 3 centre (not the 2 x 2 blocks at its corners).
    Finder patterns carry no error correction.
    """
    n = symbol_size(version)
    one = np.zeros((7, 7), dtype=bool)
    one[2:5, :] = True
    one[:, 2:5] = True
    f = np.zeros((n, n), dtype=bool)
    _at_finder_corners(f, one)
    return f


def _at_finder_corners(f: np.ndarray, block: np.ndarray) -> None:
    """Set ``block`` (k, k; symmetric, as every finder-pattern mask is) in the top-left,
    top-right and bottom-left corners of ``f``, where the finder patterns sit (6.3.3)."""
    k = block.shape[0]
    f[:k, :k] |= block
    f[:k, -k:] |= block
    f[-k:, :k] |= block


def placement_order(function: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Module positions in codeword-placement order (7.7.3, Figures 13-15).

    Two-module-wide columns are scanned from the right edge, alternately upwards and
    downwards, right module before left module in each row, skipping function modules; the
    vertical timing pattern (column 6) is skipped entirely. Bit ``s`` of the final message bit
    stream (most significant bit of each codeword first) goes to ``(rows[s], cols[s])``.

    Parameters
    ----------
    function : (n, n) ndarray of bool
        Function-pattern mask.

    Returns
    -------
    rows, cols : (m,) ndarray of int64
        The ``m`` non-function modules in placement order.
    """
    n = function.shape[0]
    rows: list[int] = []
    cols: list[int] = []
    upward = True
    right = n - 1
    while right > 0:
        if right == 6:
            right -= 1
        sweep = range(n - 1, -1, -1) if upward else range(n)
        for r in sweep:
            for c in (right, right - 1):
                if not function[r, c]:
                    rows.append(r)
                    cols.append(c)
        upward = not upward
        right -= 2
    return np.array(rows, dtype=np.int64), np.array(cols, dtype=np.int64)


def interleave_order(data_codewords: np.ndarray,
                     ec_codewords: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where each codeword of the final message comes from (7.6, interleaving of blocks).

    The final sequence takes data codeword 0 of every block, then data codeword 1 of every
    block, ... (blocks that run out are skipped), then error-correction codeword 0 of every
    block, and so on.

    Parameters
    ----------
    data_codewords, ec_codewords : (b,) array-like of int
        Codewords per block.

    Returns
    -------
    block : (t,) ndarray of int32
        Block of the t-th codeword of the final sequence, ``t = sum(data + ec)``.
    position : (t,) ndarray of int32
        Its index inside that block's codeword array (data then error correction).
    """
    data = np.asarray(data_codewords, dtype=np.int64)
    ec = np.asarray(ec_codewords, dtype=np.int64)
    block: list[int] = []
    position: list[int] = []
    for i in range(int(data.max())):
        for b in np.nonzero(data > i)[0]:
            block.append(int(b))
            position.append(i)
    for i in range(int(ec.max())):
        for b in np.nonzero(ec > i)[0]:
            block.append(int(b))
            position.append(int(data[b]) + i)
    return np.array(block, dtype=np.int32), np.array(position, dtype=np.int32)


def mask_pattern(mask: int, n: int) -> np.ndarray:
    """Data mask pattern (7.8.2, Table 10): True where the mask inverts a module.

    Parameters
    ----------
    mask : int
        Mask pattern reference 0..7.
    n : int
        Modules per side.

    Returns
    -------
    (n, n) ndarray of bool
        The condition evaluated with ``i`` the row and ``j`` the column; only meaningful on
        the encoding region (function modules are never masked).
    """
    i, j = np.indices((n, n))
    conditions = (
        lambda: (i + j) % 2 == 0,
        lambda: i % 2 == 0,
        lambda: j % 3 == 0,
        lambda: (i + j) % 3 == 0,
        lambda: (i // 2 + j // 3) % 2 == 0,
        lambda: (i * j) % 2 + (i * j) % 3 == 0,
        lambda: ((i * j) % 2 + (i * j) % 3) % 2 == 0,
        lambda: ((i + j) % 2 + (i * j) % 3) % 2 == 0,
    )
    return conditions[mask]()


# -- encoding ---------------------------------------------------------------------------------


def _check_options(version: int | None, ecc: str, mask: int | None) -> str:
    if version is not None and (isinstance(version, bool) or not isinstance(version, int)
                                or not 1 <= version <= 40):
        raise OptionError(f"QR version must be an integer from 1 to 40, got {version!r}")
    if not isinstance(ecc, str) or ecc.upper() not in ECC_LEVELS:
        raise OptionError(f"error-correction level must be one of L, M, Q, H, got {ecc!r}")
    if mask is not None and (isinstance(mask, bool) or not isinstance(mask, int)
                             or not 0 <= mask <= 7):
        raise OptionError(f"QR mask must be an integer from 0 to 7, got {mask!r}")
    return ecc.upper()


#: ISO/IEC 18004 7.4.4 alphanumeric mode's 45 characters.
_ALPHANUMERIC = frozenset("0123456789ABCDEFGHIJKLMNOPQRSTUVWXYZ $%*+-./:")


def _payload_length(payload: str) -> tuple[int, str]:
    """(length, unit) of ``payload`` in the mode a QR code stores it in (7.4.3-7.4.5)."""
    if payload.isascii() and payload.isdigit():
        return len(payload), "digits"
    if set(payload) <= _ALPHANUMERIC:
        return len(payload), "characters"
    try:
        return len(payload.encode("iso-8859-1")), "bytes"
    except UnicodeEncodeError:
        return len(payload.encode("utf-8")), "bytes (UTF-8)"


def capacity(version: int, ecc: str, unit: str) -> int:
    """How many digits, alphanumeric characters or bytes one segment of a symbol holds
    (7.4.3-7.4.5 bit costs; Table 3 character count indicators)."""
    data, _ = ec_blocks(version, ecc)
    size = 0 if version <= 9 else 1 if version <= 26 else 2
    if unit == "digits":
        bits = 8 * int(data.sum()) - 4 - (10, 12, 14)[size]
        return 3 * (bits // 10) + (2 if bits % 10 >= 7 else 1 if bits % 10 >= 4 else 0)
    if unit == "characters":
        bits = 8 * int(data.sum()) - 4 - (9, 11, 13)[size]
        return 2 * (bits // 11) + (1 if bits % 11 >= 6 else 0)
    return (8 * int(data.sum()) - 4 - (8, 16, 16)[size]) // 8


def smallest_version(payload: str, ecc: str) -> int | None:
    """The smallest version holding ``payload`` at ``ecc`` (segno's encoding), None if none."""
    try:
        return int(segno.make_qr(payload, error=ecc, boost_error=False).version)
    except segno.DataOverflowError:
        return None


def _overflow_message(payload: str, version: int | None, ecc: str) -> str:
    length, unit = _payload_length(payload)
    size = f"the text ({length} {unit})"
    fits = {e: smallest_version(payload, e) for e in ECC_LEVELS}
    if version is None:
        held = " / ".join(str(capacity(40, e, unit)) for e in ECC_LEVELS)
        text = (f"{size} does not fit any QR version at ECC {ecc}: version 40 holds {held} "
                f"{unit} at ECC L / M / Q / H")
        lower = [e for e in ECC_LEVELS if fits[e] is not None]
    else:
        text = (f"{size} does not fit QR version {version} at ECC {ecc}, which holds "
                f"{capacity(version, ecc, unit)} {unit}")
        lower = [e for e in ECC_LEVELS if fits[e] is not None and fits[e] <= version]
    advice = []
    if version is not None and fits[ecc] is not None:
        advice.append(f"--version {fits[ecc]}")
    advice += [f"--ecc {e}" for e in lower if ECC_LEVELS.index(e) < ECC_LEVELS.index(ecc)]
    if not advice:
        return f"{text}; no QR code holds it at any level: use a shorter text"
    return f"{text}; it fits with {' or '.join(advice)} (or use a shorter text)"


def encode(payload: str, version: int | None = None, ecc: str = "M", mask: int | None = None,
           boost_error: bool = False) -> ModuleGrid:
    """Encode ``payload`` as a QR Code symbol and map its modules.

    Parameters
    ----------
    payload : str
        Text to encode (segno chooses the mode and encoding).
    version : int or None
        1..40; None picks the smallest version that fits.
    ecc : str
        Error-correction level 'L', 'M', 'Q' or 'H' (case-insensitive).
    mask : int or None
        Data mask pattern 0..7 (7.8.2); None lets segno evaluate the masks (7.8.3).
    boost_error : bool
        Let segno raise the error-correction level if the payload still fits the version; the
        level actually used is ``ModuleGrid.ecc``.

    Returns
    -------
    ModuleGrid
        ``dark`` is segno's matrix (mask, format and version information applied, no quiet
        zone); the other arrays describe every module, see :class:`~shadowqr.datatypes.ModuleGrid`.

    Raises
    ------
    OptionError
        ``version``, ``ecc`` or ``mask`` out of range.
    PayloadError
        Empty payload, or the payload does not fit.
    """
    ecc = _check_options(version, ecc, mask)
    if not payload:
        raise PayloadError("payload is empty; give a non-empty text to encode")
    try:
        qr = segno.make_qr(payload, version=version, error=ecc, mask=mask,
                           boost_error=boost_error)
    except segno.DataOverflowError:
        raise PayloadError(_overflow_message(payload, version, ecc)) from None
    version_used = int(qr.version)
    ecc_used = str(qr.error)
    dark = np.array([list(row) for row in qr.matrix], dtype=np.uint8).astype(bool)

    function = function_mask(version_used)
    n = symbol_size(version_used)
    block_data, block_ec = ec_blocks(version_used, ecc_used)
    total = int(block_data.sum() + block_ec.sum())
    rows, cols = placement_order(function)
    # 7.7.3: the final message is placed as one bit stream, most significant bit of each
    # codeword first; whatever is left over are the 0, 3, 4 or 7 remainder bits (7.6).
    if dark.shape != (n, n) or not 0 <= rows.size - 8 * total <= 7:
        raise RuntimeError(f"internal error: version {version_used} symbol has {rows.size} data "
                           f"modules for {total} codewords")
    s = np.arange(8 * total)
    codeword_index = np.full((n, n), -1, dtype=np.int32)
    bit_index = np.full((n, n), -1, dtype=np.int8)
    block_index = np.full((n, n), -1, dtype=np.int32)
    codeword_index[rows[:8 * total], cols[:8 * total]] = s // 8
    bit_index[rows[:8 * total], cols[:8 * total]] = 7 - s % 8
    seq_block, _ = interleave_order(block_data, block_ec)
    block_index[rows[:8 * total], cols[:8 * total]] = seq_block[s // 8]
    return ModuleGrid(
        dark=dark,
        function=function,
        codeword_index=codeword_index,
        bit_index=bit_index,
        block_index=block_index,
        block_ec_codewords=block_ec,
        block_data_codewords=block_data,
        version=version_used,
        ecc=ecc_used,
        mask=int(qr.mask),
        payload=payload,
    )


# -- reading back ---------------------------------------------------------------------------


def unmask(grid: ModuleGrid, sampled_dark: np.ndarray) -> np.ndarray:
    """Remove the data mask (7.8.2) from a sampled module matrix.

    Parameters
    ----------
    grid : ModuleGrid
        The intended symbol (gives the mask pattern and the function modules).
    sampled_dark : (n, n) array-like of bool
        A module matrix as read (True = dark), symbol only.

    Returns
    -------
    (n, n) ndarray of bool
        ``sampled_dark`` with every non-function module (data and remainder bits) XORed with
        the mask condition; function modules are returned as sampled.
    """
    sampled = np.asarray(sampled_dark, dtype=bool)
    if sampled.shape != grid.dark.shape:
        raise ValueError(f"sampled matrix has shape {sampled.shape}, expected {grid.dark.shape}")
    return sampled ^ (mask_pattern(grid.mask, grid.size) & ~grid.function)


def read_codewords(grid: ModuleGrid, sampled_dark: np.ndarray) -> list[np.ndarray]:
    """Read each Reed-Solomon block's codewords from a sampled module matrix.

    Parameters
    ----------
    grid : ModuleGrid
        The intended symbol (map from modules to codeword bits).
    sampled_dark : (n, n) array-like of bool
        A module matrix as read (True = dark = bit 1 before unmasking), symbol only.

    Returns
    -------
    list of (k_b + ec_b,) ndarray of uint8
        One array per block, in block order: its data codewords then its error-correction
        codewords (de-interleaved, 7.6).
    """
    bits = unmask(grid, sampled_dark)
    data = grid.codeword_index >= 0
    total = int(grid.block_data_codewords.sum() + grid.block_ec_codewords.sum())
    weights = bits[data].astype(np.int64) << grid.bit_index[data].astype(np.int64)
    sequence = np.bincount(grid.codeword_index[data], weights=weights, minlength=total)
    sequence = sequence.astype(np.uint8)
    seq_block, seq_pos = interleave_order(grid.block_data_codewords, grid.block_ec_codewords)
    blocks = [np.zeros(int(k + e), dtype=np.uint8)
              for k, e in zip(grid.block_data_codewords, grid.block_ec_codewords)]
    for t, (b, p) in enumerate(zip(seq_block, seq_pos)):
        blocks[b][p] = sequence[t]
    return blocks


def block_codewords(grid: ModuleGrid) -> list[np.ndarray]:
    """The intended codewords of every block, read from ``grid.dark``.

    Returns
    -------
    list of (k_b + ec_b,) ndarray of uint8
        As :func:`read_codewords` on the intended matrix.
    """
    return read_codewords(grid, grid.dark)


def rs_check(grid: ModuleGrid, sampled_dark: np.ndarray) -> tuple[bool, np.ndarray]:
    """Reed-Solomon decode every block of a sampled matrix (7.5.2).

    Parameters
    ----------
    grid : ModuleGrid
        The intended symbol.
    sampled_dark : (n, n) array-like of bool
        A module matrix as read, symbol only.

    Returns
    -------
    ok : bool
        Every block decodes and its corrected data equals the intended data codewords (a
        block with more errors than it can correct that the decoder miscorrects into another
        codeword counts as failed).
    errors_per_block : (b,) ndarray of int32
        Codewords per block that differ from the intended ones. Where the decoder succeeds
        this equals the number of errors it corrected.
    """
    received = read_codewords(grid, sampled_dark)
    intended = block_codewords(grid)
    errors = np.array([int(np.count_nonzero(r != i)) for r, i in zip(received, intended)],
                      dtype=np.int32)
    ok = True
    for r, i, k, e in zip(received, intended, grid.block_data_codewords,
                          grid.block_ec_codewords):
        data, _ = rs.decode(r, int(e))
        if data is None or not np.array_equal(data, i[:int(k)]):
            ok = False
    return ok, errors
