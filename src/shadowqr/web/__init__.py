"""The browser app (``shadowqr serve``, the ``web`` extra): an HTTP API over the library and a
three.js page served by the same process. See docs/web.md."""
from .app import Settings, create_app

__all__ = ["Settings", "create_app"]
