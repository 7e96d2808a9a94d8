"""Bad input to ``shadowqr embed``: every case exits 2 with ONE line on stderr,
``shadowqr: error: ...``, naming the problem; no traceback, no output file (and an existing
output file is left as it was). Meshes that are open or non-manifold but sound where the code
goes are carved, with a warning."""
import json
import os
import struct

import numpy as np
import pytest
import trimesh

from shadowqr.cli import main
from shadowqr.errors import UserError
from conftest import box_mesh

TEXT = ["--text", "hello"]
LONG = "x" * 200


def _write_box(path, size=(80.0, 80.0, 20.0)):
    path.write_bytes(box_mesh(size).export(file_type="stl"))
    return path


def _sheet(path):
    plane = trimesh.Trimesh([[-40, -40, 0], [40, -40, 0], [40, 40, 0], [-40, 40, 0]],
                            [[0, 1, 2], [0, 2, 3]])
    for _ in range(4):
        plane = plane.subdivide()
    path.write_bytes(plane.export(file_type="stl"))
    return path


# Each case: (id, make(tmp) -> argv tail after "embed", keyword that must be in the message).
# ``make`` writes its input files into ``tmp``; the output goes to ``tmp / "out"``.


def _box_args(tmp, *extra, at="0,0,10", output="out/o.stl"):
    return [str(_write_box(tmp / "box.stl")), "-o", str(tmp / output), *TEXT, "--at", at,
            *extra]


def _file_args(tmp, name, data, at="0,0,0", *extra):
    path = tmp / name
    path.write_bytes(data if isinstance(data, bytes) else data.encode())
    return [str(path), "-o", str(tmp / "out/o.stl"), *TEXT, "--at", at, *extra]


def _empty_binary_stl() -> bytes:
    return b"\0" * 80 + struct.pack("<I", 0)


def _ascii_stl(vertices) -> str:
    body = "".join(f"vertex {x} {y} {z}\n" for x, y, z in vertices)
    return f"solid t\nfacet normal 0 0 1\nouter loop\n{body}endloop\nendfacet\nendsolid t\n"


CASES = [
    ("missing-file", lambda t: [str(t / "nope.stl"), "-o", str(t / "out/o.stl"), *TEXT,
                                "--at", "0,0,0"], "not found"),
    ("input-is-a-folder", lambda t: [str(t), "-o", str(t / "out/o.stl"), *TEXT, "--at", "0,0,0"],
     "not a file"),
    ("unknown-extension", lambda t: _file_args(t, "model.txt", "solid\n"), "cannot read"),
    ("random-bytes-stl", lambda t: _file_args(t, "random.stl",
                                              np.random.default_rng(1).bytes(3000)),
     "not a readable mesh"),
    ("garbage-obj", lambda t: _file_args(t, "garbage.obj", "this is not\nan obj\nv a b c\nf x y\n"),
     "not a readable mesh"),
    ("empty-ascii-stl", lambda t: _file_args(t, "empty.stl", "solid e\nendsolid e\n"), "empty"),
    ("empty-binary-stl", lambda t: _file_args(t, "empty.stl", _empty_binary_stl()), "empty"),
    ("obj-without-faces", lambda t: _file_args(t, "points.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\n"),
     "empty"),
    ("degenerate-triangles-only", lambda t: _file_args(
        t, "flat.obj", "v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n"), "degenerate"),
    # A single (huge) triangle: an open sheet with no volume. The region is flat and inside
    # the triangle, but the triangle's own boundary is the mesh boundary: refused (see report).
    ("single-triangle", lambda t: _file_args(
        t, "tri.obj", "v -200 -200 0\nv 200 -200 0\nv 0 200 0\nf 1 2 3\n", "0,0,0",
        "--version", "1"), "hole"),
    ("nan-ascii-stl", lambda t: _file_args(t, "nan.stl", _ascii_stl([(0, 0, 0), ("nan", 0, 0),
                                                                      (0, 1, 0)])), "NaN"),
    ("inf-obj", lambda t: _file_args(t, "inf.obj", "v 0 0 0\nv inf 0 0\nv 0 1 0\nf 1 2 3\n"),
     "infinite"),
    ("point-off-surface", lambda t: _box_args(t, at="0,0,50"), "from the surface"),
    ("point-nan", lambda t: _box_args(t, at="nan,0,10"), "--at"),
    # A code larger than the surface under it: its size, the room there, and what would fit.
    ("region-over-boundary", lambda t: [str(_write_box(t / "small.stl", (10, 10, 10))), "-o",
                                        str(t / "out/o.stl"), *TEXT, "--at", "0,0,5",
                                        "--version", "2"], "within a square of"),
    ("region-over-corner", lambda t: _box_args(t, "--version", "2", at="39,39,10"),
     "does not fit"),
    ("region-over-edge", lambda t: _box_args(t, "--version", "2", at="35,0,10"), "does not fit"),
    ("code-far-larger-than-part", lambda t: _box_args(t, "--module-size", "50"),
     "--module-size 2"),
    ("face-too-small", lambda t: [str(_write_box(t / "cube.stl", (20, 20, 20))), "-o",
                                  str(t / "out/o.stl"), *TEXT, "--at", "0,0,10"],
     "no code holding this text fits"),
    ("sphere-too-small", lambda t: _file_args(
        t, "ball.stl", trimesh.creation.icosphere(subdivisions=5, radius=15).export(
            file_type="stl"), "0,0,15", "--version", "3"), "turns away"),
    ("region-folds-over", lambda t: _file_args(
        t, "ball.stl", trimesh.creation.icosphere(subdivisions=5, radius=30).export(
            file_type="stl"), "0,0,30", "--version", "3"), "does not fit"),
    ("payload-too-long", lambda t: [*_box_args(t)[:3],
                                    "--text", LONG, "--at", "0,0,10", "--version", "2",
                                    "--ecc", "H"], "--version 15"),
    ("payload-too-long-for-any-version", lambda t: [*_box_args(t)[:3], "--text", "x" * 3000,
                                                    "--at", "0,0,10"], "2953 / 2331"),
    ("payload-fits-only-at-lower-ecc", lambda t: [*_box_args(t)[:3], "--text", "x" * 2500,
                                                  "--at", "0,0,10"], "--ecc L"),
    ("text-file-named-stl", lambda t: _file_args(t, "notes.stl", "shopping list\nmilk\n"),
     "not an STL file"),
    ("text-file-named-obj", lambda t: _file_args(t, "notes.obj", "shopping list\nmilk\n"),
     "not an OBJ file"),
    ("text-file-named-ply", lambda t: _file_args(t, "notes.ply", "shopping list\n"),
     "not a PLY file"),
    ("text-file-named-3mf", lambda t: _file_args(t, "notes.3mf", "shopping list\n"),
     "not a 3MF file"),
    ("empty-text", lambda t: [*_box_args(t)[:3], "--text", "", "--at", "0,0,10"], "--text"),
    ("module-size-0", lambda t: _box_args(t, "--module-size", "0"), "--module-size"),
    ("module-size-negative", lambda t: _box_args(t, "--module-size", "-1.5"), "--module-size"),
    ("module-size-nan", lambda t: _box_args(t, "--module-size", "nan"), "--module-size"),
    ("module-size-below-min-feature",
     lambda t: _box_args(t, "--module-size", "0.3", "--min-feature", "0.5"), "--min-feature"),
    ("light-elevation-0", lambda t: _box_args(t, "--light-elevation", "0"), "--light-elevation"),
    ("light-elevation-90", lambda t: _box_args(t, "--light-elevation", "90"),
     "--light-elevation"),
    ("light-elevation-neg5", lambda t: _box_args(t, "--light-elevation", "-5"),
     "--light-elevation"),
    ("light-elevation-95", lambda t: _box_args(t, "--light-elevation", "95"),
     "between 0 and 90 degrees"),
    ("light-elevation-text", lambda t: _box_args(t, "--light-elevation", "high"),
     "--light-elevation"),
    ("light-azimuth-nan", lambda t: _box_args(t, "--light-azimuth", "nan"), "--light-azimuth"),
    ("tilt-tolerance-40", lambda t: _box_args(t, "--tilt-tolerance", "40"), "--tilt-tolerance"),
    ("scale-0", lambda t: _box_args(t, "--scale", "0"), "--scale"),
    ("scale-inf", lambda t: _box_args(t, "--scale", "inf"), "--scale"),
    ("mask-out-of-range", lambda t: _box_args(t, "--mask", "9"), "mask"),
    ("alpha-out-of-range", lambda t: _box_args(t, "--alpha", "1.5"), "--alpha"),
    ("beta-negative", lambda t: _box_args(t, "--beta", "-0.1"), "--beta"),
    ("ecc-budget-out-of-range", lambda t: _box_args(t, "--ecc-budget", "2"), "--ecc-budget"),
    ("alpha-text", lambda t: _box_args(t, "--alpha", "high"), "--alpha"),
    ("version-0", lambda t: _box_args(t, "--version", "0"), "--version"),
    ("output-missing-folder", lambda t: _box_args(t, output="out/missing/o.stl"),
     "does not exist"),
    ("output-folder-is-a-file", lambda t: _box_args(t, output="out/existing.stl/o.stl"),
     "not a folder"),
    ("output-unknown-extension", lambda t: _box_args(t, output="out/o.xyz"), "must end in"),
    ("output-is-a-folder", lambda t: (t / "out/dir.stl").mkdir() or
     _box_args(t, output="out/dir.stl"), "is a folder"),
    ("report-missing-folder", lambda t: _box_args(t, "--report", str(t / "out/nope/r.json")),
     "does not exist"),
    ("output-under-proc", lambda t: _box_args(t, "--version", "2",
                                              output="/proc/shadowqr_test_o.stl"), "writ"),
    ("report-under-proc", lambda t: _box_args(t, "--version", "2",
                                              "--report", "/proc/shadowqr_r.json"), "writ"),
    ("bad-at-two-numbers", lambda t: _box_args(t, at="1,2"), "--at"),
    ("bad-at-text", lambda t: _box_args(t, at="a,b,c"), "--at"),
    ("bad-rotate-45", lambda t: _box_args(t, "--rotate", "45"), "--rotate"),
    ("force-is-renamed", lambda t: _box_args(t, "--force"), "--write-unreadable"),
    ("output-is-the-input", lambda t: [str(_write_box(t / "box.stl")), "-o", str(t / "box.stl"),
                                       *TEXT, "--at", "0,0,10"], "never writes onto its input"),
    ("output-exists", lambda t: _box_args(t, output="out/existing.stl"), "--overwrite"),
    ("report-exists", lambda t: _box_args(t, "--report", str(t / "out/existing.stl")),
     "--overwrite"),
]


def _listing(folder):
    return sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*"))


@pytest.mark.parametrize("case, make, keyword", CASES,
                         ids=[c.values[0] if hasattr(c, "marks") else c[0] for c in CASES])
def test_bad_input_is_one_clean_line(case, make, keyword, tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "existing.stl").write_bytes(b"keep me\n")
    argv = ["embed", *make(tmp_path)]
    before = _listing(out)
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse usage errors
        code = exc.code
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert code == 2, err
    assert "Traceback" not in err
    assert len(lines) == 1, err
    assert lines[0].startswith("shadowqr: error: "), err
    assert keyword.lower() in lines[0].lower(), err
    assert _listing(out) == before, "an output file appeared"
    assert (out / "existing.stl").read_bytes() == b"keep me\n"
    assert not os.path.exists("/proc/shadowqr_test_o.stl")


@pytest.mark.skipif(os.geteuid() == 0, reason="runs as root: chmod 000 does not block reads")
def test_unreadable_file(tmp_path, capsys):
    path = _write_box(tmp_path / "locked.stl")
    path.chmod(0)
    try:
        code = main(["embed", str(path), "-o", str(tmp_path / "o.stl"), *TEXT, "--at", "0,0,10"])
    finally:
        path.chmod(0o644)
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "cannot read" in err[0]
    assert not (tmp_path / "o.stl").exists()


@pytest.mark.parametrize("existing_error", ["payload", "placement", "option"])
def test_existing_output_is_left_intact(existing_error, tmp_path, capsys):
    output = tmp_path / "o.stl"
    report = tmp_path / "o.stl.report.json"
    original = box_mesh((10, 10, 10)).export(file_type="stl")
    output.write_bytes(original)
    report.write_text('{"old": true}\n')
    extra = {"payload": ["--text", LONG, "--version", "1"],
             "placement": ["--text", "hi", "--at", "0,0,60"],
             "option": ["--text", "hi", "--light-elevation", "95"]}[existing_error]
    argv = ["embed", str(_write_box(tmp_path / "box.stl")), "-o", str(output), "--at",
            "0,0,10", *extra]
    assert main(argv) == 2
    assert capsys.readouterr().err.startswith("shadowqr: error: ")
    assert output.read_bytes() == original
    assert report.read_text() == '{"old": true}\n'
    assert sorted(p.name for p in tmp_path.iterdir()) == ["box.stl", "o.stl", "o.stl.report.json"]


def test_off_surface_message_names_the_nearest_point(tmp_path, capsys):
    (tmp_path / "out").mkdir(exist_ok=True)
    assert main(["embed", *_box_args(tmp_path, at="0,0,12")]) == 2
    err = capsys.readouterr().err
    assert "2.00 mm from the surface" in err and "0.00,0.00,10.00" in err, err


# -- open, non-manifold or volume-less meshes: carved where the region is sound ----------------


def _open_box(path):
    box = box_mesh().subdivide().subdivide()
    keep = box.face_normals[:, 2] > -0.5          # the bottom removed
    path.write_bytes(trimesh.Trimesh(box.vertices, box.faces[keep]).export(file_type="stl"))
    return path


def _finned_box(path):
    """A closed box plus one extra triangle on one of its edges: three faces at that edge."""
    box = box_mesh()
    edge = box.edges_unique[0]
    vertices = np.vstack([box.vertices, [[0.0, 0.0, -30.0]]])
    faces = np.vstack([box.faces, [[edge[0], edge[1], len(vertices) - 1]]])
    path.write_bytes(trimesh.Trimesh(vertices, faces, process=False).export(file_type="stl"))
    return path


SOUND_REGION = [("open-box", _open_box, "0,0,10"), ("non-manifold-edge", _finned_box, "0,0,10"),
                ("flat-sheet", _sheet, "0,0,0")]


def _carve_sound(make, at, tmp_path, capsys):
    source = make(tmp_path / "in.stl")
    output = tmp_path / "o.stl"
    code = main(["embed", str(source), "-o", str(output), *TEXT, "--at", at, "--version", "2"])
    err = capsys.readouterr().err
    report = json.loads((tmp_path / "o.stl.report.json").read_text()) if code == 0 else {}
    return code, err, output, report


@pytest.mark.parametrize("name, make, at", SOUND_REGION, ids=[c[0] for c in SOUND_REGION])
def test_unsound_mesh_sound_region_is_carved(name, make, at, tmp_path, capsys):
    code, err, output, report = _carve_sound(make, at, tmp_path, capsys)
    assert code == 0, err
    assert output.exists() and report["metrics"]["decoded"] is True
    assert report["input"]["watertight"] is False
    assert "Traceback" not in err


@pytest.mark.parametrize("name, make, at", SOUND_REGION, ids=[c[0] for c in SOUND_REGION])
def test_unsound_mesh_is_warned_about(name, make, at, tmp_path, capsys):
    code, err, _, report = _carve_sound(make, at, tmp_path, capsys)
    assert code == 0
    warned = [line for line in err.splitlines() if line.startswith("shadowqr: warning: ")]
    assert any("watertight" in line for line in warned), err
    assert any("watertight" in w for w in report["warnings"]), report["warnings"]


def test_in_process_errors_are_user_errors(tmp_path):
    """The library raises UserError (not a bare exception) for a bad file."""
    from shadowqr.pipeline import embed

    path = tmp_path / "random.stl"
    path.write_bytes(np.random.default_rng(2).bytes(500))
    with pytest.raises(UserError):
        embed(str(path), "hello", (0, 0, 0))


def test_negative_at_coordinates_are_accepted(tmp_path, capsys):
    code = main(["embed", str(_write_box(tmp_path / "box.stl")), "-o", str(tmp_path / "o.stl"),
                 *TEXT, "--at", "-1,0,10", "--version", "2"])
    assert code == 0, capsys.readouterr().err
