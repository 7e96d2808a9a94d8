"""One request, three faces: ``shadowqr embed``, ``shadowqr.batch`` and the browser app write
the same mesh, the same report (but for each face's own bookkeeping: where the files went,
the batch's block) and the same scan guide, because they share ``pipeline.resolve`` and
``results.files``."""
from __future__ import annotations

import json
import time

import pytest
import trimesh

from shadowqr.cli import main

pytest.importorskip("fastapi")
from fastapi.testclient import TestClient  # noqa: E402

from shadowqr.web import Settings, create_app  # noqa: E402

TEXT = "https://example.com/p/7"
AT = (0.0, 0.0, 10.0)
#: Fully given (a batch pins what its first part settles, so an automatic light would be
#: "auto" in the CLI's report and the settled angle in the batch's).
OPTIONS = {"version": 2, "light_azimuth_deg": 90.0, "rotate_deg": 0.0, "light_elevation_deg": 12.0}


def _comparable(report: dict) -> dict:
    """The report without what a face adds of its own (where it wrote, the batch's block) and
    the stage timings (a batch loads the model once, so its parts have no ``load`` stage)."""
    kept = {k: v for k, v in report.items() if k not in ("outputs", "batch", "timings_s")}
    kept["input"] = {k: v for k, v in report["input"].items() if k != "path"}
    return kept


@pytest.fixture(scope="module")
def box_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("faces") / "box.stl"
    trimesh.creation.box((80, 80, 20)).export(path)
    return path


def _cli(box_file, folder):
    folder.mkdir()
    assert main(["embed", str(box_file), "-o", str(folder / "part.stl"), "--text", TEXT,
                 "--at", ",".join(map(str, AT)), "--version", "2", "--light-azimuth", "90",
                 "--rotate", "0", "--light-elevation", "12", "--preview", str(folder / "previews")]) == 0
    return ((folder / "part.stl").read_bytes(),
            json.loads((folder / "part.stl.report.json").read_text()),
            (folder / "previews" / "scan_guide.png").read_bytes())


def _batch(box_file, folder):
    from shadowqr import batch

    rows = batch(str(box_file), [TEXT], AT, folder, workers=1, **OPTIONS)
    assert rows[0]["error"] == ""
    return ((folder / "000001.stl").read_bytes(),
            json.loads((folder / "000001.stl.report.json").read_text()),
            (folder / "scan_guide.png").read_bytes())


def _web(box_file, folder):
    folder.mkdir()
    with TestClient(create_app(Settings(root=folder))) as client:
        mesh_id = client.post("/api/meshes", files={"file": (box_file.name, box_file.read_bytes(),
                                                             "application/octet-stream")}
                              ).json()["id"]
        job = client.post("/api/jobs", json={"mesh_id": mesh_id, "text": TEXT, "at": list(AT),
                                             "options": OPTIONS}).json()["id"]
        deadline = time.monotonic() + 300
        while (state := client.get(f"/api/jobs/{job}").json())["state"] not in ("done",
                                                                               "failed"):
            assert time.monotonic() < deadline
            time.sleep(0.2)
        assert state["state"] == "done", state["error"]
        files = {name: client.get(f"/api/jobs/{job}/files/{name}").content
                 for name in ("part.stl", "report.json", "scan_guide.png")}
    return files["part.stl"], json.loads(files["report.json"]), files["scan_guide.png"]


@pytest.mark.slow
def test_cli_batch_and_web_write_the_same_part_report_and_guide(box_file, tmp_path,
                                                                monkeypatch):
    monkeypatch.setenv("SOURCE_DATE_EPOCH", "0")     # no wall-clock timings in the reports
    cli = _cli(box_file, tmp_path / "cli")
    made = {"batch": _batch(box_file, tmp_path / "batch"), "web": _web(box_file, tmp_path / "web")}
    for face, (mesh, report, guide) in made.items():
        assert mesh == cli[0], f"{face}: another mesh"
        assert _comparable(report) == _comparable(cli[1]), f"{face}: another report"
        assert guide == cli[2], f"{face}: another scan guide"
    assert cli[1]["outputs"]["previews"][-1] == "scan_guide.png"


@pytest.mark.slow
def test_a_batch_run_twice_writes_the_same_bytes(box_file, tmp_path, monkeypatch):
    """With SOURCE_DATE_EPOCH set, a part's own seconds stay out of its report and the
    manifest, as the stage timings do."""
    monkeypatch.setenv("SOURCE_DATE_EPOCH", "0")
    for run in ("one", "two"):
        _batch(box_file, tmp_path / run)
    for name in ("000001.stl.report.json", "manifest.csv", "manifest.json"):
        assert (tmp_path / "one" / name).read_bytes() == (tmp_path / "two" / name).read_bytes()
