"""``shadowqr batch``: parts equal to single embeds, the manifest, resume, executors, bad input."""
from __future__ import annotations

import json
import os
import pickle
import re
import shlex
import shutil
import time

import pytest

from shadowqr.batch import executors, manifest, payloads
from shadowqr.batch.run import _sample
from shadowqr.batch.work import largest_step_mm
from shadowqr.cli import main
from shadowqr.code import qr
from shadowqr.errors import OptionError
from shadowqr.pipeline import Embedder

#: The CSV of the carved fixture: a name column, an empty payload in the middle.
CSV = "label,payload\nfirst,A-1\nempty,\nthird,A-2\n"
NAMES = "{row:02d}_{label}.stl"


@pytest.fixture(scope="module")
def box_file(tmp_path_factory, flat_box):
    path = tmp_path_factory.mktemp("in") / "box.stl"
    flat_box.export(path)
    return path


def _batch_args(box_file, csv_path, out, *extra):
    return ["batch", str(box_file), "--at", "0,0,10", "-o", str(out), "--csv", str(csv_path),
            "--column", "payload", "--name-template", NAMES, "--version", "2",
            "--workers", "1", *extra]


@pytest.fixture(scope="module")
def made(box_file, tmp_path_factory):
    """A batch of three rows on the box (the light and turn settled by row 1), run once."""
    folder = tmp_path_factory.mktemp("batch")
    csv_path = folder / "parts.csv"
    csv_path.write_text(CSV, encoding="utf-8")
    out = folder / "out"
    code = main(_batch_args(box_file, csv_path, out))
    return code, out, csv_path


def _manifest(out):
    return json.loads((out / manifest.JSON_NAME).read_text())


def _comparable(report: dict) -> dict:
    """A report without what depends on the run (timings) or the batch's bookkeeping."""
    return {k: v for k, v in report.items() if k not in ("timings_s", "outputs", "batch")}


@pytest.mark.slow
def test_every_row_is_recorded_and_a_bad_row_does_not_stop_the_others(made):
    code, out, _ = made
    assert code == 1                                  # row 2 failed: exit 1 at the end
    rows = _manifest(out)["rows"]
    assert [r["row"] for r in rows] == [1, 2, 3]
    assert rows[1]["error"] == "row 2: the payload is empty" and rows[1]["sha256"] == ""
    assert sorted(p.name for p in out.iterdir()) == sorted(
        ["01_first.stl", "01_first.stl.report.json", "03_third.stl", "03_third.stl.report.json",
         manifest.CSV_NAME, manifest.JSON_NAME, "scan_guide.png"])
    for rec in (rows[0], rows[2]):
        assert rec["error"] == "" and rec["decoded"] is True and rec["version"] == 2
        assert manifest.sha256_file(out / rec["file"]) == rec["sha256"]
        report = json.loads((out / rec["report"]).read_text())
        assert report["payload"] == rec["payload"] and report["batch"]["row"] == rec["row"]
        assert report["rotate_deg"] == rec["turn_deg"] == rows[0]["turn_deg"]
    header = (out / manifest.CSV_NAME).read_text().splitlines()[0]
    assert header.split(",") == list(manifest.COLUMNS)


@pytest.mark.slow
def test_a_part_is_the_single_embed_with_the_batch_settings(made, box_file, tmp_path):
    """Byte for byte: the mesh, and the report but for timings and bookkeeping."""
    _, out, _ = made
    settings = _manifest(out)["batch"]
    single = tmp_path / "single.stl"
    assert main(["embed", str(box_file), "-o", str(single), "--text", "A-2",
                 *shlex.split(settings["embed_options"])]) == 0
    assert single.read_bytes() == (out / "03_third.stl").read_bytes()
    batch_report = json.loads((out / "03_third.stl.report.json").read_text())
    single_report = json.loads((tmp_path / "single.stl.report.json").read_text())
    assert _comparable(batch_report) == _comparable(single_report)
    # The verifier accepts a part's report as it accepts embed's.
    from shadowqr.verify.report_file import load_report
    assert load_report(out / "03_third.stl.report.json")["payload"] == "A-2"


@pytest.mark.slow
def test_resume_keeps_adopts_and_finishes(made, box_file, tmp_path, capsys):
    """A run killed after row 3 was written but before the manifest said so, and before row 1
    was written: the resumed run adopts row 3, carves row 1 again, loses and doubles nothing."""
    _, out, csv_path = made
    resumed = tmp_path / "out"
    shutil.copytree(out, resumed)
    original = {r["row"]: r for r in _manifest(out)["rows"]}
    document = _manifest(resumed)
    document["rows"] = [r for r in document["rows"] if r["row"] == 2]
    (resumed / manifest.JSON_NAME).write_text(json.dumps(document))
    (resumed / "01_first.stl").unlink()
    (resumed / "01_first.stl.report.json").unlink()
    (resumed / ".03_third.stl.abcd1234.tmp").write_bytes(b"half")
    adopted_mtime = os.stat(resumed / "03_third.stl").st_mtime_ns
    assert main(_batch_args(box_file, csv_path, resumed)) == 2      # it holds a batch
    capsys.readouterr()
    assert main(_batch_args(box_file, csv_path, resumed, "--resume")) == 1
    err = capsys.readouterr().err
    assert "kept 1 from the earlier run, carved 0 again and 1 new" in err
    rows = {r["row"]: r for r in _manifest(resumed)["rows"]}
    assert sorted(rows) == [1, 2, 3]
    for row in (1, 3):
        assert rows[row]["sha256"] == original[row]["sha256"]
    assert os.stat(resumed / "03_third.stl").st_mtime_ns == adopted_mtime
    assert not list(resumed.glob(".*.tmp"))
    lines = (resumed / manifest.CSV_NAME).read_text().splitlines()
    assert len(lines) == 4


@pytest.mark.slow
def test_the_batch_says_where_lamp_and_phone_go_once_with_one_guide(made, box_file, tmp_path,
                                                                    capsys):
    _, out, csv_path = made
    again = tmp_path / "again"
    assert main(_batch_args(box_file, csv_path, again)) == 1
    err = capsys.readouterr().err
    assert err.count("\n  lamp: ") == 1 and err.count("\n  phone: ") == 1
    assert f"guide: {again / 'scan_guide.png'}" in err
    assert (again / "scan_guide.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert _manifest(again)["batch"]["scan"]["lamp"]["words"] in err
    assert len(list(again.glob("*.png"))) == 1


def test_a_resume_with_other_options_names_them(made, box_file, tmp_path, capsys):
    _, out, csv_path = made
    resumed = tmp_path / "out"
    shutil.copytree(out, resumed)
    assert main(_batch_args(box_file, csv_path, resumed, "--resume", "--min-wall", "1.1",
                            "--ecc", "Q")) == 2
    err = capsys.readouterr().err.strip()
    assert "--min-wall 0.8 then, 1.1 now" in err and "ecc 'M' then, 'Q' now" in err
    assert "\n" not in err


@pytest.mark.slow
def test_pool_and_dask_make_the_same_bytes(made, box_file, tmp_path):
    """Two local processes and a two-worker Dask cluster carve the same parts byte for byte
    (the settings pinned as the fixture's batch settled them)."""
    from distributed import Client, LocalCluster

    from shadowqr.batch import batch

    _, out, csv_path = made
    pinned = _manifest(out)["batch"]["pinned"]
    options = {k: v for k, v in pinned.items() if k != "at"}
    rows = payloads.from_csv(csv_path, "payload")
    pool = batch(box_file, rows, pinned["at"], tmp_path / "pool", names=NAMES, workers=2,
                 **options)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None) as cluster, Client(cluster) as client:
        dask = batch(box_file, rows, pinned["at"], tmp_path / "dask", names=NAMES,
                     executor="dask", scheduler=client, **options)
    for records, folder in ((pool, tmp_path / "pool"), (dask, tmp_path / "dask")):
        assert [r["error"] == "" for r in records] == [True, False, True]
        for rec in (records[0], records[2]):
            assert (folder / rec["file"]).read_bytes() == (out / rec["file"]).read_bytes()
            assert _comparable(json.loads((folder / rec["report"]).read_text())) == \
                _comparable(json.loads((out / rec["report"]).read_text()))


# -- the shared precomputation ---------------------------------------------------------------


def test_the_region_is_computed_once_and_travels_with_the_embedder(flat_box):
    carver = Embedder(flat_box, (0, 0, 10), version=2, light_azimuth_deg=90.0, rotate_deg=0.0)
    first = carver.share(qr.encode("A-1", version=2), 0.0)
    assert carver.share(qr.encode("B-2", version=2), 0.0) is first
    assert not first.bound.thickness.flags.writeable
    copy = pickle.loads(pickle.dumps(carver))
    shared = copy.share(qr.encode("C-3", version=2), 0.0)
    assert (shared.field.heights_mm == first.field.heights_mm).all()
    searched = Embedder(flat_box, (0, 0, 10), version=2, rotate_deg=0.0)
    # An automatic azimuth is searched on each payload's white modules: nothing is kept.
    assert searched.share(qr.encode("A-1", version=2), 0.0) is not \
        searched.share(qr.encode("A-1", version=2), 0.0)


# -- payload rows and names ------------------------------------------------------------------


def test_template_rows_are_numbered_from_start():
    rows = payloads.from_template("https://example.com/p/{n:06d}", 3, start=41)
    assert [r.payload for r in rows] == [f"https://example.com/p/{n:06d}" for n in (41, 42, 43)]
    parts = payloads.name_parts(rows)
    assert [p.name for p in parts] == ["000041.stl", "000042.stl", "000043.stl"]
    assert parts[0].report_name == "000041.stl.report.json"
    with pytest.raises(OptionError, match="it may use {n} only"):
        payloads.from_template("p/{serial}", 2)


def test_csv_rows_columns_and_names(tmp_path):
    path = tmp_path / "p.csv"
    path.write_text("\ufeffurl,serial\nhttps://a.example/1,S1\n\nhttps://a.example/2\n",
                    encoding="utf-8")
    rows = payloads.from_csv(path)
    assert [(r.row, r.payload) for r in rows] == [(1, "https://a.example/1"),
                                                  (2, "https://a.example/2")]
    names = payloads.name_parts(rows, "part_{serial}_{row}.3mf")
    assert [p.name for p in names] == ["part_S1_1.3mf", "part__2.3mf"]
    assert [r.payload for r in payloads.from_csv(path, "serial")] == ["S1", ""]


@pytest.mark.parametrize("template, message", [
    ("{missing}.stl", "uses 'missing', which is not a field; the fields are: n, row"),
    ("../{n}.stl", "not a plain file name"),
    ("{n}.txt", "does not end in .stl"),
    ("same.stl", "rows 1 and 2 would both be same.stl"),
    ("manifest.csv", "is the batch's manifest"),
])
def test_bad_name_templates_are_refused(template, message):
    with pytest.raises(OptionError, match=re.escape(message)):
        payloads.name_parts(payloads.from_texts(["a", "b"]), template)


def test_duplicates_are_refused_unless_allowed(box_file, tmp_path, capsys):
    out = tmp_path / "out"
    args = ["batch", str(box_file), "--at", "0,0,10", "-o", str(out), "--text-template", "same",
            "--count", "2"]
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert err == ("shadowqr: error: rows 1 and 2 hold the same payload 'same'; pass "
                   "--allow-duplicates to carve both")
    assert not out.exists()


# -- bad input: one line each, nothing written ------------------------------------------------


def _one_line_error(capsys, args, *fragments):
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("shadowqr: error: ") and "\n" not in err
    for fragment in fragments:
        assert fragment in err


def test_empty_csv_header_only_and_missing_column(box_file, tmp_path, capsys):
    out = tmp_path / "out"
    empty, header, other = tmp_path / "e.csv", tmp_path / "h.csv", tmp_path / "o.csv"
    empty.write_text("")
    header.write_text("payload\n")
    other.write_text("url,serial\nx,1\n")
    base = ["batch", str(box_file), "--at", "0,0,10", "-o", str(out), "--csv"]
    _one_line_error(capsys, base + [str(empty)], "is empty")
    _one_line_error(capsys, base + [str(header)], "has a header but no rows")
    _one_line_error(capsys, base + [str(other), "--column", "payload"],
                    "--column 'payload' is not a column", "its columns are: 'url', 'serial'")
    assert not out.exists()


def test_rows_that_cannot_be_carved_are_recorded_with_the_capacity(box_file, tmp_path, capsys):
    csv_path, out = tmp_path / "p.csv", tmp_path / "out"
    csv_path.write_text("payload\n" + "x" * 40 + "\n\"\"\n")
    assert main(["batch", str(box_file), "--at", "0,0,10", "-o", str(out), "--csv",
                 str(csv_path), "--version", "1", "--ecc", "H"]) == 1
    rows = _manifest(out)["rows"]
    assert rows[0]["error"].startswith("row 1: the text (40 ") and "which holds 7" in \
        rows[0]["error"]
    assert rows[1]["error"] == "row 2: the payload is empty"
    assert sorted(p.name for p in out.iterdir()) == [manifest.CSV_NAME, manifest.JSON_NAME]
    assert "2 part(s) failed (rows 1, 2)" in capsys.readouterr().err


def test_unwritable_or_missing_outdir(box_file, tmp_path, capsys, monkeypatch):
    base = ["batch", str(box_file), "--at", "0,0,10", "--text-template", "p{n}", "--count", "2"]
    _one_line_error(capsys, base + ["-o", str(tmp_path / "no" / "out")],
                    "output folder does not exist")
    (tmp_path / "file").write_text("x")
    _one_line_error(capsys, base + ["-o", str(tmp_path / "file")], "is a file")
    monkeypatch.setattr("shadowqr.io.outputs.os.access", lambda path, mode: False)
    _one_line_error(capsys, base + ["-o", str(tmp_path / "out")], "is not writable")
    assert not (tmp_path / "out").exists()


def test_unreachable_scheduler_is_one_line(box_file, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(executors, "DASK_TIMEOUT_S", 1.0)
    start = time.perf_counter()
    _one_line_error(capsys, ["batch", str(box_file), "--at", "0,0,10", "-o",
                             str(tmp_path / "out"), "--text-template", "p{n}", "--count", "2",
                             "--executor", "dask", "--scheduler", "tcp://127.0.0.1:9"],
                    "cannot reach the Dask scheduler at tcp://127.0.0.1:9 within 1 s")
    assert time.perf_counter() - start < 30
    assert not (tmp_path / "out").exists()


def test_files_in_the_way_are_refused(box_file, tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "000002.stl").write_text("mine")
    base = ["batch", str(box_file), "--at", "0,0,10", "-o", str(out), "--text-template",
            "p{n}", "--count", "2"]
    _one_line_error(capsys, base, "000002.stl already exists and is not a finished part")
    assert (out / "000002.stl").read_text() == "mine"
    assert sorted(p.name for p in out.iterdir()) == ["000002.stl"]


def test_options_of_embed_alone_are_refused_and_not_offered(box_file, tmp_path, capsys):
    for flag in (["--verify"], ["--report", "r.json"], ["--preview", "p"]):
        with pytest.raises(SystemExit) as stop:
            main(["batch", str(box_file), "--at", "0,0,10", "-o", str(tmp_path / "o"),
                  "--text-template", "p{n}", "--count", "2", *flag])
        assert stop.value.code == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith(f"shadowqr: error: {flag[0]} is for shadowqr embed") \
            and "--verify-sample K" in err and "\n" not in err
    with pytest.raises(SystemExit):
        main(["batch", "--help"])
    shown = capsys.readouterr().out
    assert "--verify-sample" in shown and "--seed" in shown
    assert not any(f in shown.replace("--verify-sample", "") for f in
                   ("--report", "--preview", "--verify"))


# -- small helpers ---------------------------------------------------------------------------


def test_the_verified_sample_spreads_over_the_batch():
    parts = payloads.name_parts(payloads.from_texts([f"p{i}" for i in range(10)]))
    assert _sample(parts, 3) == {1, 5, 10}
    assert _sample(parts, 0) == set() and _sample(parts, 50) == set(range(1, 11))


def test_largest_step_is_the_tallest_neighbour_difference():
    import numpy as np
    d = np.zeros((10, 10))
    d[3:6, 3:6] = -0.4
    d[7, 7] = 0.25
    assert largest_step_mm(d) == 0.4


@pytest.mark.slow
def test_a_sampled_part_is_path_traced(made, box_file, tmp_path):
    """``verify_sample``: the verdict in the part's report and its manifest row."""
    pytest.importorskip("mitsuba")
    from shadowqr.batch import batch

    _, out, _ = made
    pinned = _manifest(out)["batch"]["pinned"]
    options = {k: v for k, v in pinned.items() if k != "at"}
    records = batch(box_file, ["A-1"], pinned["at"], tmp_path / "v", workers=1,
                    verify_sample=1, **options)
    assert records[0]["verify"] == "passed"
    report = json.loads((tmp_path / "v" / records[0]["report"]).read_text())
    assert report["verification"]["passed"] is True


def test_an_interrupted_batch_leaves_its_manifest(box_file, tmp_path):
    from shadowqr.batch import Interrupted, batch

    def interrupt(done, total, record):
        raise KeyboardInterrupt

    with pytest.raises(Interrupted) as stop:
        batch(box_file, ["", "x" * 40], (0, 0, 10), tmp_path / "out", version=1, ecc="H",
              progress=interrupt)
    assert [r["row"] for r in stop.value.records] == [1, 2]
    assert [r["row"] for r in _manifest(tmp_path / "out")["rows"]] == [1, 2]
