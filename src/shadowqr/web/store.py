"""Uploaded meshes and what the app computes once per mesh: the prepared Model, the mesh the
viewer shows, and the ranked spots.

A mesh is named by the digest of its bytes, so the same file uploaded twice is one mesh. The
client's file name is kept for display only: the stored file's name comes from the format the
bytes turned out to be (``mesh.stl``, ``mesh.ply``...), never from the client.
"""
from __future__ import annotations

import hashlib
import shutil
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field, replace
from pathlib import Path

from ..data import bundled_model
from ..config import AUTO_MIN_MODULE_MM, Options
from ..errors import InputError, UserError
from ..io.meshes import looks_like, mesh_bytes
from ..io.outputs import atomic_write_bytes
from ..surface.model import Model, prepare

#: Formats a browser may upload, in the order their signatures are tried: the ones with a
#: magic number first, OBJ (any line starting 'v ') last, as binary data can contain one.
UPLOAD_FORMATS = (".ply", ".3mf", ".glb", ".off", ".stl", ".obj")
#: The id of the bundled Stanford bunny.
BUNDLED_ID = "bunny"


class TooLargeError(InputError):
    """An upload over the server's size limit (HTTP 413)."""


class NotFoundError(UserError):
    """An id the server does not know (HTTP 404): never given out, or expired."""


def sniff_format(data: bytes) -> str:
    """The mesh format of ``data`` by its content (``'.stl'``, ``'.ply'``...), whatever the
    file was called; InputError for anything else."""
    for ext in UPLOAD_FORMATS:
        if looks_like(data, ext):
            return ext
    raise InputError("the upload is not a mesh file (not STL, OBJ, PLY, OFF or 3MF by its "
                     "content); export the model again as STL, OBJ, PLY or 3MF")


@dataclass
class StoredMesh:
    """One mesh the server holds."""

    id: str
    name: str
    """The client's file name, for display and download names only."""
    path: Path
    size_bytes: int
    used: float = field(default_factory=time.monotonic)
    models: dict = field(default_factory=dict)
    """scale -> Model."""
    display: dict = field(default_factory=dict)
    """scale -> binary STL bytes for the viewer."""
    spots: OrderedDict = field(default_factory=OrderedDict)
    """search key -> (spots, seconds)."""
    lock: threading.Lock = field(default_factory=threading.Lock)
    searching: threading.Lock = field(default_factory=threading.Lock)
    """Held during a spot search: the same search asked twice at once runs once."""

    def describe(self, scale: float = 1.0) -> dict:
        mesh = self.models[scale].mesh
        low, high = mesh.bounds
        return {"id": self.id, "name": self.name, "faces": int(len(mesh.faces)),
                "bounds_mm": [[float(c) for c in low], [float(c) for c in high]],
                "watertight": bool(mesh.is_watertight), "scale": scale}


class MeshStore:
    """The meshes of one app: files under ``root``, at most ``max_meshes`` uploads (the least
    recently used one goes first), each dropped ``ttl_s`` seconds after its last use."""

    def __init__(self, root: Path, max_bytes: int, *, max_meshes: int = 16,
                 ttl_s: float = 3600.0, spots_cached: int = 8, max_faces: int = 2_000_000):
        self.root = Path(root)
        self.max_bytes = int(max_bytes)
        self.max_faces = int(max_faces)
        self.max_meshes = int(max_meshes)
        self.ttl_s = float(ttl_s)
        self.spots_cached = int(spots_cached)
        self._meshes: OrderedDict[str, StoredMesh] = OrderedDict()
        self._lock = threading.Lock()

    def add(self, data: bytes, name: str) -> StoredMesh:
        """Store an upload after checking it by content: it must be a mesh trimesh reads."""
        if len(data) > self.max_bytes:
            raise TooLargeError(
                f"the upload is {len(data) / 2**20:.1f} MB, over this server's "
                f"{self.max_bytes / 2**20:g} MB limit; simplify the mesh or restart shadowqr "
                "serve with a larger --max-upload-mb")
        ext = sniff_format(data)
        mesh_id = hashlib.sha256(data).hexdigest()[:16]
        with self._lock:
            known = self._meshes.get(mesh_id)
        if known is not None:
            return self._touch(known)
        folder = self.root / "meshes" / mesh_id
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / f"mesh{ext}"
        atomic_write_bytes(path, data)
        stored = StoredMesh(id=mesh_id, name=_display_name(name, ext), path=path,
                            size_bytes=len(data))
        try:
            self.model(stored)
        except UserError as exc:
            shutil.rmtree(folder, ignore_errors=True)
            raise type(exc)(str(exc).replace(str(path), stored.name)) from None
        with self._lock:
            self._meshes[mesh_id] = stored
        self.expire()
        return stored

    def add_bundled(self) -> StoredMesh:
        """The bundled bunny (never expires)."""
        with self._lock:
            known = self._meshes.get(BUNDLED_ID)
        if known is not None:
            return self._touch(known)
        path = bundled_model()
        stored = StoredMesh(id=BUNDLED_ID, name=path.name, path=path,
                            size_bytes=path.stat().st_size)
        self.model(stored)
        with self._lock:
            self._meshes.setdefault(BUNDLED_ID, stored)
            return self._meshes[BUNDLED_ID]

    def get(self, mesh_id: str) -> StoredMesh:
        with self._lock:
            stored = self._meshes.get(mesh_id)
        if stored is None:
            raise NotFoundError(f"no mesh with id {mesh_id!r} on this server (it may have "
                                "expired); upload it again")
        return self._touch(stored)

    def model(self, stored: StoredMesh, scale: float = 1.0) -> Model:
        """The prepared Model at ``scale``, built once."""
        scale = float(scale)
        if not 0 < scale < float("inf"):
            raise InputError(f"--scale must be a positive number, got {scale:g}")
        with stored.lock:
            if scale not in stored.models:
                model = prepare(stored.path, scale)
                faces = len(model.mesh.faces)
                if faces > self.max_faces:
                    raise TooLargeError(
                        f"the mesh has {faces:,} triangles, over this server's limit of "
                        f"{self.max_faces:,}; simplify (decimate) it, or restart shadowqr "
                        "serve with a larger --max-faces")
                stored.models[scale] = model
            return stored.models[scale]

    def display_stl(self, stored: StoredMesh, scale: float = 1.0) -> bytes:
        """Binary STL of the prepared mesh: what the spots and the jobs see, in mm."""
        model = self.model(stored, scale)
        with stored.lock:
            if scale not in stored.display:
                stored.display[scale] = mesh_bytes(model.mesh, ".stl")
            return stored.display[scale]

    def spots(self, stored: StoredMesh, text: str, options: Options, count: int,
              module_size_auto: bool = False) -> tuple[list, float]:
        """``placement.find_spots`` for this mesh (cached per text and options), and the
        seconds the search took. With ``module_size_auto`` spots are ranked for the smallest
        automatic size, as ``shadowqr place --module-size auto`` ranks them."""
        from ..placement import find_spots

        if module_size_auto:
            options = replace(options, module_size_mm=AUTO_MIN_MODULE_MM)
        key = (text, repr(options), int(count))
        with stored.searching:
            with stored.lock:
                if key in stored.spots:
                    stored.spots.move_to_end(key)
                    return stored.spots[key]
            model = self.model(stored, options.scale)
            started = time.perf_counter()
            found = find_spots(model, text, options=options, count=count, seed=options.seed)
            answer = (found, time.perf_counter() - started)
            with stored.lock:
                stored.spots[key] = answer
                while len(stored.spots) > self.spots_cached:
                    stored.spots.popitem(last=False)
            return answer

    def expire(self, now: float | None = None) -> None:
        """Drop the uploads unused for ``ttl_s`` and the oldest beyond ``max_meshes``."""
        now = time.monotonic() if now is None else now
        with self._lock:
            uploads = [m for m in self._meshes.values() if m.id != BUNDLED_ID]
            stale = [m for m in uploads if now - m.used > self.ttl_s]
            stale += uploads[:max(0, len(uploads) - len(stale) - self.max_meshes)]
            for stored in stale:
                self._meshes.pop(stored.id, None)
        for stored in stale:
            shutil.rmtree(stored.path.parent, ignore_errors=True)

    def _touch(self, stored: StoredMesh) -> StoredMesh:
        with self._lock:
            stored.used = time.monotonic()
            if stored.id in self._meshes:
                self._meshes.move_to_end(stored.id)
        return stored


def _display_name(name: str, ext: str) -> str:
    """The client's file name without any folder part, for display; ``mesh.ext`` if none."""
    base = str(name or "").replace("\\", "/").rsplit("/", 1)[-1].strip()
    return base[:120] if base else f"mesh{ext}"
