"""Decoders on synthetic images of real QR codes (segno), clean and degraded."""
import numpy as np
import pytest
import segno
from scipy.ndimage import gaussian_filter

from shadowqr.phone.decode import (AUTO_MIN_SIDE_PX, decode_all, decode_opencv, decode_zxing,
                                    prepare_image, read_zxing)

PAYLOAD = "https://example.com/p/42"


def code_image(payload=PAYLOAD, px=4, quiet=4, version=None, mask=None, dark=0.0, light=1.0):
    """(H, W) float image of a segno QR code, ``px`` pixels a module, 0 = black."""
    qr = segno.make_qr(payload, error="m", version=version, mask=mask, boost_error=False)
    modules = np.pad(np.array(qr.matrix, dtype=bool), quiet)
    image = np.where(modules, dark, light)
    return np.kron(image, np.ones((px, px)))


def test_clean_code_reads_with_both_decoders_unmirrored():
    image = code_image()
    assert decode_all(image) == {"zxing": PAYLOAD, "opencv": PAYLOAD}
    found = read_zxing(image)
    assert found.text == PAYLOAD
    assert found.mirrored is False
    assert found.orientation_deg == 0
    assert (found.version, found.ecc) == (2, "M")


def test_uint8_and_float_inputs_agree():
    image = code_image()
    as_uint8 = np.round(image * 255).astype(np.uint8)
    assert decode_zxing(as_uint8) == decode_zxing(image) == PAYLOAD
    assert decode_opencv(as_uint8) == PAYLOAD


def test_rgb_input_is_converted_to_grey():
    image = code_image()
    assert decode_zxing(np.stack([image] * 3, axis=-1)) == PAYLOAD


def test_corners_are_reported_in_input_pixels():
    image = code_image(px=4)
    found = read_zxing(image, upscale=3)
    n = 25  # version 2
    expected = np.array([[16, 16], [16 + 4 * n, 16], [16 + 4 * n, 16 + 4 * n], [16, 16 + 4 * n]])
    assert np.allclose(found.corners_px, expected, atol=1.5)


def test_blurred_code_reads():
    image = gaussian_filter(code_image(px=6), 1.5)
    assert decode_zxing(image) == PAYLOAD
    assert decode_opencv(image) == PAYLOAD


def test_noisy_code_reads():
    rng = np.random.default_rng(3)
    clean = code_image(px=6)
    image = np.clip(clean + rng.normal(0.0, 0.15, clean.shape), 0, 1)
    assert decode_zxing(image) == PAYLOAD
    assert PAYLOAD in decode_all(image).values()


def test_low_contrast_code_reads():
    image = code_image(px=5, dark=0.45, light=0.55)
    assert decode_zxing(image) == PAYLOAD


def test_inverted_code_reads_with_zxing():
    image = 1.0 - code_image()
    assert decode_zxing(image) == PAYLOAD


@pytest.mark.parametrize("mask", [0, 3, 6])
@pytest.mark.parametrize("version", [2, 7])
def test_mirrored_code_is_flagged(version, mask):
    image = code_image(version=version, mask=mask, px=3)
    for mirrored in (image[:, ::-1], image[::-1], image.T, np.rot90(image[:, ::-1])):
        found = read_zxing(mirrored)
        assert found is not None and found.text == PAYLOAD
        assert found.mirrored is True
    for turned in (np.rot90(image), np.rot90(image, 2), np.rot90(image, 3)):
        found = read_zxing(turned)
        assert found is not None and found.mirrored is False


def test_small_image_is_upscaled_automatically():
    image = code_image(px=1)  # 33 x 33 px, one pixel a module
    assert image.shape[0] < AUTO_MIN_SIDE_PX
    prepared, factor, pad = prepare_image(image)
    assert factor * image.shape[0] >= AUTO_MIN_SIDE_PX
    assert decode_zxing(image) == PAYLOAD
    assert decode_opencv(image, upscale=8) == PAYLOAD


def test_prepare_image_pads_with_a_light_border():
    image = code_image(px=2, quiet=0)  # no quiet zone at all
    prepared, factor, pad = prepare_image(image, upscale=2, pad_px=10)
    assert factor == 2 and pad == 10
    assert prepared.shape == (2 * image.shape[0] + 20, 2 * image.shape[1] + 20)
    assert prepared.dtype == np.uint8
    assert np.all(prepared[:10] == 255) and np.all(prepared[:, -10:] == 255)
    assert decode_zxing(image) == PAYLOAD


def test_prepare_image_rejects_bad_arguments():
    with pytest.raises(ValueError):
        prepare_image(np.zeros((3, 3, 3, 3)))
    with pytest.raises(ValueError):
        prepare_image(code_image(), upscale=0)
    with pytest.raises(ValueError):
        prepare_image(code_image(), upscale=2, interpolation="bogus")


@pytest.mark.parametrize("image", [
    np.zeros((120, 120)),
    np.ones((120, 120)),
    np.full((120, 120), 0.5),
    np.random.default_rng(0).random((150, 150)),
    np.kron(np.random.default_rng(1).random((30, 30)) > 0.5, np.ones((4, 4))).astype(float),
], ids=["black", "white", "grey", "noise", "random-modules"])
def test_nothing_is_read_from_images_without_a_code(image):
    assert decode_all(image) == {"zxing": None, "opencv": None}
    assert read_zxing(image) is None


def test_nan_input_does_not_crash():
    image = code_image()
    image[:5, :5] = np.nan
    assert decode_zxing(image) == PAYLOAD
