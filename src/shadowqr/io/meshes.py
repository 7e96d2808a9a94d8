"""Reading and writing mesh files.

Reads STL, OBJ, PLY, OFF and 3MF through trimesh; writes STL, 3MF, OBJ and PLY by the output's
extension, through :mod:`shadowqr.io.outputs` (a temporary file and a rename). 3MF is written by our
own small writer because trimesh's archive embeds the current time, and shadowqr promises
byte-identical output for identical input.
"""
from __future__ import annotations

import io
import os
import zipfile
from pathlib import Path

import numpy as np
import trimesh

from ..errors import InputError, OptionError
from .outputs import atomic_write_bytes, check_folder, folder_of

READ_EXTENSIONS = (".stl", ".obj", ".ply", ".off", ".3mf", ".glb", ".gltf")
WRITE_EXTENSIONS = (".stl", ".3mf", ".obj", ".ply")


def load_mesh(source, scale: float = 1.0) -> trimesh.Trimesh:
    """Load a triangle mesh from a path (or take a ``trimesh.Trimesh``), scaled by ``scale``.

    Parameters
    ----------
    source : str, os.PathLike or trimesh.Trimesh
    scale : float
        Factor applied to every coordinate first (for models not drawn in millimetres).

    Returns
    -------
    trimesh.Trimesh
        A new mesh with coincident vertices merged; the input object is never modified.

    Raises
    ------
    InputError
        Missing, unreadable or non-mesh file, empty mesh, non-finite coordinates.
    """
    if not np.isfinite(scale) or scale <= 0:
        raise OptionError(f"--scale must be a positive number, got {scale}")
    if isinstance(source, trimesh.Trimesh):
        mesh = trimesh.Trimesh(vertices=np.array(source.vertices, dtype=np.float64),
                               faces=np.array(source.faces, dtype=np.int64), process=False)
        name = "mesh"
    elif isinstance(source, (str, os.PathLike)):
        path = Path(source)
        name = path.name
        if not path.exists():
            raise InputError(f"input file not found: {path}; check the path")
        if not path.is_file():
            raise InputError(f"input is not a file: {path}; give a mesh file (STL, OBJ, PLY, OFF, 3MF)")
        if path.suffix.lower() not in READ_EXTENSIONS:
            raise InputError(f"cannot read '{path.suffix}' files: {path}; "
                             f"use one of {', '.join(READ_EXTENSIONS)}")
        try:
            with open(path, "rb") as handle:
                data = handle.read()
        except OSError as exc:
            raise InputError(f"cannot read {path}: {exc.strerror}; check its permissions") from None
        _check_format(path, data)
        try:
            loaded = trimesh.load(io.BytesIO(data), file_type=path.suffix.lower()[1:],
                                  force="mesh", process=False)
        except Exception as exc:  # trimesh raises many types for garbage input
            raise InputError(f"{path} is not a readable mesh ({type(exc).__name__}); "
                             "export it again as STL, OBJ, PLY, OFF or 3MF") from None
        if not isinstance(loaded, trimesh.Trimesh):
            raise InputError(f"{path} holds no triangle mesh; export the model as a triangle mesh")
        mesh = loaded
    else:
        raise InputError(f"the mesh must be a file path or a trimesh.Trimesh, got "
                         f"{type(source).__name__}")
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    if len(faces) == 0 or len(vertices) < 3:
        raise InputError(f"{name} is an empty mesh (no triangles); check the export")
    if not np.all(np.isfinite(vertices)):
        raise InputError(f"{name} has NaN or infinite vertex coordinates; repair the mesh "
                         "(e.g. in your CAD tool) and export it again")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise InputError(f"{name} has faces that point to missing vertices; repair the mesh")
    vertices = vertices * float(scale)
    out = trimesh.Trimesh(vertices=vertices, faces=faces, process=True, validate=False)
    # Drop degenerate and duplicate faces so adjacency is meaningful; keeps vertex positions.
    keep = out.nondegenerate_faces() & out.unique_faces()
    if not keep.all():
        out.update_faces(keep)
        out.remove_unreferenced_vertices()
    if len(out.faces) == 0:
        raise InputError(f"{name} has only degenerate triangles; check the export")
    if out.area <= 0:
        raise InputError(f"{name} has no surface area; check the export")
    return out


def _binary_stl(data: bytes) -> bool:
    """80-byte header, a little-endian triangle count, 50 bytes a triangle."""
    return len(data) >= 84 and len(data) == 84 + 50 * int.from_bytes(data[80:84], "little")


def _first_word(data: bytes) -> bytes:
    words = data[:512].split()
    return words[0] if words else b""


#: What a file of each extension starts with (or is), and how to say it is not one.
_SIGNATURES = {
    ".stl": (lambda d: _binary_stl(d) or d.lstrip()[:5].lower() == b"solid",
             "an STL file (a binary STL is 84 + 50 bytes a triangle long, an ASCII STL starts "
             "with 'solid')"),
    ".obj": (lambda d: any(line.lstrip().startswith(b"v ") for line in d.splitlines()),
             "an OBJ file (it has no 'v x y z' vertex lines)"),
    ".ply": (lambda d: d[:3] == b"ply", "a PLY file (it does not start with 'ply')"),
    ".off": (lambda d: _first_word(d).endswith(b"OFF"),
             "an OFF file (it does not start with 'OFF')"),
    ".3mf": (lambda d: d[:4] == b"PK\x03\x04", "a 3MF file (3MF is a zip archive)"),
    ".glb": (lambda d: d[:4] == b"glTF", "a GLB file"),
    ".gltf": (lambda d: d.lstrip()[:1] == b"{", "a glTF file (glTF is JSON)"),
}


def looks_like(data: bytes, ext: str) -> bool:
    """``data`` starts as a file of extension ``ext`` (``'.stl'``...) does."""
    return bool(_SIGNATURES[ext.lower()][0](data))


def _check_format(path: Path, data: bytes) -> None:
    """Refuse a file whose content is not what its extension says (a text file named .stl
    would otherwise read as an empty mesh)."""
    looks_right, what = _SIGNATURES[path.suffix.lower()]
    if not looks_right(data):
        raise InputError(f"{path} is not a readable mesh: it is not {what}; export the model "
                         "again as STL, OBJ, PLY, OFF or 3MF")


def check_output_path(path) -> Path:
    """Validate an output path before any work is done.

    Raises
    ------
    OptionError
        Unknown extension, missing or read-only folder.
    """
    path = Path(path)
    if path.suffix.lower() not in WRITE_EXTENSIONS:
        raise OptionError(f"cannot write '{path.suffix or path.name}': the output must end in "
                          f"{', '.join(WRITE_EXTENSIONS)}")
    if path.exists() and path.is_dir():
        raise OptionError(f"output {path} is a folder; give a file name")
    check_folder(folder_of(path))
    return path


def mesh_bytes(mesh: trimesh.Trimesh, extension: str) -> bytes:
    """Serialise ``mesh`` in the format of ``extension`` ('.stl', '.3mf', '.obj', '.ply')."""
    extension = extension.lower()
    if extension == ".3mf":
        return _three_mf_bytes(np.asarray(mesh.vertices), np.asarray(mesh.faces))
    if extension not in WRITE_EXTENSIONS:
        raise OptionError(f"cannot write '{extension}' files; use {', '.join(WRITE_EXTENSIONS)}")
    data = mesh.export(file_type=extension[1:])
    return data.encode() if isinstance(data, str) else bytes(data)


def save_mesh(mesh: trimesh.Trimesh, path) -> Path:
    """Write ``mesh`` to ``path`` atomically, in the format of its extension."""
    path = Path(path)
    atomic_write_bytes(path, mesh_bytes(mesh, path.suffix))
    return path


_FIXED_TIME = (2020, 1, 1, 0, 0, 0)


def _three_mf_bytes(vertices: np.ndarray, faces: np.ndarray) -> bytes:
    """A minimal, valid 3MF package (3MF Core Specification 1.3, units millimetre)."""
    vertex_xml = "".join(f'<vertex x="{x:.6f}" y="{y:.6f}" z="{z:.6f}"/>'
                         for x, y, z in np.asarray(vertices, dtype=np.float64))
    face_xml = "".join(f'<triangle v1="{a}" v2="{b}" v3="{c}"/>'
                       for a, b, c in np.asarray(faces, dtype=np.int64))
    model = ('<?xml version="1.0" encoding="UTF-8"?>\n'
             '<model unit="millimeter" xml:lang="en-US" '
             'xmlns="http://schemas.microsoft.com/3dmanufacturing/core/2015/02">'
             '<resources><object id="1" type="model"><mesh>'
             f'<vertices>{vertex_xml}</vertices><triangles>{face_xml}</triangles>'
             '</mesh></object></resources><build><item objectid="1"/></build></model>')
    content_types = ('<?xml version="1.0" encoding="UTF-8"?>\n'
                     '<Types xmlns="http://schemas.openxmlformats.org/package/2006/content-types">'
                     '<Default Extension="rels" '
                     'ContentType="application/vnd.openxmlformats-package.relationships+xml"/>'
                     '<Default Extension="model" '
                     'ContentType="application/vnd.ms-package.3dmanufacturing-3dmodel+xml"/>'
                     '</Types>')
    rels = ('<?xml version="1.0" encoding="UTF-8"?>\n'
            '<Relationships xmlns="http://schemas.openxmlformats.org/package/2006/relationships">'
            '<Relationship Target="/3D/3dmodel.model" Id="rel0" '
            'Type="http://schemas.microsoft.com/3dmanufacturing/2013/01/3dmodel"/>'
            '</Relationships>')
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        for name, text in (("[Content_Types].xml", content_types), ("_rels/.rels", rels),
                           ("3D/3dmodel.model", model)):
            info = zipfile.ZipInfo(name, date_time=_FIXED_TIME)
            info.compress_type = zipfile.ZIP_DEFLATED
            archive.writestr(info, text)
    return buffer.getvalue()
