"""Independent verification: path-trace the carved mesh (Mitsuba 3), photograph it with a phone
model, decode it with zxing-cpp and OpenCV; robustness sweeps. See docs/method/verification.md."""
from .report_file import load_report
from .result import (DEFAULT_ELEVATION_OFFSETS_DEG, DEFAULT_SPP, verify_result,
                     verify_with_progress, write_verdict)
from .run import Verification, image_files, run_verification, save_images, verify

__all__ = ["DEFAULT_ELEVATION_OFFSETS_DEG", "DEFAULT_SPP", "Verification", "image_files",
           "load_report", "run_verification", "save_images", "verify", "verify_result",
           "verify_with_progress", "write_verdict"]
