"""The browser app end to end in headless Chromium (Debian's ``chromium`` driven by Playwright):
open the page, take the bundled bunny, find spots, embed at the best one, switch the lamp,
verify, download the part, and check the download is watertight and decodes.

Screenshots go to a temporary folder, or to ``$SHADOWQR_SCREENSHOTS`` (``docs/img`` to
refresh the documentation's); the measurements are printed (``pytest -s``)."""
from __future__ import annotations

import io
import json
import os
import shutil
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh

CHROMIUM = Path("/usr/bin/chromium")
#: Software WebGL (SwiftShader): the test machines have no GPU.
CHROMIUM_ARGS = ["--no-sandbox", "--use-gl=angle", "--use-angle=swiftshader",
                 "--enable-unsafe-swiftshader"]

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    """The app served by uvicorn on a free loopback port, in a thread: its base URL."""
    uvicorn = pytest.importorskip("uvicorn")
    from shadowqr.web import Settings, create_app

    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    app = create_app(Settings(root=tmp_path_factory.mktemp("web")))
    served = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port,
                                           log_level="warning"))
    thread = threading.Thread(target=served.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not served.started and time.monotonic() < deadline:
        time.sleep(0.05)
    assert served.started, "uvicorn did not start"
    yield f"http://127.0.0.1:{port}/"
    served.should_exit = True
    thread.join(60)


def viewer_contrast(page) -> float:
    """Standard deviation of the grey levels in the middle of the 3D view (where the code is
    once the embed has framed it), 0-255."""
    from PIL import Image

    png = page.locator("#viewer canvas").screenshot()
    grey = np.asarray(Image.open(io.BytesIO(png)).convert("L"), dtype=np.float64)
    h, w = grey.shape
    return float(grey[int(0.35 * h):int(0.65 * h), int(0.35 * w):int(0.65 * w)].std())


def wait_for(page, what: str, error_fields: str, timeout_s: float):
    """Wait until the page's ``what`` is true or one of its error lines shows; fail with it."""
    errors = " || ".join(f"document.querySelector('.error[data-for={f}]').textContent"
                         for f in error_fields.split())
    page.wait_for_function(f"({what}) || {errors}", timeout=timeout_s * 1000)
    shown = page.evaluate(f"{errors} || ''")
    assert not shown, f"the page shows an error: {shown}"


def find_spots_and_embed(page, shots: Path, measured: dict) -> dict:
    """Take the bunny, rank its spots, embed at the best one; the embed's report."""
    page.click("#bundled")
    wait_for(page, "window.shadowqr.viewer.mesh", "file", 60)
    page.screenshot(path=shots / "web_model.png")
    page.click("#find-spots")
    wait_for(page, "document.querySelector('#spot-list li.selected')", "at text", 300)
    measured["spot_ranking_s"] = page.evaluate("window.shadowqr.state.spotSeconds")
    # Up to the 5 asked for: overlapping spots are merged, the bed face left out.
    listed = page.locator("#spot-list li").count()
    assert 2 <= listed <= 5 and listed == page.evaluate("window.shadowqr.state.spots.length")
    page.screenshot(path=shots / "web_spots.png")
    check_the_spot_list(page, shots)
    page.click("#embed")
    wait_for(page, "window.shadowqr.state.job", "embed at text module_size_mm", 1200)
    page.wait_for_timeout(1500)
    report = page.evaluate("window.shadowqr.state.job.report")
    measured["embed_server_s"] = report["timings_s"]["total"]
    best = page.evaluate("window.shadowqr.state.spots[0].at")
    assert np.linalg.norm(np.subtract(report["frame"]["origin"], best)) < 1.0
    return report


def check_the_spot_list(page, shots: Path) -> None:
    """Each row names its face and the lamp embed would use; a click turns the view to it."""
    spots = page.evaluate("window.shadowqr.state.spots.map((s) => [s.face, s.elevation_deg, s.at])")
    rows = page.locator("#spot-list li").all_text_contents()
    for (face, elevation, _), row in zip(spots, rows):
        assert face in row and f"lamp {elevation:.1f}°" in row, row
        assert elevation >= 12.0                       # Options().elevation_floor_deg
    page.click("#spot-list li:nth-child(2)")
    page.wait_for_timeout(300)
    target = page.evaluate("window.shadowqr.viewer.controls.target.toArray()")
    assert np.allclose(target, spots[1][2], atol=1e-3)
    page.screenshot(path=shots / "web_spot_look.png")
    page.click("#spot-list li:nth-child(1)")


def the_results_strip(page, shots: Path) -> None:
    """The simulated tiles are drawn, the plain original one too (on its mat)."""
    for name in ("U", "Qa", "Qad"):
        page.wait_for_function(f"document.getElementById('img-{name}').complete && "
                               f"document.getElementById('img-{name}').naturalWidth > 0")
        box = page.locator(f"#img-{name}").bounding_box()
        assert box and box["width"] > 100 and box["height"] > 100, name
    page.locator("#results").screenshot(path=shots / "web_results.png")


def toggle_the_lamp(page, shots: Path, measured: dict) -> None:
    """The code shows under the lamp and hardly under room light alone."""
    page.screenshot(path=shots / "web_lamp.png")
    lamp = viewer_contrast(page)
    measured["fps_lamp"] = round(page.evaluate("window.shadowqr.measureFps(3000)"), 1)
    page.click("#light-room")
    page.wait_for_timeout(800)
    page.screenshot(path=shots / "web_room.png")
    room = viewer_contrast(page)
    measured["fps_room"] = round(page.evaluate("window.shadowqr.measureFps(3000)"), 1)
    measured["code_contrast_lamp_room"] = [round(lamp, 1), round(room, 1)]
    assert lamp > 2.0 * room
    page.click("#light-lamp")


def download(page, name: str, target: Path) -> str:
    """Click the page's download link of ``name``, save it to ``target``; its file name."""
    with page.expect_download() as download:
        page.click(f"#downloads a[data-file='{name}']")
    download.value.save_as(target)
    return download.value.suggested_filename


def verify_in_the_page(page, shots: Path) -> None:
    page.click("#verify")
    wait_for(page, "window.shadowqr.state.verified", "verify", 1800)
    page.wait_for_selector("#fig-photos:not([hidden])")
    page.locator("#step-verify").scroll_into_view_if_needed()
    page.screenshot(path=shots / "web_verify.png")
    assert page.text_content("#verdict").startswith("PASSED")


def test_the_page_from_the_bunny_to_a_part_that_scans(server, tmp_path):
    if not CHROMIUM.exists():
        pytest.skip(f"no {CHROMIUM}: the browser test needs Debian's chromium package "
                    "(apt-get install chromium)")
    sync_api = pytest.importorskip("playwright.sync_api")
    shots = Path(os.environ.get("SHADOWQR_SCREENSHOTS") or tmp_path)
    shots.mkdir(parents=True, exist_ok=True)
    measured, problems = {}, []
    with sync_api.sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        page = browser.new_page(viewport={"width": 1400, "height": 900}, accept_downloads=True)
        page.on("pageerror", lambda error: problems.append(str(error)))
        started = time.perf_counter()
        page.goto(server)
        page.wait_for_selector("body[data-ready='1']", timeout=30000)
        measured["page_ready_s"] = round(time.perf_counter() - started, 2)
        report = find_spots_and_embed(page, shots, measured)
        the_results_strip(page, shots)
        toggle_the_lamp(page, shots, measured)
        part = tmp_path / "part.stl"
        assert download(page, "part.stl", part) == "bunny_qr.stl"
        download(page, "report.json", tmp_path / "report.json")
        verify_in_the_page(page, shots)
        browser.close()
    print("\nweb measurements:", json.dumps(measured))
    assert not problems, problems

    from shadowqr.verify import run_verification
    from shadowqr.verify.printed import check_printed, decided, layered

    mesh = trimesh.load(part, file_type="stl")
    assert mesh.is_watertight
    written = json.loads((tmp_path / "report.json").read_text())
    assert written["payload"] == report["payload"]
    verdict = run_verification(mesh, written).verdict
    if layered(written) and shutil.which("prusa-slicer"):  # FDM: the part as printed decides
        verdict = decided(verdict, check_printed(mesh, written, spp=16).verdict, written)
    assert verdict["passed"], verdict["reason"]


def open_page(playwright, server: str):
    """Chromium on the page, once it is ready: (browser, page, the page's errors)."""
    if not CHROMIUM.exists():
        pytest.skip(f"no {CHROMIUM}: the browser test needs Debian's chromium package "
                    "(apt-get install chromium)")
    browser = playwright.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
    page = browser.new_page(viewport={"width": 1400, "height": 900})
    problems = []
    page.on("pageerror", lambda error: problems.append(str(error)))
    page.goto(server)
    page.wait_for_selector("body[data-ready='1']", timeout=30000)
    return browser, page, problems


def check_the_print_selects(page) -> None:
    """Material, printer and bed-up selects list the server's tables, at the defaults."""
    from shadowqr.config import Options
    from shadowqr.fabrication.materials import MATERIALS
    from shadowqr.fabrication.printers import PRINTERS

    values = "(id) => [...document.getElementById(id).options].map((o) => [o.value, o.text])"
    materials = dict(page.evaluate(values, "material"))
    assert set(MATERIALS) <= set(materials)
    assert materials["pla-white"] == "pla-white: white PLA, satin"
    assert list(dict(page.evaluate(values, "printer"))) == list(PRINTERS)
    assert "FDM printer, 0.2 mm layers" in dict(page.evaluate(values, "printer"))["fdm"]
    ups = dict(page.evaluate(values, "print-up"))
    assert ups["auto"] == "auto" and ups["-X"] == "−X" and len(ups) == 8
    defaults = Options()
    assert page.input_value("#material") == defaults.material
    assert page.input_value("#printer") == defaults.printer
    assert page.input_value("#print-up") == defaults.print_up
    assert page.locator("#material-albedo").is_hidden()


def test_the_print_settings_reach_the_embed(server, tmp_path):
    """The print selects start at Options()'s, a bad albedo is refused next to its select, and
    white PLA on the resin printer with +Y up is what the embed's report records."""
    sync_api = pytest.importorskip("playwright.sync_api")
    shots = Path(os.environ.get("SHADOWQR_SCREENSHOTS") or tmp_path)
    shots.mkdir(parents=True, exist_ok=True)
    box = tmp_path / "box.stl"
    trimesh.creation.box((80.0, 80.0, 20.0)).export(box)
    with sync_api.sync_playwright() as playwright:
        browser, page, problems = open_page(playwright, server)
        check_the_print_selects(page)
        page.set_input_files("#file-input", str(box))
        wait_for(page, "window.shadowqr.viewer.mesh", "file", 60)
        page.select_option("#material", "other")
        assert page.locator("#material-albedo").is_visible()
        page.fill("#material-albedo", "1.5")
        page.click("#embed")
        page.wait_for_function("document.querySelector('.error[data-for=material]')"
                               ".textContent", timeout=30000)
        assert "albedo" in page.text_content(".error[data-for=material]")
        page.locator("#step-code").scroll_into_view_if_needed()
        page.locator("aside").screenshot(path=shots / "web_print_settings.png")
        page.select_option("#material", "pla-white")
        page.select_option("#printer", "resin")
        page.select_option("#print-up", "+Y")
        with page.expect_request("**/api/jobs") as sent:
            page.click("#embed")
        options = sent.value.post_data_json["options"]
        assert (options["material"], options["printer"], options["print_up"]) == \
            ("pla-white", "resin", "+Y")
        wait_for(page, "window.shadowqr.state.job",
                 "embed at text module_size_mm material printer print_up", 900)
        report = page.evaluate("window.shadowqr.state.job.report")
        assert report["material"]["name"] == "pla-white"
        assert report["print"]["printer"] == "resin"
        page.wait_for_function("document.getElementById('print-words').textContent")
        words = page.text_content("#print-words")
        assert report["print"]["up_words"] in words and "reads (predicted) in:" in words
        page.locator("#step-scan").scroll_into_view_if_needed()
        page.locator("aside").screenshot(path=shots / "web_print_result.png")
        browser.close()
    assert not problems, problems
