"""A carved box goes through a real slicer (PrusaSlicer's command line): it reads as one
manifold part that needed no repair, and slices to non-empty G-code.

Needs ``prusa-slicer`` on PATH (Debian: ``apt-get install -y --no-install-recommends
prusa-slicer``); skipped otherwise.
"""
import shutil
import subprocess

import pytest
import trimesh

from shadowqr.io.meshes import mesh_bytes
from shadowqr.pipeline import embed
from conftest import box_mesh

SLICER = shutil.which("prusa-slicer")
pytestmark = pytest.mark.skipif(SLICER is None, reason="prusa-slicer is not installed")

#: Keys PrusaSlicer's --info prints only when it had to repair the mesh.
REPAIR_KEYS = ("open_edges", "degenerate_facets", "edges_fixed", "facets_removed",
               "facets_added", "facets_reversed", "backwards_edges")


def _slicer(*args, cwd, timeout=300):
    env = {"HOME": str(cwd), "PATH": "/usr/bin:/bin"}   # no user profile, no display
    return subprocess.run([SLICER, "--loglevel", "1", *args], cwd=cwd, capture_output=True,
                          text=True, timeout=timeout, env=env)


def _info(path, cwd) -> dict:
    done = _slicer("--info", str(path), cwd=cwd)
    assert done.returncode == 0, done.stderr
    info = {}
    for line in done.stdout.splitlines():
        key, sep, value = line.partition("=")
        if sep:
            info[key.strip()] = value.strip()
    assert "number_of_facets" in info, done.stdout
    return info


@pytest.fixture(scope="module")
def carved(tmp_path_factory):
    folder = tmp_path_factory.mktemp("slicer")
    result = embed(box_mesh(), "https://example.com/p/42", (0.0, 0.0, 10.0), version=2)
    paths = {}
    for ext in (".stl", ".3mf"):
        paths[ext] = folder / f"box_qr{ext}"
        paths[ext].write_bytes(mesh_bytes(result.mesh, ext))
    return folder, result.mesh, paths


@pytest.mark.parametrize("ext", [".stl", ".3mf"])
def test_slicer_reads_a_manifold_part_without_repairs(carved, ext):
    folder, mesh, paths = carved
    info = _info(paths[ext], folder)
    assert info["manifold"] == "yes", info
    assert info["number_of_parts"] == "1", info
    assert int(info["number_of_facets"]) == len(mesh.faces)
    for key in REPAIR_KEYS:
        assert int(info.get(key, "0")) == 0, (key, info)
    assert float(info["volume"]) == pytest.approx(mesh.volume, rel=1e-3)


def test_slicer_sees_an_open_mesh(tmp_path):
    """Control: the parsing above does tell a broken mesh apart."""
    box = box_mesh()
    path = tmp_path / "open.stl"
    path.write_bytes(mesh_bytes(trimesh.Trimesh(box.vertices, box.faces[1:], process=False),
                                ".stl"))
    info = _info(path, tmp_path)
    repaired = any(int(info.get(key, "0")) > 0 for key in REPAIR_KEYS)
    assert info["manifold"] == "no" or repaired, info


def test_slicer_exports_gcode(carved):
    folder, _, paths = carved
    out = folder / "box_qr.gcode"
    done = _slicer("--export-gcode", str(paths[".stl"]), "--output", str(out), cwd=folder)
    assert done.returncode == 0, done.stdout + done.stderr
    assert out.exists() and out.stat().st_size > 10_000
    text = out.read_text(errors="replace")
    moves = sum(1 for line in text.splitlines() if line.startswith("G1 "))
    assert moves > 1000
