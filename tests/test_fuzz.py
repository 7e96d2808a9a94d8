"""Fuzzing ``shadowqr embed`` through the CLI: random meshes (boxes, spheres, cylinders,
subdivided shapes, scaled, with vertex noise, or garbage), random points (on and off the
surface) and random options. The only allowed outcomes are exit 0 with a valid output mesh (a
clean solid when the input was one) or exit 2 with one ``shadowqr: error:`` line and no file
written.

Hypothesis draws one seed a case; the case is built from it with numpy, because hypothesis'
own value distributions favour the first and boundary values, which with 25 examples would
mostly repeat the same early option error. A failure prints the seed and the command line.
"""
import contextlib
import io
import json
import tempfile
from pathlib import Path

import numpy as np
import pytest
import trimesh
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from shadowqr.cli import main
from shadowqr.io.meshes import mesh_bytes
from shadowqr.carving.printability import check_mesh

#: (shape, weight); the last four are not meshes.
SHAPES = {"box": 4, "sphere": 2, "subdivided-box": 2, "cylinder": 1, "garbage": 1,
          "truncated": 1, "bad-index": 1, "nan": 1}
#: Valid option values (None = the default) ...
VALID = {
    "--version": [None, None, "2", "3"],
    "--ecc": [None, "L", "M", "Q", "H"],
    "--module-size": [None, "1.0", "1.5", "2.0"],
    "--light-elevation": [None, "auto", "30"],
    "--light-azimuth": [None, None, "0", "137.5"],
    "--rotate": [None, None, "90", "180"],
    "--method": [None, "initial"],
    "--scale": [None, None, "0.5", "2"],
}
#: ... and, in one case out of four, one bad one (argparse: the last occurrence wins).
BROKEN = [("--module-size", "0"), ("--module-size", "-1"), ("--light-elevation", "95"),
          ("--light-elevation", "0"), ("--version", "41"), ("--rotate", "45"), ("--scale", "0"),
          ("--text", "y" * 3000), ("--mask", "8")]


def _obj_text(vertices, faces) -> str:
    return ("".join(f"v {x!r} {y!r} {z!r}\n" for x, y, z in vertices)
            + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in faces))


def make_case(seed: int):
    """(file name, bytes, input mesh or None, point, extra argv, output extension)."""
    rng = np.random.default_rng(seed)
    names = list(SHAPES)
    weights = np.array([SHAPES[n] for n in names], dtype=float)
    shape = str(rng.choice(names, p=weights / weights.sum()))
    ext = str(rng.choice([".stl", ".obj", ".ply", ".off"]))
    size = float(rng.uniform(5.0, 120.0))
    mesh = None
    if shape == "garbage":
        data = rng.bytes(int(rng.integers(0, 2000)))
    else:
        if shape == "sphere":
            mesh = trimesh.creation.icosphere(subdivisions=int(rng.integers(2, 5)),
                                              radius=0.5 * size)
        elif shape == "cylinder":
            mesh = trimesh.creation.cylinder(radius=0.5 * size,
                                             height=size * rng.uniform(0.2, 2.0),
                                             sections=int(rng.integers(8, 97)))
        else:
            mesh = trimesh.creation.box([size, size * rng.uniform(0.3, 1.5),
                                         size * rng.uniform(0.1, 1.0)])
            if shape == "subdivided-box":
                for _ in range(int(rng.integers(1, 4))):
                    mesh = mesh.subdivide()
        noise = float(rng.choice([0.0, 0.0, 0.01, 0.2]))
        if noise:
            mesh = trimesh.Trimesh(mesh.vertices + rng.normal(0.0, noise, mesh.vertices.shape),
                                   mesh.faces)
        if shape == "truncated":
            ext = ".stl"
            full = mesh_bytes(mesh, ".stl")
            data = full[:int(rng.integers(0, len(full)))]
            mesh = None
        elif shape == "bad-index":
            ext = ".obj"
            data = (_obj_text(mesh.vertices, mesh.faces)
                    + f"f 1 2 {len(mesh.vertices) + 5}\n").encode()
            mesh = None
        elif shape == "nan":
            ext = ".obj"
            vertices = mesh.vertices.copy()
            vertices[int(rng.integers(len(vertices))), int(rng.integers(3))] = \
                rng.choice([np.nan, np.inf, -np.inf])
            data = _obj_text(vertices, mesh.faces).encode()
            mesh = None
        else:
            exported = mesh.export(file_type=ext[1:])
            data = exported.encode() if isinstance(exported, str) else bytes(exported)
    if mesh is not None:
        # A random face's centre, pushed off along its normal by a random amount.
        face = int(rng.integers(len(mesh.faces)))
        offset = float(rng.choice([0.0, 0.0, 0.0, 0.3, -0.3, 5.0, 100.0]))
        point = mesh.triangles_center[face] + offset * mesh.face_normals[face]
    else:
        point = rng.uniform(-10, 10, 3)
    scale = None
    extra = []
    for key, values in VALID.items():
        value = values[int(rng.integers(len(values)))]
        if value is not None:
            extra += [key, value]
            if key == "--scale":
                scale = float(value)
    if scale is not None:
        point = np.asarray(point) * scale
    extra += ["--text", str(rng.choice(["hello", "https://example.com/p/42"]))]
    if rng.random() < 0.25:
        extra += list(BROKEN[int(rng.integers(len(BROKEN)))])
    out_ext = str(rng.choice([".stl", ".3mf", ".ply", ".obj"]))
    return f"in{ext}", data, mesh, tuple(float(c) for c in point), extra, out_ext


def _run(argv):
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            code = main(argv)
        except SystemExit as exc:   # argparse
            code = exc.code
    return code, err.getvalue()


@pytest.mark.slow
@settings(max_examples=25, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2 ** 32 - 1))
def test_embed_fuzz(seed):
    name, data, mesh, point, extra, out_ext = make_case(seed)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        (tmp / name).write_bytes(data)
        out = tmp / "out"
        out.mkdir()
        output = out / f"o{out_ext}"
        # "--at=" form: argparse takes "-2.5,0,1" for an option (see test_bad_input).
        argv = ["embed", str(tmp / name), "-o", str(output),
                "--at=" + ",".join(f"{c!r}" for c in point), *extra]
        where = f"seed {seed}: shadowqr {' '.join(argv[:5])} ... {' '.join(extra)[:200]}"
        code, err = _run(argv)
        assert "Traceback" not in err, (where, err)
        event("exit 0" if code == 0 else
              "exit 2: " + " ".join(err.replace(str(tmp) + "/", "").split()[2:6]))
        if code == 0:
            assert output.exists(), (where, err)
            report = json.loads((out / "o.stl.report.json").read_text())
            assert report["metrics"]["decoded"] is True
            loaded = trimesh.load(output, force="mesh")
            assert len(loaded.faces) > 0
            if check_mesh(mesh, input_watertight=True)["ok"]:
                check = check_mesh(loaded, input_watertight=True)
                assert check["ok"], (where, check)
        else:
            assert code == 2, (where, err)
            lines = err.strip().splitlines()
            assert len(lines) == 1 and lines[0].startswith("shadowqr: error: "), (where, err)
            assert sorted(p.name for p in out.iterdir()) == [], (where, "a file was written")
