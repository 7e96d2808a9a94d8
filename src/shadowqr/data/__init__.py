"""The bundled data: the Stanford bunny (``bunny.ply``, see ``SOURCES.md``) and the demo's
request on it, which ``shadowqr demo``, the browser app and the benchmarks share."""
from __future__ import annotations

from importlib import resources
from pathlib import Path

#: The demo's payload, spot (on the bunny's back) and code settings.
DEMO_TEXT = "https://example.com/shadowqr"
DEMO_AT = (1.6, -25.3, 123.8)
DEMO_OPTIONS = dict(module_size_mm=1.2, ecc="L", version=2)


def bundled_model() -> Path:
    """The bundled bunny's file (200 mm tall, in millimetres)."""
    return Path(str(resources.files("shadowqr") / "data" / "bunny.ply"))
