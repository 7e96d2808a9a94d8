"""Reed-Solomon coding over GF(256) as QR Code uses it (ISO/IEC 18004:2015, 7.5.2).

The field is GF(2^8) built on the primitive polynomial x^8 + x^4 + x^3 + x^2 + 1 (0x11D) with
primitive element alpha = 2. A block of ``k`` data codewords carries ``ec`` error-correction
codewords; the generator polynomial is ``g(x) = (x - alpha^0)(x - alpha^1)...(x - alpha^(ec-1))``.
A codeword array ``c[0..n-1]`` (``n = k + ec``, data first, as transmitted) is the polynomial
``c[0] x^(n-1) + ... + c[n-1]``, so array index ``i`` is the coefficient of ``x^(n-1-i)``.

The decoder corrects up to ``floor(ec / 2)`` codeword errors (no erasures): syndromes,
Berlekamp-Massey for the error locator, Chien search for its roots, Forney for the error values.
"""
from __future__ import annotations

import numpy as np

PRIMITIVE_POLYNOMIAL = 0x11D
"""x^8 + x^4 + x^3 + x^2 + 1, ISO/IEC 18004:2015 7.5.2."""


def _tables() -> tuple[np.ndarray, np.ndarray]:
    exp = np.zeros(512, dtype=np.int64)
    log = np.zeros(256, dtype=np.int64)
    x = 1
    for i in range(255):
        exp[i] = x
        log[x] = i
        x <<= 1
        if x & 0x100:
            x ^= PRIMITIVE_POLYNOMIAL
    exp[255:510] = exp[0:255]
    return exp, log


_EXP, _LOG = _tables()
"""Constant tables: ``_EXP[i] = alpha^i`` for ``0 <= i < 510``; ``_LOG[x]`` for ``x != 0``."""
_EXP_LIST = [int(v) for v in _EXP]
_LOG_LIST = [int(v) for v in _LOG]


def _mul(a: int, b: int) -> int:
    if a == 0 or b == 0:
        return 0
    return _EXP_LIST[_LOG_LIST[a] + _LOG_LIST[b]]


def _div(a: int, b: int) -> int:
    if b == 0:
        raise ZeroDivisionError("division by zero in GF(256)")
    if a == 0:
        return 0
    return _EXP_LIST[(_LOG_LIST[a] - _LOG_LIST[b]) % 255]


def _poly_eval_low(p: list[int], x: int) -> int:
    """Evaluate ``p[0] + p[1] x + p[2] x^2 + ...`` (lowest degree first) at ``x``."""
    y = 0
    for coef in reversed(p):
        y = _mul(y, x) ^ coef
    return y


def generator_polynomial(n_ec: int) -> list[int]:
    """Coefficients of ``g(x) = prod_{i<n_ec} (x - alpha^i)``, highest degree first (monic).

    Parameters
    ----------
    n_ec : int
        Number of error-correction codewords (degree of ``g``).

    Returns
    -------
    list of int
        ``n_ec + 1`` coefficients in 0..255, ``[1, g_(n_ec-1), ..., g_0]``.
    """
    g = [1]
    for i in range(n_ec):
        root = _EXP_LIST[i]
        nxt = g + [0]
        for j, coef in enumerate(g):
            nxt[j + 1] ^= _mul(coef, root)
        g = nxt
    return g


def encode(data: np.ndarray, n_ec: int) -> np.ndarray:
    """Systematic Reed-Solomon encoding of one block (ISO/IEC 18004:2015 7.5.2).

    Parameters
    ----------
    data : (k,) array-like of uint8
        Data codewords, first transmitted first.
    n_ec : int
        Number of error-correction codewords to append.

    Returns
    -------
    (k + n_ec,) ndarray of uint8
        The data followed by the remainder of ``data(x) * x^n_ec`` divided by ``g(x)``.
    """
    data = [int(v) for v in np.asarray(data, dtype=np.uint8).ravel()]
    gen = generator_polynomial(n_ec)
    rem = data + [0] * n_ec
    for k in range(len(data)):
        coef = rem[k]
        if coef:
            for j in range(1, n_ec + 1):
                rem[k + j] ^= _mul(gen[j], coef)
    return np.array(data + rem[len(data):], dtype=np.uint8)


def syndromes(received: np.ndarray, n_ec: int) -> np.ndarray:
    """Syndromes ``S_j = r(alpha^j)`` for ``j = 0 .. n_ec-1``.

    Parameters
    ----------
    received : (n,) array-like of uint8
        Received block, data then error-correction codewords.
    n_ec : int
        Number of error-correction codewords.

    Returns
    -------
    (n_ec,) ndarray of int64
        All zero iff ``received`` is a codeword.
    """
    r = np.asarray(received, dtype=np.int64).ravel()
    n = r.size
    nz = np.nonzero(r)[0]
    if nz.size == 0 or n_ec == 0:
        return np.zeros(n_ec, dtype=np.int64)
    powers = (n - 1 - nz).astype(np.int64)
    logs = _LOG[r[nz]]
    j = np.arange(n_ec, dtype=np.int64)[:, None]
    terms = _EXP[(logs[None, :] + j * powers[None, :]) % 255]
    return np.bitwise_xor.reduce(terms, axis=1)


def _berlekamp_massey(synd: list[int]) -> tuple[list[int], int]:
    """Shortest LFSR generating ``synd``: the error locator ``Lambda(x)`` (lowest degree first,
    ``Lambda(0) = 1``, trailing zeros removed) and the LFSR length ``L``."""
    lam = [1]
    prev = [1]
    length = 0
    shift = 1
    prev_disc = 1
    for step, s in enumerate(synd):
        disc = s
        for i in range(1, min(length, len(lam) - 1) + 1):
            disc ^= _mul(lam[i], synd[step - i])
        if disc == 0:
            shift += 1
            continue
        coef = _div(disc, prev_disc)
        update = [0] * shift + [_mul(coef, p) for p in prev]
        new = lam + [0] * max(0, len(update) - len(lam))
        for i, u in enumerate(update):
            new[i] ^= u
        if 2 * length <= step:
            prev = lam
            length = step + 1 - length
            prev_disc = disc
            shift = 1
        else:
            shift += 1
        lam = new
    while len(lam) > 1 and lam[-1] == 0:
        lam.pop()
    return lam, length


def decode(received: np.ndarray, n_ec: int) -> tuple[np.ndarray | None, int]:
    """Correct up to ``floor(n_ec / 2)`` codeword errors in one block.

    Parameters
    ----------
    received : (n,) array-like of uint8
        Received block: ``n - n_ec`` data codewords then ``n_ec`` error-correction codewords.
    n_ec : int
        Number of error-correction codewords of the block.

    Returns
    -------
    data : (n - n_ec,) ndarray of uint8, or None
        The corrected data codewords; None if the errors are detected but cannot be corrected.
        More than ``floor(n_ec / 2)`` errors may also be miscorrected into another codeword,
        as with any bounded-distance decoder.
    n_errors : int
        Number of codewords corrected (0 when ``data`` is None).
    """
    r = [int(v) for v in np.asarray(received, dtype=np.uint8).ravel()]
    n = len(r)
    k = n - n_ec
    if k < 0:
        raise ValueError(f"block of {n} codewords cannot carry {n_ec} error-correction codewords")
    synd = [int(s) for s in syndromes(np.array(r, dtype=np.uint8), n_ec)]
    if not any(synd):
        return np.array(r[:k], dtype=np.uint8), 0
    lam, n_err = _berlekamp_massey(synd)
    if n_err == 0 or 2 * n_err > n_ec or len(lam) - 1 != n_err:
        return None, 0
    # Chien search: position p (coefficient of x^p) is in error iff Lambda(alpha^-p) = 0.
    positions = [p for p in range(n) if _poly_eval_low(lam, _EXP_LIST[(255 - p) % 255]) == 0]
    if len(positions) != n_err:
        return None, 0
    # Forney (first consecutive root alpha^0): e = X * Omega(X^-1) / Lambda'(X^-1), with
    # Omega(x) = S(x) Lambda(x) mod x^n_ec.
    omega = [0] * n_ec
    for i, s in enumerate(synd):
        if s:
            for j, c in enumerate(lam):
                if i + j < n_ec:
                    omega[i + j] ^= _mul(s, c)
    dlam = [lam[i] if i % 2 == 1 else 0 for i in range(1, len(lam))]
    corrected = list(r)
    for p in positions:
        x = _EXP_LIST[p % 255]
        x_inv = _EXP_LIST[(255 - p) % 255]
        denom = _poly_eval_low(dlam, x_inv)
        if denom == 0:
            return None, 0
        value = _mul(x, _div(_poly_eval_low(omega, x_inv), denom))
        if value == 0:
            return None, 0
        corrected[n - 1 - p] ^= value
    if syndromes(np.array(corrected, dtype=np.uint8), n_ec).any():
        return None, 0
    return np.array(corrected[:k], dtype=np.uint8), n_err
