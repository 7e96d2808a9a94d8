"""Read QR codes from grey images with two independent decoders, zxing-cpp and OpenCV.

Images are numpy arrays ``(H, W)``: ``float`` in ``[0, 1]`` or ``uint8``; ``(H, W, 3)`` RGB is
converted to grey (Rec. 709). Small images are enlarged (``upscale``, ``None`` = automatic) and
padded with a light border, so a quiet zone that touches the image edge is still one.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "AUTO_MIN_SIDE_PX",
    "ZXingRead",
    "read_zxing",
    "decode_zxing",
    "decode_opencv",
    "decode_all",
    "prepare_image",
]

AUTO_MIN_SIDE_PX = 300
"""``upscale=None`` enlarges (integer factor) until the shorter side has at least this many px."""

_REC709 = np.array([0.2126, 0.7152, 0.0722])


@dataclass(frozen=True)
class ZXingRead:
    """What zxing-cpp found, with the geometry needed to tell a mirrored code."""

    text: str
    mirrored: bool | None
    """True when the image shows the code mirrored (e.g. rendered from the wrong side or with a
    flipped axis), False when it reads the right way round, None if it could not be told."""
    orientation_deg: int
    """Rotation zxing reports (0, 90, 180, -90)."""
    corners_px: np.ndarray
    """(4, 2) float64: symbol corners (x, y) in the *input* image pixels, in zxing's order
    top-left, top-right, bottom-right, bottom-left."""
    version: int | None
    ecc: str | None
    mask: int | None


# -- image preparation ----------------------------------------------------------------------


def _to_uint8(gray: np.ndarray) -> np.ndarray:
    a = np.asarray(gray)
    if a.ndim == 3:
        if a.shape[2] == 4:
            a = a[..., :3]
        if a.dtype == np.uint8:
            a = a.astype(np.float64) / 255.0
        a = np.asarray(a, dtype=np.float64) @ _REC709
    if a.ndim != 2:
        raise ValueError(f"expected a (H, W) or (H, W, 3) image, got shape {a.shape}")
    if a.dtype == np.uint8:
        return np.ascontiguousarray(a)
    a = np.nan_to_num(np.asarray(a, dtype=np.float64), nan=0.0)
    return np.ascontiguousarray(np.round(np.clip(a, 0.0, 1.0) * 255.0).astype(np.uint8))


def _auto_factor(shape: tuple[int, int]) -> int:
    short = max(1, min(shape))
    return max(1, math.ceil(AUTO_MIN_SIDE_PX / short))


def prepare_image(gray: np.ndarray, upscale: float | None = None, *,
                  interpolation: str = "nearest", pad_px: int | None = None
                  ) -> tuple[np.ndarray, float, int]:
    """Convert to uint8 grey, enlarge and pad with a light border.

    Parameters
    ----------
    gray : (H, W) float in [0, 1] or uint8, or (H, W, 3)
    upscale : enlargement factor (>= 1); None = automatic (see :data:`AUTO_MIN_SIDE_PX`).
    interpolation : 'nearest' (keeps module edges sharp) or 'area' / 'linear'.
    pad_px : border width in output pixels; None = 5 % of the longer side, at least 8 px.

    Returns
    -------
    image : (H', W') uint8
    factor : the enlargement factor used
    pad : the border width used (input pixel (x, y) sits at ``(x * factor + pad, ...)``)
    """
    import cv2

    img = _to_uint8(gray)
    factor = float(_auto_factor(img.shape) if upscale is None else upscale)
    if factor <= 0:
        raise ValueError(f"upscale must be positive, got {upscale}")
    if factor != 1.0:
        flags = {"nearest": cv2.INTER_NEAREST, "area": cv2.INTER_AREA,
                 "linear": cv2.INTER_LINEAR, "cubic": cv2.INTER_CUBIC}
        if interpolation not in flags:
            raise ValueError(f"interpolation must be one of {sorted(flags)}, got {interpolation!r}")
        h, w = img.shape
        size = (max(1, round(w * factor)), max(1, round(h * factor)))
        img = cv2.resize(img, size, interpolation=flags[interpolation])
    pad = max(8, round(0.05 * max(img.shape))) if pad_px is None else int(pad_px)
    if pad > 0:
        # A light border: the brightest level present (1st of the top percent), never darker
        # than mid-grey, so a dim (ambient) image does not get a glaring frame either.
        light = int(max(128, np.percentile(img, 99)))
        img = np.pad(img, pad, mode="constant", constant_values=light)
    return np.ascontiguousarray(img), factor, pad


# -- zxing-cpp ------------------------------------------------------------------------------


def _format_info_positions(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Rows, cols of the format information modules and the dark module.

    ISO/IEC 18004:2015 7.9.1: the two copies of the format information (around the top-left
    finder, and split between the top-right and bottom-left finders) plus the dark module at
    (4V + 9, 8). This set is closed under transposition, but the symbol on it is not: a code
    read through a mirror is sampled transposed, which puts the wrong bits there.
    """
    cells = set()
    for i in list(range(0, 9)) + list(range(n - 8, n)):
        if i != 6:
            cells.add((8, i))
            cells.add((i, 8))
    rows, cols = zip(*sorted(cells))
    return np.array(rows), np.array(cols)


def _homography(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    a = []
    for (x, y), (u, v) in zip(src, dst):
        a.append([x, y, 1, 0, 0, 0, -u * x, -u * y, -u])
        a.append([0, 0, 0, x, y, 1, -v * x, -v * y, -v])
    _, _, vt = np.linalg.svd(np.asarray(a, dtype=np.float64))
    return vt[-1].reshape(3, 3) / vt[-1, -1]


def _mirrored(image: np.ndarray, corners: np.ndarray, version: int | None, ecc: str | None,
              mask: int | None) -> bool | None:
    """Sample the symbol through zxing's corners and compare its format information with the
    one a correctly oriented symbol of that version/ecc/mask has, and with its transpose."""
    if version is None or ecc is None or mask is None:
        return None
    try:
        import segno

        ref = np.array(segno.make_qr("0", version=version, error=ecc.lower(), mask=mask,
                                     boost_error=False).matrix, dtype=bool)
    except Exception:
        return None
    n = ref.shape[0]
    h = _homography(np.array([[0, 0], [n, 0], [n, n], [0, n]], dtype=np.float64), corners)
    rows, cols = _format_info_positions(n)
    pts = np.stack([cols + 0.5, rows + 0.5, np.ones(rows.size)])
    xy = h @ pts
    x = np.clip(np.round(xy[0] / xy[2]).astype(int), 0, image.shape[1] - 1)
    y = np.clip(np.round(xy[1] / xy[2]).astype(int), 0, image.shape[0] - 1)
    values = image[y, x].astype(np.float64)
    # Threshold between the darkest and lightest samples of the symbol's corner region.
    threshold = 0.5 * (values.min() + values.max())
    dark = values < threshold
    straight = int(np.sum(dark == ref[rows, cols]))
    transposed = int(np.sum(dark == ref.T[rows, cols]))
    if straight == transposed:
        return None
    return transposed > straight


def _zxing_binarizers() -> list:
    import zxingcpp

    names = ("LocalAverage", "GlobalHistogram")
    return [getattr(zxingcpp.Binarizer, n) for n in names if hasattr(zxingcpp.Binarizer, n)]


def _zxing_once(image: np.ndarray, binarizer) -> list:
    import zxingcpp

    kwargs = dict(formats=zxingcpp.BarcodeFormat.QRCode, try_rotate=True, try_invert=True,
                  binarizer=binarizer)
    try:
        # zxing-cpp >= 2.3 names it try_downscale; older ones had try_harder only.
        return list(zxingcpp.read_barcodes(image, try_downscale=True, **kwargs))
    except TypeError:
        return list(zxingcpp.read_barcodes(image, **kwargs))


def _int_or_none(value) -> int | None:
    try:
        return int(value)
    except (TypeError, ValueError):
        return None


def read_zxing(gray: np.ndarray, upscale: float | None = None, *,
               interpolation: str = "nearest") -> ZXingRead | None:
    """Decode with zxing-cpp (QR only, rotations, inversion and downscaling tried).

    Returns the first QR code found with its geometry and whether it was mirrored, or None.
    Like a phone trying several frames, it makes up to four attempts: zxing's local-average
    binariser (the default, what ZXing apps use), then its global-histogram one (robust to the
    speckle of a noisy render), each at the requested scale and at twice that scale.
    """
    factors = [None if upscale is None else float(upscale)]
    base = _auto_factor(np.shape(gray)[:2]) if upscale is None else float(upscale)
    factors.append(2.0 * base)
    attempts = [(f, b) for f in factors for b in _zxing_binarizers()]
    for factor, binarizer in attempts:
        image, used, pad = prepare_image(gray, factor, interpolation=interpolation)
        try:
            found = _zxing_once(image, binarizer)
        except Exception:
            found = []
        for barcode in found:
            if not barcode.valid or barcode.text is None:
                continue
            p = barcode.position
            corners = np.array([[p.top_left.x, p.top_left.y], [p.top_right.x, p.top_right.y],
                                [p.bottom_right.x, p.bottom_right.y],
                                [p.bottom_left.x, p.bottom_left.y]], dtype=np.float64)
            extra = getattr(barcode, "extra", None) or {}
            version = _int_or_none(extra.get("Version"))
            ecc = extra.get("ECLevel") or getattr(barcode, "ec_level", None) or None
            mask = _int_or_none(extra.get("DataMask"))
            mirrored = _mirrored(image, corners, version, ecc, mask)
            legacy = getattr(barcode, "is_mirrored", None)  # zxing-cpp 2.x
            if mirrored is None and legacy is not None:
                mirrored = bool(legacy)
            return ZXingRead(text=str(barcode.text), mirrored=mirrored,
                             orientation_deg=int(getattr(barcode, "orientation", 0)),
                             corners_px=(corners - pad) / used, version=version,
                             ecc=ecc, mask=mask)
    return None


def decode_zxing(gray: np.ndarray, upscale: float | None = None, *,
                 interpolation: str = "nearest") -> str | None:
    """Text of the first QR code zxing-cpp finds, or None. See :func:`read_zxing`."""
    found = read_zxing(gray, upscale, interpolation=interpolation)
    return None if found is None else found.text


# -- OpenCV ---------------------------------------------------------------------------------


def _opencv_detectors() -> list:
    import cv2

    detectors = []
    for name in ("QRCodeDetectorAruco", "QRCodeDetector"):
        cls = getattr(cv2, name, None)
        if cls is None:
            continue
        try:
            detectors.append(cls())
        except Exception:
            continue
    return detectors


def decode_opencv(gray: np.ndarray, upscale: float | None = None, *,
                  interpolation: str = "nearest") -> str | None:
    """Text read by OpenCV's QR detectors (the ArUco-based one, then the classic one), or None.

    Exceptions inside OpenCV (it raises on some degenerate detections) count as "not read".
    """
    image, _, _ = prepare_image(gray, upscale, interpolation=interpolation)
    for detector in _opencv_detectors():
        try:
            text, points, _ = detector.detectAndDecode(image)
        except Exception:
            continue
        if text:
            return str(text)
    return None


# -- both -----------------------------------------------------------------------------------


def decode_all(gray: np.ndarray, upscale: float | None = None, *,
               interpolation: str = "nearest") -> dict[str, str | None]:
    """``{"zxing": text | None, "opencv": text | None}``."""
    return {"zxing": decode_zxing(gray, upscale, interpolation=interpolation),
            "opencv": decode_opencv(gray, upscale, interpolation=interpolation)}
