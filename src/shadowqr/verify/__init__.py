"""Independent verification: path-trace the carved mesh (Mitsuba 3), photograph it with a phone
model, decode it with zxing-cpp and OpenCV; robustness sweeps."""
from .run import image_files, run_verification, save_images, verify

__all__ = ["image_files", "run_verification", "save_images", "verify"]
