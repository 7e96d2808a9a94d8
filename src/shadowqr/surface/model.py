"""The prepared model: a mesh loaded once per command, with what the stages ask of it.

Placement, automatic sizing, embedding, verification and previews all take a ``Model``; the
topology, the KD-tree of face centres and the surface sample are built on first use and shared.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import trimesh

from ..errors import OptionError
from ..io.meshes import load_mesh
from . import orient
from .sampling import MeshTopology

#: Random surface samples (uniform by area) behind the placement search's neighbourhood
#: statistics: they suit coarse CAD meshes with huge faces and fine scans alike.
SURFACE_SAMPLES = 20000


@dataclass(frozen=True, eq=False)
class Model:
    """A triangle mesh in millimetres (after ``scale``), prepared once.

    Build one with :func:`prepare`; every ``shadowqr`` function taking a mesh also takes a
    ``Model`` and then loads nothing.
    """

    mesh: trimesh.Trimesh
    """The mesh, scaled, coincident vertices merged, degenerate faces dropped."""
    name: str
    """The source's file name (``'<trimesh.Trimesh>'`` for an in-memory mesh)."""
    sha256: str | None
    """Digest of the source file's bytes (of the vertex and face arrays for a mesh)."""
    scale: float = 1.0
    """The factor applied to the source's coordinates."""

    @cached_property
    def topology(self) -> MeshTopology:
        return MeshTopology(self.mesh)

    @cached_property
    def arrays(self) -> SimpleNamespace:
        """Plain copies of the mesh arrays: trimesh re-hashes its arrays on every cached-property
        access, which dominates loops over many spots."""
        mesh = self.mesh
        return SimpleNamespace(
            faces=np.array(mesh.faces), vertices=np.array(mesh.vertices),
            face_adjacency=np.array(mesh.face_adjacency), area_faces=np.array(mesh.area_faces),
            edges_unique=np.array(mesh.edges_unique))

    @cached_property
    def flat(self) -> SimpleNamespace:
        """What ``orient.snap_to_surface`` reads, without trimesh's caches."""
        return SimpleNamespace(triangles=self.topology.triangles, vertices=self.arrays.vertices)

    @cached_property
    def face_tree(self):
        from scipy.spatial import cKDTree
        return cKDTree(self.topology.centers)

    @cached_property
    def surface_sample(self) -> SimpleNamespace:
        """``points`` (k, 3), ``normals`` (k, 3) and their KD-tree ``tree``: a fixed random
        sample of the surface, uniform by area."""
        from scipy.spatial import cKDTree
        points, faces = trimesh.sample.sample_surface(self.mesh, SURFACE_SAMPLES, seed=0)
        points = np.asarray(points, dtype=np.float64)
        return SimpleNamespace(points=points, tree=cKDTree(points),
                               normals=self.topology.face_normals[faces])

    @cached_property
    def lift_mm(self) -> float:
        """How far rays start off the surface so they do not hit their own face."""
        return 1e-3 * max(1.0, float(np.abs(self.mesh.bounds).max()))

    @cached_property
    def watertight(self) -> bool:
        return bool(self.mesh.is_watertight)

    def near(self, point, radius_mm: float) -> "LocalMesh":
        """The faces that may come within ``radius_mm`` of ``point``, as a small mesh (through
        the KD-tree: for many queries)."""
        reach = radius_mm + float(self.topology.radii.max())
        faces = np.sort(np.asarray(self.face_tree.query_ball_point(point, r=reach),
                                   dtype=np.int64))
        return LocalMesh(self.arrays, self.topology, faces)

    def region_normal(self, origin, seed_face: int, radius_mm: float) -> np.ndarray:
        """``orient.region_normal`` on the faces near ``origin`` only (it looks no farther
        than sqrt(5) radii; the whole-mesh graph search costs seconds on a million faces)."""
        faces = np.flatnonzero(self.topology.faces_near(origin, 2.5 * radius_mm))
        local = LocalMesh(self.arrays, self.topology, faces)
        seed = int(np.searchsorted(faces, seed_face))
        return orient.region_normal(local.mesh, origin, seed, radius_mm=radius_mm)


def prepare(source, scale: float = 1.0) -> Model:
    """The ``Model`` of ``source``: a path, a ``trimesh.Trimesh`` or a ``Model``.

    A ``Model`` is returned as it is (its ``scale`` was applied when it was prepared; another
    non-unit ``scale`` is an error).
    """
    if isinstance(source, Model):
        if scale not in (1.0, source.scale):
            raise OptionError(f"this model was prepared at scale {source.scale:g}; --scale "
                              f"{scale:g} cannot be applied again: prepare it from the file")
        return source
    mesh = load_mesh(source, scale=scale)
    name, digest = _describe_source(source)
    return Model(mesh=mesh, name=name, sha256=digest, scale=float(scale))


def _describe_source(mesh) -> tuple[str, str | None]:
    if isinstance(mesh, trimesh.Trimesh):
        data = np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes() + \
            np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes()
        return "<trimesh.Trimesh>", hashlib.sha256(data).hexdigest()
    path = Path(mesh)
    try:
        digest = hashlib.sha256(path.read_bytes()).hexdigest()
    except OSError:
        digest = None
    return path.name, digest


class LocalMesh:
    """The faces ``faces`` of a mesh, with what ``orient`` and ``sampling.SurfacePatch`` read
    from a mesh and its topology (vertex and edge ids stay global, face ids are local).

    Both answer as on the whole mesh when every face they would look at is here. One caveat:
    when a patch's boundary has several loops (holes), pieces of this subset cut off from the
    rest count as enclosed, so such a patch may be refused here and accepted on the whole mesh.
    """

    def __init__(self, arrays, topology: MeshTopology, faces: np.ndarray):
        self.faces = faces
        lookup = -np.ones(len(arrays.faces), dtype=np.int64)
        lookup[faces] = np.arange(len(faces))
        pairs = lookup[arrays.face_adjacency]
        pairs = pairs[(pairs >= 0).all(axis=1)]
        self.mesh = SimpleNamespace(
            faces=arrays.faces[faces], vertices=arrays.vertices, face_adjacency=pairs,
            triangles_center=topology.centers[faces], area_faces=arrays.area_faces[faces],
            face_normals=topology.face_normals[faces], triangles=topology.triangles[faces],
            edges_unique=arrays.edges_unique)
        topo = object.__new__(MeshTopology)
        topo.mesh = self.mesh
        topo.face_edges = topology.face_edges[faces]
        topo.open_edge = topology.open_edge
        topo.nonmanifold_edge = topology.nonmanifold_edge
        topo.triangles = topology.triangles[faces]
        topo.face_normals = topology.face_normals[faces]
        topo.centers = topology.centers[faces]
        topo.radii = topology.radii[faces]
        self.topology = topo
