"""Shared fixtures: test meshes live in data/ at the repository root (copied from shared/meshes
with attribution) or are generated here; nothing is read from outside the repository.

Session-scoped meshes are shared by every test that asks for them: pass them to the library
(which copies its input) or read them, and take a ``.copy()`` before changing one. The library
is imported inside the fixtures, so collecting a test file never needs more of it than the file."""
from __future__ import annotations

from importlib import resources
from pathlib import Path

import pytest
import trimesh

DATA = Path(__file__).resolve().parents[1] / "data"
#: The text carved on ``carved_box`` (test_cli_verify and test_sweep check it as PAYLOAD).
SHORT_PAYLOAD = "hello"


def bunny_path() -> Path:
    return Path(str(resources.files("shadowqr") / "data" / "bunny.ply"))


def box_mesh(size=(80.0, 80.0, 20.0)) -> trimesh.Trimesh:
    return trimesh.creation.box(size)


def smooth_sphere(radius: float = 40.0) -> trimesh.Trimesh:
    return trimesh.creation.icosphere(subdivisions=6, radius=radius)


@pytest.fixture(scope="session")
def data_dir() -> Path:
    return DATA


@pytest.fixture(scope="session")
def flat_box() -> trimesh.Trimesh:
    """The 80 x 80 x 20 mm box, centred on the origin (top face at z = 10)."""
    return box_mesh()


@pytest.fixture(scope="session")
def bunny() -> trimesh.Trimesh:
    """The bundled Stanford bunny as the command line loads it."""
    from shadowqr.io.meshes import load_mesh

    return load_mesh(bunny_path())


@pytest.fixture(scope="session")
def carved_box(flat_box):
    """The box carved with ``SHORT_PAYLOAD`` (version 2, default options) on its top face: the
    embed result the verify and sweep tests check."""
    from shadowqr.pipeline import embed

    return embed(flat_box, SHORT_PAYLOAD, (0.0, 0.0, 10.0), version=2)
