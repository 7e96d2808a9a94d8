"""Slice a mesh with PrusaSlicer's command line and return its G-code.

PrusaSlicer runs with HOME set to a fresh temporary folder and a minimal PATH, so neither the
user's profiles nor a display change what it does (as tests/test_slicer.py calls it).
"""
from __future__ import annotations

import re
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

from ..errors import MissingDependencyError, OptionError, UserError

__all__ = ["SliceSettings", "SlicerError", "slicer_path", "check_slicer_config",
           "slice_settings", "slice_mesh", "SLICER_TIMEOUT_S"]

#: How long one slicing may take before it counts as hung.
SLICER_TIMEOUT_S = 300.0
#: Keys a PrusaSlicer config export always has; a file with none of them is something else.
_CONFIG_KEYS = ("layer_height", "nozzle_diameter", "perimeters", "extrusion_width",
                "fill_density", "bed_shape", "first_layer_height")
_LOG_LINE = re.compile(r"^\[\d{4}-\d\d-\d\d [^\]]*\] \[[^\]]*\] \[(\w+)\]\s*(.*)$")


class SlicerError(UserError):
    """PrusaSlicer failed, hung or wrote no G-code; the message carries its own words."""


@dataclass(frozen=True)
class SliceSettings:
    """What PrusaSlicer is told (mm); ``config`` replaces all of it but the placement."""

    layer_mm: float = 0.2
    line_mm: float = 0.45
    nozzle_mm: float = 0.4
    perimeters: int = 3
    fill_density_pct: int = 15
    config: Path | None = None
    """A config the user exported from PrusaSlicer (``--load``): their printer as set up."""

    def arguments(self) -> list[str]:
        if self.config is not None:
            return ["--load", str(self.config)]
        w, h = f"{self.line_mm:g}", f"{self.layer_mm:g}"
        return ["--layer-height", h, "--first-layer-height", h,
                "--extrusion-width", w, "--first-layer-extrusion-width", w,
                "--nozzle-diameter", f"{self.nozzle_mm:g}",
                "--min-layer-height", "0.01", "--max-layer-height", f"{self.nozzle_mm:g}",
                "--perimeters", str(self.perimeters),
                "--fill-density", f"{self.fill_density_pct}%", "--skirts", "0"]

    def to_dict(self) -> dict:
        if self.config is not None:
            return {"config": str(self.config)}
        return {"layer_mm": self.layer_mm, "line_mm": self.line_mm,
                "nozzle_mm": self.nozzle_mm, "perimeters": self.perimeters,
                "fill_density_pct": self.fill_density_pct, "top_solid_layers": 3,
                "bottom_solid_layers": 3, "supports": False, "skirts": 0}


def slice_settings(layer_mm: float, line_mm: float, config=None) -> tuple[SliceSettings, str]:
    """Settings for a printer of this layer height and line width, and a note when the line
    had to be widened: PrusaSlicer lays no line narrower than about its height (a resin
    printer's 0.05 mm pixel is no line at all), so lines are at least twice the layer."""
    if config is not None:
        return SliceSettings(config=check_slicer_config(config)), ""
    line = max(float(line_mm), 2.0 * float(layer_mm))
    note = ""
    if line > line_mm + 1e-9:
        note = (f"lines widened from {line_mm:g} to {line:g} mm (twice the layer): PrusaSlicer "
                "lays no line as narrow as it is tall")
    nozzle = min(0.4, line)
    return SliceSettings(layer_mm=float(layer_mm), line_mm=line, nozzle_mm=nozzle), note


def slicer_path() -> str:
    """PrusaSlicer's executable on PATH; MissingDependencyError naming the install otherwise."""
    found = shutil.which("prusa-slicer")
    if found is None:
        raise MissingDependencyError(
            "--printed slices the part with PrusaSlicer, which is not on PATH: install it "
            "(apt-get install prusa-slicer) or put prusa-slicer on PATH")
    return found


def check_slicer_config(path) -> Path:
    """``path`` if it reads as a PrusaSlicer config (``key = value`` lines with a key every
    PrusaSlicer export has); OptionError otherwise."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else "not text"
        raise OptionError(f"--slicer-config {path} cannot be read ({reason}): give a config "
                          "exported from PrusaSlicer (File > Export > Export Config)") from None
    keys = {m.group(1) for m in re.finditer(r"^\s*(\w+)\s*=", text, re.MULTILINE)}
    if not keys.intersection(_CONFIG_KEYS):
        raise OptionError(f"--slicer-config {path} is not a PrusaSlicer config (no "
                          "layer_height, nozzle_diameter... lines): export one with File > "
                          "Export > Export Config")
    return path


def _slicer_message(stdout: str, stderr: str) -> str:
    """The slicer's own last words: its last error or plain line, without the log noise."""
    plain, errors = [], []
    for line in (stderr + "\n" + stdout).splitlines():
        line = line.strip()
        match = _LOG_LINE.match(line)
        if match:
            if match.group(1) in ("error", "fatal") and match.group(2):
                errors.append(match.group(2))
        elif line:
            plain.append(line)
    words = (errors or plain or ["no message"])[-1]
    return words if len(words) <= 300 else words[:297] + "..."


def slice_mesh(stl: bytes, settings: SliceSettings, *,
               timeout_s: float = SLICER_TIMEOUT_S) -> str:
    """The G-code PrusaSlicer writes for a binary STL, placed as it is on the bed
    (``--dont-arrange``: its X and Y are kept; its lowest point must be at Z = 0)."""
    executable = slicer_path()
    with tempfile.TemporaryDirectory(prefix="shadowqr-slice-") as folder:
        work = Path(folder)
        (work / "chunk.stl").write_bytes(stl)
        out = work / "chunk.gcode"
        command = [executable, "--loglevel", "1", *settings.arguments(), "--dont-arrange",
                   "--export-gcode", str(work / "chunk.stl"), "--output", str(out)]
        env = {"HOME": folder, "PATH": "/usr/bin:/bin"}
        try:
            done = subprocess.run(command, cwd=work, capture_output=True, text=True,
                                  timeout=timeout_s, env=env)
        except subprocess.TimeoutExpired:
            raise SlicerError(f"PrusaSlicer did not finish slicing within {timeout_s:g} s: "
                              "try a coarser --printer, or a smaller part") from None
        except OSError as exc:
            raise SlicerError(f"PrusaSlicer ({executable}) could not be started: "
                              f"{exc.strerror or exc}") from None
        if done.returncode != 0 or not out.is_file():
            raise SlicerError(f"PrusaSlicer could not slice the part: "
                              f"{_slicer_message(done.stdout, done.stderr)}"
                              + (" (check --slicer-config)" if settings.config else ""))
        return out.read_text(encoding="utf-8", errors="replace")

