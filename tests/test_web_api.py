"""The browser app's HTTP API (``shadowqr serve``) through FastAPI's test client: the shapes
other tools rely on, the safety defaults, and jobs that fail, crash, are cancelled or expire."""
from __future__ import annotations

import io
import json
import re
import time
from pathlib import Path

import pytest
import trimesh

pytest.importorskip("fastapi")
pytest.importorskip("httpx")

from fastapi.testclient import TestClient  # noqa: E402

from shadowqr.web import Settings, create_app  # noqa: E402

from test_web_jobs import fine as jobs_fine, sleeps as jobs_sleep  # noqa: E402

from conftest import SHORT_PAYLOAD, box_mesh  # noqa: E402

STATIC = Path(__file__).resolve().parents[1] / "src" / "shadowqr" / "web" / "static"


def stl_bytes(mesh: trimesh.Trimesh) -> bytes:
    return mesh.export(file_type="stl")


@pytest.fixture
def client(tmp_path):
    with TestClient(create_app(Settings(root=tmp_path))) as test_client:
        yield test_client


def upload(client, data: bytes, name: str = "box.stl"):
    return client.post("/api/meshes", files={"file": (name, data, "application/octet-stream")})


def wait(client, job_id: str, timeout_s: float = 600.0) -> dict:
    """The job's state once it has ended."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        state = client.get(f"/api/jobs/{job_id}").json()
        if state["state"] in ("done", "failed"):
            return state
        time.sleep(0.2)
    raise AssertionError(f"job {job_id} still {state['state']} after {timeout_s} s")


# ---- meshes -------------------------------------------------------------------------------

def test_upload_returns_an_id_and_the_mesh_in_mm(client):
    answer = upload(client, stl_bytes(box_mesh()))
    assert answer.status_code == 200
    info = answer.json()
    assert re.fullmatch(r"[0-9a-f]{16}", info["id"])
    assert info["faces"] == 12 and info["watertight"] is True
    assert info["bounds_mm"] == [[-40.0, -40.0, -10.0], [40.0, 40.0, 10.0]]
    # The same bytes are the same mesh; a scale gives the same mesh in other units.
    assert upload(client, stl_bytes(box_mesh()), "again.stl").json()["id"] == info["id"]
    inches = client.get(f"/api/meshes/{info['id']}", params={"scale": 25.4}).json()
    assert inches["bounds_mm"][1] == pytest.approx([1016.0, 1016.0, 254.0])
    shown = client.get(f"/api/meshes/{info['id']}/mesh.stl")
    assert shown.headers["content-type"] == "model/stl"
    assert trimesh.load(io.BytesIO(shown.content), file_type="stl").bounds.tolist() == \
        info["bounds_mm"]


def test_uploads_are_checked_by_content_not_by_name(client):
    refused = upload(client, b"this is a text file, not a mesh\n" * 10, "part.stl")
    assert refused.status_code == 400
    error = refused.json()
    assert error["field"] == "file"
    assert "not a mesh file" in error["error"] and "\n" not in error["error"]
    # A PLY named .stl is read as the PLY it is; the client's name is only displayed.
    ply = box_mesh().export(file_type="ply")
    taken = upload(client, ply, "../../etc/odd name.stl")
    assert taken.status_code == 200
    assert taken.json()["name"] == "odd name.stl" and taken.json()["faces"] == 12


def test_a_mesh_trimesh_cannot_read_is_refused_in_one_line(client):
    broken = b"ply\nformat ascii 1.0\nelement vertex 3\nend_header\n1 2\n"
    answer = upload(client, broken, "broken.ply")
    assert answer.status_code == 400
    error = answer.json()["error"]
    assert "\n" not in error and "broken.ply" in error and "/tmp" not in error


def test_uploads_over_the_limit_are_refused(tmp_path):
    settings = Settings(root=tmp_path, max_upload_mb=0.001)
    with TestClient(create_app(settings)) as small:
        big = stl_bytes(trimesh.creation.icosphere(subdivisions=3))   # 64 kB > 1 kB
        answer = upload(small, big)
        assert answer.status_code == 413
        assert "--max-upload-mb" in answer.json()["error"]
        # A body over the limit by more than the form's overhead is refused unread.
        huge = upload(small, b"\0" * (3 << 20))
        assert huge.status_code == 413 and huge.json()["field"] == "file"


def test_the_bundled_bunny(client):
    info = client.post("/api/meshes/bundled").json()
    assert info["id"] == "bunny" and info["faces"] > 60000 and info["watertight"]


def test_unknown_ids_are_404_with_a_message(client):
    for url in ("/api/meshes/nope", "/api/meshes/nope/spots?text=x", "/api/jobs/nope",
                "/api/jobs/nope/events", "/api/jobs/nope/files/part.stl"):
        answer = client.get(url)
        assert answer.status_code == 404, url
        assert "nope" in answer.json()["error"]


# ---- jobs ---------------------------------------------------------------------------------

def post_job(client, mesh_id, at=(0.0, 0.0, 10.0), text=SHORT_PAYLOAD, **options):
    return client.post("/api/jobs", json={"mesh_id": mesh_id, "text": text, "at": list(at)
                                          if not isinstance(at, str) else at,
                                          "options": options})


@pytest.mark.parametrize("at, text, options, field, words", [
    ([1.0, 2.0], SHORT_PAYLOAD, {}, "at", "--at must be three"),
    ("somewhere", SHORT_PAYLOAD, {}, "at", "--at must be three"),
    ([0, 0, 10], SHORT_PAYLOAD, {"module_size_mm": -1}, "module_size_mm", "--module-size"),
    ([0, 0, 10], SHORT_PAYLOAD, {"ecc": "Z"}, "ecc", "--ecc"),
    ([0, 0, 10], SHORT_PAYLOAD, {"light_elevation_deg": 95}, "light_elevation_deg",
     "--light-elevation"),
    ([0, 0, 10], "x" * 200, {"version": 1}, "text", ""),
    ([0, 0, 10], "", {}, "text", "--text"),
    ([0, 0, 10], SHORT_PAYLOAD, {"colour": "red"}, None, "the options are"),
    ([0, 0, 10], SHORT_PAYLOAD, {"material": "gold"}, "material", "--material must be one of"),
    ([0, 0, 10], SHORT_PAYLOAD, {"material": 1.5}, "material", "an albedo is"),
    ([0, 0, 10], SHORT_PAYLOAD, {"printer": "laser"}, "printer", "--printer must be one of"),
    ([0, 0, 10], SHORT_PAYLOAD, {"print_up": "sideways"}, "print_up", "--print-up must be"),
    ([0, 0, 10], SHORT_PAYLOAD, {"print_up": "0,0,0"}, "print_up", "--print-up has zero"),
])
def test_bad_job_requests_name_the_field(client, at, text, options, field, words):
    mesh_id = upload(client, stl_bytes(box_mesh())).json()["id"]
    answer = client.post("/api/jobs", json={"mesh_id": mesh_id, "text": text, "at": at,
                                            "options": options})
    assert answer.status_code == 400
    error = answer.json()
    assert error["field"] == field and words in error["error"] and "\n" not in error["error"]


def test_a_failing_job_reports_its_error_and_has_no_files(client):
    mesh_id = upload(client, stl_bytes(box_mesh())).json()["id"]
    job = post_job(client, mesh_id, at=(0.0, 0.0, 500.0)).json()     # far off the surface
    state = wait(client, job["id"])
    assert state["state"] == "failed" and state["field"] == "at"
    assert state["error"] and "\n" not in state["error"] and state["files"] == []
    # No client string reaches the file system: any other name is just unknown.
    for name in ("part.stl", "..%2F..%2Fetc%2Fpasswd", "%2Fetc%2Fpasswd"):
        assert client.get(f"/api/jobs/{job['id']}/files/{name}").status_code == 404


def test_events_stream_the_state_until_the_job_ends(client):
    mesh_id = upload(client, stl_bytes(box_mesh())).json()["id"]
    job_id = post_job(client, mesh_id, at=(0.0, 0.0, 500.0)).json()["id"]
    events = []
    with client.stream("GET", f"/api/jobs/{job_id}/events") as stream:
        assert stream.headers["content-type"].startswith("text/event-stream")
        for line in stream.iter_lines():
            if line.startswith("data: "):
                events.append(json.loads(line[len("data: "):]))
    assert events[-1]["state"] == "failed"
    assert {"state", "stage", "progress", "error", "report", "files"} <= set(events[-1])
    assert [e["progress"] for e in events] == sorted(e["progress"] for e in events)


def test_json_bodies_are_capped(client):
    answer = client.post("/api/jobs", content=b"{" + b" " * (2 << 20) + b"}",
                         headers={"content-type": "application/json"})
    assert answer.status_code == 413


def test_the_defaults_served_are_the_library_defaults(client):
    from shadowqr.config import Options

    served = client.get("/api/defaults").json()
    assert Options(**served["options"]) == Options()
    assert served["options"]["module_size_mm"] == Options().module_size_mm
    assert served["options"]["ecc"] == Options().ecc
    assert served["limits"]["max_queue"] == Settings().max_queue
    # The page starts from them rather than numbers of its own.
    page = (STATIC / "index.html").read_text()
    assert 'id="module-size" type="number" value=' not in page and "selected" not in page


def test_the_defaults_list_the_materials_printers_and_bed_axes(client):
    from shadowqr.config import Options
    from shadowqr.fabrication.materials import MATERIALS
    from shadowqr.fabrication.printers import PRINTERS

    served = client.get("/api/defaults").json()
    assert [m["name"] for m in served["materials"]] == list(MATERIALS)
    assert [p["name"] for p in served["printers"]] == list(PRINTERS)
    white = next(m for m in served["materials"] if m["name"] == "pla-white")
    assert white["words"] == MATERIALS["pla-white"].words == "white PLA, satin"
    assert all(p["words"] == PRINTERS[p["name"]].words for p in served["printers"])
    assert served["print_up"] == ["auto", "+X", "-X", "+Y", "-Y", "+Z", "-Z"]
    options = served["options"]
    assert (options["material"], options["printer"], options["print_up"]) == \
        (Options().material, Options().printer, Options().print_up)
    # The page fills its selects from here: no material or printer name of its own.
    script = (STATIC / "app.js").read_text() + (STATIC / "index.html").read_text()
    assert "pla-white" not in script and "fdm-fine" not in script


def test_a_full_queue_answers_429_with_retry_after(tmp_path):
    with TestClient(create_app(Settings(root=tmp_path, workers=1, max_queue=0))) as small:
        pool = small.app.state.pool
        running = pool.submit("embed", jobs_sleep)          # the one worker is busy
        mesh_id = upload(small, stl_bytes(box_mesh())).json()["id"]
        deadline = time.monotonic() + 20
        while running.state != "running" and time.monotonic() < deadline:
            time.sleep(0.05)
        refused = post_job(small, mesh_id)
        assert refused.status_code == 429, refused.text
        assert int(refused.headers["Retry-After"]) >= 1
        error = refused.json()["error"]
        assert "queue is full" in error and "--max-queue" in error and "\n" not in error
        assert small.delete(f"/api/jobs/{running.id}").json()["error"] == "cancelled"


def test_delete_removes_a_finished_job_and_its_files(client):
    pool = client.app.state.pool
    job = pool.submit("embed", jobs_fine)
    job.future.result(timeout=60)
    assert job.folder.is_dir() and client.get(f"/api/jobs/{job.id}").json()["state"] == "done"
    assert client.delete(f"/api/jobs/{job.id}").status_code == 200
    assert not job.folder.exists()
    assert client.get(f"/api/jobs/{job.id}").status_code == 404


def test_meshes_over_the_face_limit_are_refused(tmp_path):
    with TestClient(create_app(Settings(root=tmp_path, max_faces=100))) as small:
        answer = upload(small, stl_bytes(trimesh.creation.icosphere(subdivisions=2)))
        assert answer.status_code == 413
        assert "--max-faces" in answer.json()["error"] and "320 triangles" in \
            answer.json()["error"]


def test_faces_are_named_from_the_normal():
    from shadowqr.web.app import face_words

    assert face_words([0, 0, 1]) == "top face (+Z)"
    assert face_words([0, 0.1, -0.99]) == "bottom face (−Z)"
    assert face_words([-1, 0, 0]) == "side facing −X"
    assert face_words([0.7, -0.6, 0.1]) == "side facing +X/−Y"


# ---- the page and the command -------------------------------------------------------------

def test_the_page_and_its_vendored_libraries_are_served(client):
    page = client.get("/")
    assert page.status_code == 200 and "importmap" in page.text
    imports = json.loads(re.search(r'<script type="importmap">(.*?)</script>', page.text,
                                   re.S).group(1))["imports"]
    assert client.get(imports["three"].lstrip(".")).status_code == 200
    for addon in ("controls/OrbitControls.js", "loaders/STLLoader.js"):
        assert client.get((imports["three/addons/"] + addon).lstrip(".")).status_code == 200
    for name in ("app.js", "viewer.js", "style.css"):
        assert client.get(f"/{name}").status_code == 200
    assert "http://" not in page.text and "https://cdn" not in page.text


def test_vendored_three_is_the_pinned_version_with_its_license():
    vendor = STATIC / "vendor"
    fetch = (vendor / "fetch.sh").read_text()
    version = re.search(r"^VERSION=(\S+)", fetch, re.M).group(1)
    integrity = re.search(r"^INTEGRITY=(\S+)", fetch, re.M).group(1)
    versions = (vendor / "VERSIONS").read_text()
    assert f"three {version}" in versions and integrity in versions
    folder = vendor / f"three-{version}"
    assert "MIT License" in (folder / "LICENSE").read_text()
    assert json.loads((folder / "package.json").read_text())["version"] == version
    assert f"three-{version}/" in (STATIC / "index.html").read_text()


def test_serve_refuses_bad_options_and_warns_off_loopback(monkeypatch, capsys):
    import uvicorn

    from shadowqr.cli import main

    assert main(["serve", "--port", "0"]) == 2
    assert "--port must be" in capsys.readouterr().err
    served = {}
    monkeypatch.setattr(uvicorn, "run", lambda app, **kw: served.update(kw))
    assert main(["serve", "--host", "0.0.0.0", "--port", "8999"]) == 0
    err = capsys.readouterr().err
    assert "warning: serving on 0.0.0.0" in err and served["host"] == "0.0.0.0"
    assert main(["serve"]) == 0
    assert "warning" not in capsys.readouterr().err and served["host"] == "127.0.0.1"
    assert served["port"] == 8765


# ---- embedding through the app (slow) -----------------------------------------------------

@pytest.fixture(scope="module")
def embedded(tmp_path_factory):
    """An app that carved the box's top face: (client, mesh id, finished embed job state)."""
    with TestClient(create_app(Settings(root=tmp_path_factory.mktemp("web")))) as app:
        mesh_id = upload(app, stl_bytes(box_mesh())).json()["id"]
        job = post_job(app, mesh_id, version=2).json()
        yield app, mesh_id, wait(app, job["id"])


@pytest.mark.slow
def test_an_embed_job_writes_the_part_report_and_previews(embedded):
    client, _, state = embedded
    assert state["state"] == "done" and state["progress"] == 1.0, state["error"]
    assert {"part.stl", "part.3mf", "report.json", "U.png", "Qa.png", "Qad.png"} <= \
        set(state["files"])
    report = state["report"]
    assert report["payload"] == SHORT_PAYLOAD and report["metrics"]["decoded"] is True
    assert report["outputs"]["mesh"] == "part.stl" and report["input"]["mesh"] == "box.stl"
    job = state["id"]
    written = client.get(f"/api/jobs/{job}/files/report.json").json()
    assert written == report
    part = trimesh.load(io.BytesIO(client.get(f"/api/jobs/{job}/files/part.stl").content),
                        file_type="stl")
    assert part.is_watertight
    three_mf = client.get(f"/api/jobs/{job}/files/part.3mf")
    assert three_mf.headers["content-type"] == "model/3mf" and three_mf.content[:2] == b"PK"
    assert client.get(f"/api/jobs/{job}/files/U.png").content[:4] == b"\x89PNG"


@pytest.mark.slow
def test_an_embed_job_takes_the_material_printer_and_bed_up(embedded):
    client, mesh_id, _ = embedded
    job = post_job(client, mesh_id, version=2, material="pla-white", printer="resin",
                   print_up="+Y").json()
    state = wait(client, job["id"])
    assert state["state"] == "done", state["error"]
    report = state["report"]
    assert report["options"]["material"] == "pla-white" and report["material"]["name"] == \
        "pla-white"
    assert report["options"]["printer"] == "resin" and report["print"]["printer"] == "resin"
    assert report["print"]["up_model"] == [0.0, 1.0, 0.0]
    assert report["print"]["up_words"].startswith("print with the model's +Y up")
    assert isinstance(report["material"]["predicted_reads_in"], list)


@pytest.mark.slow
def test_a_verify_job_path_traces_the_part(embedded):
    pytest.importorskip("mitsuba")
    client, _, state = embedded
    answer = client.post(f"/api/jobs/{state['id']}/verify")
    assert answer.status_code == 200
    verified = wait(client, answer.json()["id"])
    assert verified["state"] == "done", verified["error"]
    verdict = verified["report"]["verification"]
    assert verdict["passed"] is True and verdict["payload"] == SHORT_PAYLOAD
    assert {"verdict.json", "report.json", "photo_ambient.png"} <= set(verified["files"])
    # A verification of a verification is refused next to the Verify button.
    again = client.post(f"/api/jobs/{verified['id']}/verify")
    assert again.status_code == 400 and "not a finished embed" in again.json()["error"]


@pytest.mark.slow
def test_spots_rank_the_box_faces(embedded):
    from shadowqr.config import Options

    client, mesh_id, _ = embedded
    answer = client.get(f"/api/meshes/{mesh_id}/spots",
                        params={"text": SHORT_PAYLOAD, "module_size": "1.5", "count": 2})
    assert answer.status_code == 200
    found = answer.json()
    # The bottom is the face the box stands on, and one flat face gives one spot.
    assert found["module_size_mm"] == 1.5 and len(found["spots"]) == 1
    for spot in found["spots"]:
        assert abs(spot["at"][2] - 10.0) < 1e-6              # on the top face
        assert {"at", "min_elevation_deg", "predicted_mean_depth_mm", "u", "v"} <= set(spot)
        # The face is named, and the lamp is the one embed would use: the floor at least.
        assert spot["face"] == "top face (+Z)"
        assert spot["elevation_deg"] >= Options().elevation_floor_deg
    assert [s["rank"] for s in found["spots"]] == [1]
    checked = client.get(f"/api/meshes/{mesh_id}/check",
                         params={"text": SHORT_PAYLOAD, "at": "0,0,10"}).json()["spot"]
    assert checked["at"] == pytest.approx([0.0, 0.0, 10.0], abs=1e-6)
    refused = client.get(f"/api/meshes/{mesh_id}/check",
                         params={"text": SHORT_PAYLOAD, "at": "39,39,10"})
    assert refused.status_code == 400 and refused.json()["field"] == "at"


def test_twenty_users_uploads_are_all_kept(client):
    """Twenty users at once each keep their upload (the store held 16 and dropped the rest)."""
    ids = [upload(client, stl_bytes(trimesh.creation.box((60 + k, 60, 20)))).json()["id"]
           for k in range(20)]
    assert len(set(ids)) == 20
    assert all(client.get(f"/api/meshes/{mesh_id}").status_code == 200 for mesh_id in ids)
