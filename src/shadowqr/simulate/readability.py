"""Readability (paper §5.1): symbol contrast, binarisation, Reed-Solomon, and a real decoder.

The three constraints of §5.1 are evaluated on a simulated image over the sample grid (quiet
zone included): symbol contrast ``phi = a - b`` of the means ``a``, ``b`` of the 10 % lightest
and darkest samples (ISO/IEC 18004:2015 7.5-style symbol contrast, paper's constraint 1),
binarisation at ``psi = (a + b) / 2`` of each module's centre (constraint 2), and Reed-Solomon
decoding of the binarised modules (constraint 3). On top, a real decoder must read a phone
photo of the image (:func:`photograph`, the verification's camera): zxing-cpp, or OpenCV where
zxing-cpp fails (the verification's pair of decoders).
"""
from __future__ import annotations

import numpy as np

from ..phone import decode
from ..code import qr
from ..phone.camera import PhoneCamera
from ..datatypes import ModuleGrid, Readability

#: Minimal symbol contrast for robust decoding (§5.1, constraint 1).
MIN_SYMBOL_CONTRAST = 0.2
#: Resolution of the phone photo the decoders read (the verification renders 8 px a module).
PHOTO_PX_PER_MODULE = 8.0
#: Side (modules) of the neighbourhood a finder-pattern module is binarised against.
FINDER_WINDOW_MODULES = 5


def contrast_and_threshold(image: np.ndarray) -> tuple[float, float]:
    """(phi, psi) of an image: means of the lightest and darkest 10 % (§5.1)."""
    values = np.sort(np.asarray(image, dtype=np.float64).ravel())
    k = max(1, int(round(0.1 * len(values))))
    dark_mean = float(values[:k].mean())
    light_mean = float(values[-k:].mean())
    return light_mean - dark_mean, 0.5 * (light_mean + dark_mean)


def module_values(image: np.ndarray, samples_per_module: int) -> np.ndarray:
    """(N, N) mean of each module's central samples (the middle third of its side, at least
    one sample), which is where a decoder samples a module."""
    s = samples_per_module
    n = image.shape[0] // s
    lo = s // 3
    hi = s - lo
    blocks = np.asarray(image, dtype=np.float64).reshape(n, s, n, s)
    return blocks[:, lo:hi, :, lo:hi].mean(axis=(1, 3))


def photograph(image: np.ndarray, samples_per_module: int, gamma: float = 1.0 / 2.2,
               px_per_module: float = PHOTO_PX_PER_MODULE, seed: int = 0) -> np.ndarray:
    """(h, w) float64 in [0, 1]: the simulated grey image as a phone photographs it.

    The grey values are turned back into linear radiance (inverting eq. 4's ``gamma``),
    resampled bilinearly to ``px_per_module`` pixels a module and captured by the
    verification's default :class:`~shadowqr.phone.camera.PhoneCamera` (defocus blur, auto-exposure,
    sensor noise from ``seed``, tone curve, 8 bits), so the decoders see soft module edges and
    noise instead of the simulator's flat sample blocks.
    """
    from scipy.ndimage import zoom

    linear = np.clip(np.asarray(image, dtype=np.float64), 0.0, 1.0) ** (1.0 / gamma)
    resampled = zoom(linear, px_per_module / samples_per_module, order=1)
    return PhoneCamera().capture(resampled, seed).astype(np.float64) / 255.0


def finder_pattern_errors(values: np.ndarray, grid: ModuleGrid,
                          window: int = FINDER_WINDOW_MODULES) -> int:
    """Finder-pattern modules on the wrong side of their local threshold, from the (N, N)
    :func:`module_values` of the region (quiet zone included).

    A decoder finds the symbol by the finder patterns' 1:1:3:1:1 runs before any error
    correction, measured along the horizontal and vertical lines through the finder's centre,
    and binarises the photo against a local mean (zxing-cpp's hybrid binarizer averages 5 x 5
    blocks; a block is about a module at 8 px a module). So each module on those lines
    (:func:`shadowqr.code.qr.finder_scan_lines`) is compared with the mean of the ``window`` x
    ``window`` modules around it rather than with the global threshold: a corner that
    curvature dims evenly still reads, a ring module darker than its surroundings does not.
    """
    from scipy.ndimage import uniform_filter

    q = grid.quiet_zone
    local = uniform_filter(values, size=window, mode="nearest")
    dark = (values < local)[q:-q, q:-q]
    return int(np.count_nonzero((dark != grid.dark) & qr.finder_scan_lines(grid.version)))


def readability(image: np.ndarray, grid: ModuleGrid, samples_per_module: int,
                intended_dark: np.ndarray | None = None, *,
                always_decode: bool = True) -> Readability:
    """All readability checks of one simulated image.

    Parameters
    ----------
    image : (H, W) float64 in [0, 1]
        Simulated grey image over the whole region (quiet zone included).
    grid : ModuleGrid
    samples_per_module : int
    intended_dark : (n, n) bool, optional
        The colours the carving aimed at (after module flips); defaults to ``grid.dark``.
        Module errors are counted against it, Reed-Solomon runs against ``grid``.

    The decoders read :func:`photograph` of the image: zxing-cpp, then OpenCV where zxing-cpp
    does not return the payload (the physically based verification's pair; a phone needs one).
    Every finder-pattern module must also sit on the right side of its local threshold
    (:func:`finder_pattern_errors`): no error correction covers them. With ``always_decode``
    False the decoders are skipped once a cheaper check has failed (``decoded_text`` None): the
    verdict of :func:`failure_reason` is the same, and a light sweep costs far less.
    """
    phi, psi = contrast_and_threshold(image)
    q = grid.quiet_zone
    padded = module_values(image, samples_per_module)
    sampled_dark = padded[q:-q, q:-q] < psi
    target = grid.dark if intended_dark is None else intended_dark
    module_errors = int(np.count_nonzero(sampled_dark != target))
    finder_errors = finder_pattern_errors(padded, grid)
    rs_ok, block_errors = qr.rs_check(grid, sampled_dark)
    text = None
    if always_decode or (rs_ok and not finder_errors and phi >= MIN_SYMBOL_CONTRAST):
        pixels = photograph(image, samples_per_module)
        text = decode.decode_zxing(pixels)
        if text != grid.payload:
            text = decode.decode_opencv(pixels) or text
    return Readability(symbol_contrast=phi, threshold=psi, sampled_dark=sampled_dark,
                       module_errors=module_errors, finder_errors=finder_errors,
                       block_errors=np.asarray(block_errors),
                       rs_decoded=bool(rs_ok), decoded_text=text,
                       decoded=(text == grid.payload))


def failure_reason(check: Readability) -> str | None:
    """A one-line reason the code would not read, or None when every check passes."""
    if check.symbol_contrast < MIN_SYMBOL_CONTRAST:
        return (f"symbol contrast {check.symbol_contrast:.2f} is below "
                f"{MIN_SYMBOL_CONTRAST}")
    if check.finder_errors:
        return (f"{check.finder_errors} finder-pattern module(s) darker or lighter than their "
                "surroundings (a decoder locates the code by them; no error correction covers "
                "them)")
    if not check.rs_decoded:
        return (f"{check.module_errors} modules read wrong and Reed-Solomon cannot correct "
                f"them (codeword errors per block: {check.block_errors.tolist()})")
    if not check.decoded:
        return "neither zxing-cpp nor OpenCV can read a photo of the simulated image"
    return None


def reserve_problem(check: Readability, capacity: np.ndarray, reserve: float) -> str | None:
    """A one-line reason when a Reed-Solomon block has used more than ``1 - reserve`` of its
    correction ``capacity`` (codeword errors per block), None otherwise.

    The simulator is a little brighter than a photograph and a camera adds errors of its own
    (blur, noise, perspective): a code that reads only with every correctable error used up
    does not read on a phone.
    """
    capacity = np.asarray(capacity)
    allowed = np.floor((1.0 - reserve) * capacity + 1e-9)
    if np.all(check.block_errors <= allowed):
        return None
    return (f"codeword errors per block {check.block_errors.tolist()} leave less than "
            f"{reserve:.0%} of the correction capacity {capacity.tolist()} unused")
