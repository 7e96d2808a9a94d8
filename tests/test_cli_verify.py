"""``shadowqr verify`` end to end, in process: a carved box passes, a wrong light or an uncarved
box fails with exit 1 and a reason, user errors exit 2 with one line and write nothing."""
import json

import pytest

from shadowqr.cli import main
from shadowqr.verify import verify_result
from shadowqr.io.meshes import mesh_bytes

PAYLOAD = "hello"
FAST = ["--spp", "16"]
#: Only the conditions that decide (a failing verdict's reason is the test).
NO_EXTRAS = ["--azimuth-offsets", "none", "--tilts", "none", "--side-tilts", "none"]


@pytest.fixture(scope="module")
def carved(tmp_path_factory, flat_box, carved_box):
    """(folder, embed result): the box carved with the pipeline, written as STL + report, and
    the uncarved box beside it."""
    folder = tmp_path_factory.mktemp("verify")
    result = carved_box
    (folder / "box_qr.stl").write_bytes(mesh_bytes(result.mesh, ".stl"))
    (folder / "box.stl").write_bytes(mesh_bytes(flat_box, ".stl"))
    (folder / "box_qr.report.json").write_text(json.dumps(result.report))
    return folder, result


def _report(folder, path, change):
    """Write the carved box's report, changed by ``change(report)``, to ``path``."""
    report = json.loads((folder / "box_qr.report.json").read_text())
    change(report)
    path.write_text(json.dumps(report))
    return path


@pytest.mark.slow
def test_verify_passes_and_measures_unobtrusiveness(carved, tmp_path, capsys):
    folder, _ = carved
    out = tmp_path / "out"
    code = main(["verify", str(folder / "box_qr.stl"), "--report",
                 str(folder / "box_qr.report.json"), "--out", str(out),
                 "--original", str(folder / "box.stl"), *FAST])
    stdout = capsys.readouterr().out
    assert code == 0, stdout
    assert stdout.startswith("verify: PASSED")
    assert stdout.splitlines()[1].startswith("verify: print-quality grade ")
    verdict = json.loads((out / "verdict.json").read_text())
    assert {"passed", "reason", "payload", "conditions", "ambient", "grade", "unobtrusiveness",
            "render", "timings_s", "images", "mesh", "report", "seed", "elevation_offsets_deg",
            "azimuth_offsets_deg", "tilts_deg", "side_tilts_deg", "window",
            "tilts"} <= set(verdict)
    assert verdict["passed"] is True
    assert verdict["elevation_offsets_deg"] == [-2.5, 0.0, 2.5]
    # -T, 0, +T with T the azimuth tolerance the box was carved for (else 10).
    tolerance = carved[1].report.get("options", {}).get("azimuth_tolerance_deg", 10.0)
    assert verdict["azimuth_offsets_deg"] == [-tolerance, 0.0, tolerance]
    # The phone leans as far as the box's guide promises (no tilt tolerance was enforced): in
    # the light's plane both ways, and sideways both ways.
    tilt = float(min(carved[1].report["scan"]["phone"]["lean_deg"].values()))
    assert tilt > 0
    assert verdict["tilts_deg"] == [-tilt, 0.0, tilt]
    assert verdict["side_tilts_deg"] == [-tilt, tilt]
    design = verdict["conditions"][0]
    assert design["elevation_offset_deg"] == 0.0 and design["azimuth_offset_deg"] == 0.0
    assert PAYLOAD in design["decoded"].values()
    assert all(text in (None, PAYLOAD) for text in design["decoded"].values())
    offsets = [(c["elevation_offset_deg"], c["azimuth_offset_deg"])
               for c in verdict["conditions"]]
    assert offsets == [(0.0, 0.0), (-2.5, 0.0), (2.5, 0.0), (0.0, -tolerance),
                       (0.0, tolerance)]
    window = verdict["window"]
    assert window["all_read"] == all(c["ok"] for c in verdict["conditions"])
    assert window["azimuth_offsets_read"] == sorted(
        c["azimuth_offset_deg"] for c in verdict["conditions"]
        if c["ok"] and c["elevation_offset_deg"] == 0.0)
    assert [t["tilt_deg"] for t in verdict["tilts"]] == \
        verdict["tilts_deg"] + verdict["side_tilts_deg"]
    assert [t["across"] for t in verdict["tilts"]] == [False] * 3 + [True] * 2
    # One line per light condition, the window, and the tilts, each naming who read it.
    lines = stdout.splitlines()
    light = [line for line in lines if line.startswith("verify: light elevation")]
    assert len(light) == 5
    assert light[0] == (f"verify: light elevation {design['elevation_deg']:.1f}° (+0°), azimuth "
                        f"+0° (design, decides): {', '.join(design['decoded_by'])}")
    assert any(line.startswith("verify: light window: elevation offsets read") for line in lines)
    tilt_line = [line for line in lines if line.startswith("verify: phone at ")]
    assert len(tilt_line) == 2 and "(+ toward the lamp)" in tilt_line[0]
    assert "sideways" in tilt_line[1]
    assert ("reads at " + ", ".join(f"{t['tilt_deg']:+g}°" for t in verdict["tilts"][:3]
                                    if t["ok"])) in tilt_line[0]
    # Unobtrusive: ambient light alone reads nothing, and the carved and original surfaces
    # differ by a measured (non-zero, bounded) amount.
    assert verdict["ambient"]["ok"] is True
    assert all(text is None for text in verdict["ambient"]["decoded"].values())
    unobtrusive = verdict["unobtrusiveness"]
    assert 0.0 < unobtrusive["rms"] <= unobtrusive["p99"] <= 1.0
    for name in verdict["images"]:
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "photo_lit_e+0.0_a+0.0.png" in verdict["images"]
    assert "ambient_difference.png" in verdict["images"]


def test_verify_default_output_folder(carved, tmp_path, capsys):
    folder, _ = carved
    mesh = tmp_path / "part.stl"
    mesh.write_bytes((folder / "box_qr.stl").read_bytes())
    code = main(["verify", str(mesh), "--report", str(folder / "box_qr.report.json"),
                 "--elevation-offsets", "-1,0", *NO_EXTRAS, *FAST])
    assert code == 0, capsys.readouterr()
    verdict = json.loads((tmp_path / "part.stl.verify" / "verdict.json").read_text())
    assert verdict["elevation_offsets_deg"] == [-1.0, 0.0]
    assert verdict["azimuth_offsets_deg"] == [] and verdict["tilts"] == []
    assert len(verdict["conditions"]) == 2


@pytest.mark.parametrize("report, expected", [
    ({"options": {"azimuth_tolerance_deg": 5.0}}, (-5.0, 0.0, 5.0)),
    ({"light": {"azimuth_tolerance_deg": 15.0}}, (-15.0, 0.0, 15.0)),
    ({"options": {"azimuth_tolerance_deg": 0.0}}, (0.0,)),
    ({}, (-10.0, 0.0, 10.0))])
def test_default_azimuth_offsets_follow_the_report(report, expected):
    from shadowqr.cli.verify import default_azimuth_offsets

    assert default_azimuth_offsets(report) == expected


@pytest.mark.slow
def test_verify_fails_when_the_light_comes_from_the_other_side(carved, tmp_path, capsys):
    folder, _ = carved

    def flip(report):
        # 180 degrees about the normal (+z): the in-plane component reverses.
        x, y, z = report["light"]["direction"]
        report["light"]["direction"] = [-x, -y, z]
        report["light"]["azimuth_deg"] = (report["light"]["azimuth_deg"] + 180.0) % 360.0

    report = _report(folder, tmp_path / "flipped.json", flip)
    out = tmp_path / "out"
    code = main(["verify", str(folder / "box_qr.stl"), "--report", str(report), "--out",
                 str(out), *FAST, *NO_EXTRAS])
    stdout = capsys.readouterr().out
    assert code == 1
    assert stdout.startswith("verify: FAILED: no decoder read the code under the design light")
    verdict = json.loads((out / "verdict.json").read_text())
    assert verdict["passed"] is False
    assert all(text is None for text in verdict["conditions"][0]["decoded"].values())


@pytest.mark.slow
def test_verify_fails_on_the_uncarved_box(carved, tmp_path, capsys):
    folder, _ = carved
    code = main(["verify", str(folder / "box.stl"), "--report",
                 str(folder / "box_qr.report.json"), "--out", str(tmp_path / "out"), *FAST,
                 *NO_EXTRAS])
    stdout = capsys.readouterr().out
    assert code == 1
    assert "FAILED: no decoder read the code" in stdout


@pytest.mark.parametrize("case", ["missing mesh", "missing report", "no frame", "no payload",
                                  "bad frame", "not json", "bad offsets", "bad spp",
                                  "bad seed", "bad azimuths", "bad tilts"])
def test_verify_user_errors(carved, tmp_path, capsys, case):
    folder, _ = carved
    mesh = str(folder / "box_qr.stl")
    report = str(folder / "box_qr.report.json")
    extra = []
    if case == "missing mesh":
        mesh = str(tmp_path / "nope.stl")
    elif case == "missing report":
        report = str(tmp_path / "nope.json")
    elif case == "no frame":
        report = str(_report(folder, tmp_path / "r.json", lambda r: r.pop("frame")))
    elif case == "no payload":
        report = str(_report(folder, tmp_path / "r.json", lambda r: r.pop("payload")))
    elif case == "bad frame":
        report = str(_report(folder, tmp_path / "r.json",
                             lambda r: r["frame"].update(normal=[0, 0])))
    elif case == "not json":
        (tmp_path / "r.json").write_text("{not json")
        report = str(tmp_path / "r.json")
    elif case == "bad offsets":
        extra = ["--elevation-offsets", "1,a"]
    elif case == "bad spp":
        extra = ["--spp", "0"]
    elif case == "bad seed":
        extra = ["--seed", "-1"]
    elif case == "bad azimuths":
        extra = ["--azimuth-offsets", "-200,0"]
    elif case == "bad tilts":
        extra = ["--tilts", "0,85"]
    out = tmp_path / "out"
    code = main(["verify", mesh, "--report", report, "--out", str(out), *extra])
    captured = capsys.readouterr()
    assert code == 2
    assert captured.out == ""
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("shadowqr: error: "), captured.err
    assert "Traceback" not in captured.err
    assert not out.exists()
    expected = {"missing mesh": "not found", "missing report": "report not found",
                "no frame": "lacks 'frame'", "no payload": "lacks 'payload'",
                "bad frame": "'frame.normal' must be three numbers", "not json": "not valid JSON",
                "bad offsets": "--elevation-offsets", "bad spp": "--spp",
                "bad seed": "--seed", "bad azimuths": "--azimuth-offsets",
                "bad tilts": "--tilts"}[case]
    assert expected in lines[0]


@pytest.mark.slow
def test_verify_result_for_embed(carved, tmp_path):
    folder, result = carved
    calls = []
    verdict = verify_result(result, 3, spp=16, out_dir=tmp_path / "v",
                            progress=lambda what, done, total: calls.append((done, total)))
    # One step per light condition (design, -2.5, +2.5) and one for the ambient photo.
    assert calls == [(1, 4), (2, 4), (3, 4), (4, 4)]
    assert verdict["passed"] is True, verdict["reason"]
    assert verdict["payload"] == PAYLOAD
    assert PAYLOAD in verdict["conditions"][0]["decoded"].values()
    written = json.loads((tmp_path / "v" / "verdict.json").read_text())
    assert written["seed"] == 3 and written["passed"] is True
    # Azimuth offsets and camera tilts are steps too (one photo each).
    calls.clear()
    verdict = verify_result(result, 3, spp=8, elevation_offsets_deg=(0.0,),
                            azimuth_offsets_deg=(10.0,), tilts_deg=(0.0,),
                            progress=lambda what, done, total: calls.append((done, total)))
    assert calls == [(1, 4), (2, 4), (3, 4), (4, 4)]
    assert len(verdict["conditions"]) == 2 and len(verdict["tilts"]) == 1


@pytest.mark.parametrize("terminal", [True, False])
def test_progress_bar_only_on_a_terminal(monkeypatch, capsys, terminal):
    """On a terminal a bar on stderr shows the step and the count, then clears itself; in a
    pipe nothing is written at all."""
    import re

    import shadowqr.cli.verify as cli_verify

    monkeypatch.setattr(cli_verify, "interactive", lambda: terminal)
    monkeypatch.setenv("FORCE_COLOR", "1")  # rich: draw as on a terminal under capture
    monkeypatch.setenv("TERM", "xterm")
    with cli_verify.step_bar("verifying") as update:
        update("light conditions", 1, 2)
        update("light conditions", 2, 2)
    captured = capsys.readouterr()
    assert captured.out == ""
    if not terminal:
        assert captured.err == ""
        return
    text = re.sub(r"\x1b\[[0-9;?]*[A-Za-z]", "", captured.err)
    assert "verifying: light conditions" in text and "2/2" in text
    assert captured.err.endswith("\x1b[2K")  # transient: the bar's line is erased at the end


@pytest.mark.parametrize("light, expected", [
    ({"tilt_tolerance_deg": 5.0}, ((-5.0, 0.0, 5.0), (-5.0, 5.0))),
    # No tolerance enforced: the lean the guide promises, the window's narrowest side less
    # one 2.5° step.
    ({"tilt_tolerance_deg": 0.0, "predicted_tilt_window_deg": {
        "toward_lamp": 7.5, "away_from_lamp": 10.0, "sideways": 12.5}},
     ((-5.0, 0.0, 5.0), (-5.0, 5.0))),
    ({"tilt_tolerance_deg": 0.0}, ((0.0, 15.0, 30.0), ())),
    ({}, ((0.0, 15.0, 30.0), ())),
])
def test_default_phone_tilts_follow_the_reports_tolerance(light, expected):
    from shadowqr.cli.verify import phone_tilts

    report = {"light": light}
    assert phone_tilts(report, None, None) == expected
    # Given lists win; 'none' turns a kind off; a sideways 0 is the square view, not sideways.
    assert phone_tilts(report, "none", "-10,0,10") == ((), (-10.0, 10.0))


def test_room_scales_default_to_the_reports_room():
    from shadowqr.cli.verify import room_scales
    from shadowqr.errors import OptionError

    report = {"scan": {"room": {"ambient_scale": 4.0}}}
    assert room_scales(report, None) == (4.0,)
    # The render's own ambient (1x) is already the design photo; no room, no extra photo.
    assert room_scales({"scan": {"room": {"ambient_scale": 1.0}}}, None) == ()
    assert room_scales({}, None) == ()
    assert room_scales(report, "none") == ()
    assert room_scales(report, "2,10") == (2.0, 10.0)
    with pytest.raises(OptionError, match="--room-scales"):
        room_scales(report, "0,bright")
