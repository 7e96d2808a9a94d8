"""shadowqr: embed QR codes into 3D-printable meshes that read under a directional light.

>>> import shadowqr, trimesh
>>> result = shadowqr.embed(trimesh.creation.box((80, 80, 20)), "hello", at=(0, 0, 10))
>>> result.mesh.is_watertight, result.report["metrics"]["decoded"]
(True, True)
"""
from ._version import __version__
from .config import Options  # noqa: E402
from .errors import ShadowQRError, UserError  # noqa: E402
from .pipeline import embed  # noqa: E402
from .datatypes import EmbedResult  # noqa: E402
# The function takes its subpackage's name here: ``from shadowqr.batch import payloads`` works.
from .batch import batch  # noqa: E402

__all__ = ["embed", "batch", "Options", "EmbedResult", "ShadowQRError", "UserError",
           "__version__"]
