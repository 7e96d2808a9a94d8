"""Phone-camera emulation: exposure, tone curve, noise, determinism."""
import numpy as np
import pytest

from shadowqr.phone.camera import PhoneCamera, luminance

NOISELESS = dict(full_well_electrons=1e12, read_noise_electrons=0.0, blur_sigma_px=0.0)


def scene(seed=0, shape=(64, 80)):
    """A radiance image in arbitrary units, like a render (values ~ 5 ... 60)."""
    rng = np.random.default_rng(seed)
    return 5.0 + 55.0 * rng.random(shape)


def test_capture_is_uint8_grey_of_the_input_shape():
    photo = PhoneCamera().capture(scene(), np.random.default_rng(0))
    assert photo.dtype == np.uint8 and photo.shape == (64, 80)
    rgb = np.stack([scene()] * 3, axis=-1)
    photo_rgb = PhoneCamera().capture(rgb, np.random.default_rng(0))
    assert photo_rgb.shape == (64, 80) and photo_rgb.dtype == np.uint8
    assert np.array_equal(photo_rgb, photo)


def test_capture_is_deterministic_for_a_seed():
    camera = PhoneCamera()
    a = camera.capture(scene(), np.random.default_rng(7))
    b = camera.capture(scene(), np.random.default_rng(7))
    c = camera.capture(scene(), 7)
    assert np.array_equal(a, b) and np.array_equal(a, c)
    assert np.array_equal(camera.capture(scene()), camera.capture(scene(), 0))


def test_different_seeds_give_different_noise():
    camera = PhoneCamera()
    a = camera.capture(scene(), np.random.default_rng(1)).astype(int)
    b = camera.capture(scene(), np.random.default_rng(2)).astype(int)
    assert np.mean(a != b) > 0.3
    assert abs(a.mean() - b.mean()) < 1.0  # same picture, different noise


def test_auto_exposure_maps_the_reference_percentile_to_the_target():
    camera = PhoneCamera(**NOISELESS)
    radiance = scene()
    level = camera.sensor(radiance)
    assert np.percentile(level, 99) == pytest.approx(0.9, rel=1e-9)
    assert camera.auto_exposure(radiance) == pytest.approx(0.9 / np.percentile(radiance, 99))
    # ...which the gamma curve turns into grey 0.9 ** (1 / 2.2) = 243 / 255.
    photo = camera.capture(radiance)
    assert np.percentile(photo, 99) == pytest.approx(255 * 0.9 ** (1 / 2.2), abs=1.0)


def test_auto_exposure_is_scale_invariant():
    camera = PhoneCamera(**NOISELESS)
    radiance = scene()
    assert np.array_equal(camera.capture(radiance), camera.capture(1000.0 * radiance))


def test_other_percentile_and_target():
    camera = PhoneCamera(exposure_percentile=50.0, exposure_target=0.25, **NOISELESS)
    assert np.median(camera.sensor(scene())) == pytest.approx(0.25)


def test_fixed_exposure_overrides_auto_exposure():
    radiance = np.full((8, 8), 10.0)
    fixed = PhoneCamera(exposure=0.02, tone_curve="linear", **NOISELESS)
    assert np.all(fixed.capture(radiance) == round(0.2 * 255))
    auto = PhoneCamera(tone_curve="linear", **NOISELESS)
    assert np.all(auto.capture(radiance, exposure=0.04) == round(0.4 * 255))
    assert np.all(np.abs(auto.capture(radiance) - 0.9 * 255) <= 0.5)  # 229.5: either side


def test_black_image_stays_black():
    photo = PhoneCamera(read_noise_electrons=0.0).capture(np.zeros((10, 10)))
    assert np.all(photo == 0)
    assert PhoneCamera().auto_exposure(np.zeros((4, 4))) == 1.0


def test_tone_curves():
    x = np.array([0.0, 0.001, 0.25, 0.5, 1.0, 2.0])
    gamma = PhoneCamera().tone(x)
    assert np.allclose(gamma, np.clip(x, 0, 1) ** (1 / 2.2))
    srgb = PhoneCamera(tone_curve="srgb").tone(x)
    assert srgb[1] == pytest.approx(12.92 * 0.001)
    assert srgb[3] == pytest.approx(1.055 * 0.5 ** (1 / 2.4) - 0.055)
    assert srgb[-1] == pytest.approx(1.0)
    assert np.allclose(PhoneCamera(tone_curve="linear").tone(x), np.clip(x, 0, 1))


def test_highlights_clip_at_white():
    radiance = np.full((20, 20), 1.0)
    radiance[0, 0] = 100.0
    photo = PhoneCamera(exposure_percentile=50.0, **NOISELESS).capture(radiance)
    assert photo[0, 0] == 255


def test_noise_level_follows_the_poisson_gaussian_model():
    # Flat field at half scale, linear output: sigma = sqrt(500 e- + 3^2) / 1000 e- of full scale.
    camera = PhoneCamera(exposure=0.5, tone_curve="linear", blur_sigma_px=0.0,
                         full_well_electrons=1000.0, read_noise_electrons=3.0)
    photo = camera.capture(np.ones((200, 200)), np.random.default_rng(0)).astype(float) / 255
    expected = np.sqrt(500.0 + 9.0) / 1000.0
    assert photo.mean() == pytest.approx(0.5, abs=0.003)
    assert photo.std() == pytest.approx(expected, rel=0.1)


def test_blur_smooths_but_keeps_the_mean():
    rng = np.random.default_rng(0)
    radiance = np.kron(rng.random((16, 16)) > 0.5, np.ones((4, 4))).astype(float) + 0.1
    sharp = PhoneCamera(blur_sigma_px=0.0).optics(radiance)
    blurred = PhoneCamera(blur_sigma_px=1.5).optics(radiance)
    assert blurred.mean() == pytest.approx(sharp.mean(), rel=1e-3)
    assert blurred.std() < 0.8 * sharp.std()


def test_develop_is_the_noise_free_photo():
    camera = PhoneCamera()
    radiance = scene()
    developed = camera.develop(radiance)
    assert developed.dtype == np.float64 and developed.min() >= 0 and developed.max() <= 1
    quiet = PhoneCamera(full_well_electrons=1e12, read_noise_electrons=0.0)
    assert np.abs(quiet.capture(radiance) - developed * 255).max() <= 0.5 + 1e-9


def test_luminance_weights():
    rgb = np.zeros((1, 1, 3))
    rgb[..., 1] = 1.0
    assert luminance(rgb)[0, 0] == pytest.approx(0.7152)
    with pytest.raises(ValueError):
        luminance(np.zeros(5))


@pytest.mark.parametrize("kwargs", [
    dict(exposure_percentile=0.0), dict(exposure_target=1.5), dict(exposure=-1.0),
    dict(blur_sigma_px=-0.1), dict(tone_curve="log"), dict(gamma=0.0),
    dict(full_well_electrons=0.0), dict(read_noise_electrons=-1.0),
])
def test_invalid_parameters_are_rejected(kwargs):
    with pytest.raises(ValueError):
        PhoneCamera(**kwargs)
