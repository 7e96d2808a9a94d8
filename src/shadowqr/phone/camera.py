"""Phone-camera emulation: linear radiance in, an 8-bit grey photo out.

Noise comes only from the ``numpy.random.Generator`` handed in (or one seeded from an int), so a
capture is deterministic for a seed.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["PhoneCamera", "luminance"]

_REC709 = np.array([0.2126, 0.7152, 0.0722])


def luminance(radiance: np.ndarray) -> np.ndarray:
    """(H, W) or (H, W, 3) linear radiance -> (H, W) float64 luminance (Rec. 709)."""
    a = np.asarray(radiance, dtype=np.float64)
    if a.ndim == 3:
        if a.shape[2] == 1:
            return a[..., 0]
        return a[..., :3] @ _REC709
    if a.ndim != 2:
        raise ValueError(f"expected an (H, W) or (H, W, 3) image, got shape {a.shape}")
    return a


def _srgb(x: np.ndarray) -> np.ndarray:
    # IEC 61966-2-1 transfer function.
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)


@dataclass(frozen=True)
class PhoneCamera:
    """A phone camera reduced to what matters for reading a QR code.

    :meth:`capture` applies, in this order: luminance (Rec. 709); a Gaussian defocus blur;
    exposure (the ``exposure_percentile``-th percentile of the blurred image mapped to
    ``exposure_target`` of full scale, linear; or the fixed ``exposure``); shot and read noise
    in electrons, clipped to [0, 1]; the tone curve; rounding to 0..255.
    """

    exposure_percentile: float = 99.0
    """Auto-exposure reference percentile of the image (0-100)."""
    exposure_target: float = 0.9
    """Linear sensor level (fraction of full scale) the reference percentile is mapped to."""
    exposure: float | None = None
    """Fixed radiance -> sensor-level multiplier; None = automatic exposure."""
    blur_sigma_px: float = 0.5
    """Gaussian defocus blur, standard deviation in pixels (0 = sharp)."""
    tone_curve: str = "gamma"
    """'gamma', 'srgb' or 'linear'."""
    gamma: float = 1.0 / 2.2
    """Exponent of the 'gamma' tone curve (the paper's eq. 4)."""
    full_well_electrons: float = 1000.0
    """Electrons at full scale: shot-noise SNR at full scale is sqrt of this (~32)."""
    read_noise_electrons: float = 3.0
    """Standard deviation of the read noise, electrons."""

    def __post_init__(self):
        if not 0.0 < self.exposure_percentile <= 100.0:
            raise ValueError(f"exposure_percentile must be in (0, 100], got "
                             f"{self.exposure_percentile}")
        if not 0.0 < self.exposure_target <= 1.0:
            raise ValueError(f"exposure_target must be in (0, 1], got {self.exposure_target}")
        if self.exposure is not None and not self.exposure > 0.0:
            raise ValueError(f"exposure must be positive, got {self.exposure}")
        if self.blur_sigma_px < 0.0:
            raise ValueError(f"blur_sigma_px must be >= 0, got {self.blur_sigma_px}")
        if self.tone_curve not in ("gamma", "srgb", "linear"):
            raise ValueError(f"tone_curve must be 'gamma', 'srgb' or 'linear', "
                             f"got {self.tone_curve!r}")
        if not self.gamma > 0.0:
            raise ValueError(f"gamma must be positive, got {self.gamma}")
        if not self.full_well_electrons > 0.0 or self.read_noise_electrons < 0.0:
            raise ValueError("full_well_electrons must be > 0 and read_noise_electrons >= 0")

    # -- stages --

    def optics(self, radiance: np.ndarray) -> np.ndarray:
        """(H, W) float64: grey radiance after the defocus blur."""
        grey = luminance(radiance)
        grey = np.nan_to_num(grey, nan=0.0, posinf=0.0, neginf=0.0)
        if self.blur_sigma_px > 0.0:
            from scipy.ndimage import gaussian_filter

            grey = gaussian_filter(grey, self.blur_sigma_px, mode="nearest")
        return grey

    def auto_exposure(self, radiance: np.ndarray) -> float:
        """Multiplier mapping the reference percentile of the blurred image to the target.

        An image with nothing brighter than zero there gets 1.0 (there is nothing to expose).
        """
        reference = float(np.percentile(self.optics(radiance), self.exposure_percentile))
        return self.exposure_target / reference if reference > 0.0 else 1.0

    def tone(self, linear: np.ndarray) -> np.ndarray:
        """Sensor level in [0, 1] -> display grey in [0, 1]."""
        x = np.clip(linear, 0.0, 1.0)
        if self.tone_curve == "gamma":
            return np.power(x, self.gamma)
        if self.tone_curve == "srgb":
            return _srgb(x)
        return x

    def sensor(self, radiance: np.ndarray, exposure: float | None = None) -> np.ndarray:
        """(H, W) float64 noise-free linear sensor level (unclipped) after optics and exposure."""
        grey = self.optics(radiance)
        if exposure is None:
            exposure = self.exposure
        if exposure is None:
            reference = float(np.percentile(grey, self.exposure_percentile))
            exposure = self.exposure_target / reference if reference > 0.0 else 1.0
        return grey * float(exposure)

    def develop(self, radiance: np.ndarray, exposure: float | None = None) -> np.ndarray:
        """(H, W) float64 in [0, 1]: the noise-free, unquantised photo (for comparisons)."""
        return self.tone(self.sensor(radiance, exposure))

    def capture(self, radiance: np.ndarray, rng: np.random.Generator | int | None = None, *,
                exposure: float | None = None) -> np.ndarray:
        """(H, W) uint8 grey photo of a linear radiance image.

        Parameters
        ----------
        radiance : (H, W) or (H, W, 3) float, linear
        rng : noise source; an int seeds a new generator; None = seed 0 (deterministic)
        exposure : fixed multiplier for this capture (overrides ``self.exposure``/auto)
        """
        if not isinstance(rng, np.random.Generator):
            rng = np.random.default_rng(0 if rng is None else rng)
        level = self.sensor(radiance, exposure)
        electrons = np.maximum(level, 0.0) * self.full_well_electrons
        noisy = (electrons + np.sqrt(electrons) * rng.standard_normal(electrons.shape)
                 + self.read_noise_electrons * rng.standard_normal(electrons.shape))
        grey = self.tone(noisy / self.full_well_electrons)
        return np.round(grey * 255.0).astype(np.uint8)
