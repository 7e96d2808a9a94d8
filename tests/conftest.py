"""Shared fixtures: test meshes live in data/ at the repository root (copied from shared/meshes
with attribution)
or are generated here; nothing is read from outside the repository."""
from __future__ import annotations

from importlib import resources
from pathlib import Path

import pytest
import trimesh

DATA = Path(__file__).resolve().parents[1] / "data"


def bunny_path() -> Path:
    return Path(str(resources.files("shadowqr") / "data" / "bunny.ply"))


def box_mesh(size=(80.0, 80.0, 20.0)) -> trimesh.Trimesh:
    return trimesh.creation.box(size)


def smooth_sphere(radius: float = 40.0) -> trimesh.Trimesh:
    return trimesh.creation.icosphere(subdivisions=6, radius=radius)


@pytest.fixture(scope="session")
def data_dir() -> Path:
    return DATA
