"""The path-traced ambient disparity against the uncarved mesh and its noise floor: what a
person sees of the carving under ambient light, next to what no carving at all measures."""
import json

import pytest

from shadowqr.cli import main
from shadowqr.cli.verify import summary
from shadowqr.io.meshes import mesh_bytes
from shadowqr.verify.render import RenderSettings
from shadowqr.verify.run import run_verification

pytest.importorskip("mitsuba")

#: Small renders: the measure, not the decoding, is under test.
FAST = RenderSettings(px_per_module=5)
SPP = 16


def _ambient_only(mesh, report, original, seed=0) -> dict:
    """The verdict of the design light and the two ambient renders only."""
    return run_verification(mesh, report, seed=seed, spp=SPP, settings=FAST,
                            original_mesh=original, elevation_offsets_deg=(),
                            with_ambient_check=False).verdict


@pytest.fixture(scope="module")
def carved_verdict(carved_box):
    return _ambient_only(carved_box.mesh, carved_box.report, carved_box.model.mesh)


def test_carving_shows_above_the_noise_floor(carved_verdict):
    unobtrusive = carved_verdict["unobtrusiveness"]
    assert {"rms", "p99", "mean", "exposure", "ambient_disparity_pbr",
            "noise_floor"} <= set(unobtrusive)
    assert carved_verdict["ambient_disparity_pbr"] == unobtrusive["ambient_disparity_pbr"] \
        == unobtrusive["rms"]
    assert carved_verdict["ambient_noise_floor"] == unobtrusive["noise_floor"]
    # The plainly carved box is visible under the sky, well above what the path tracer's own
    # noise shows, and both are grey fractions.
    assert 0.0 < unobtrusive["noise_floor"] < 0.5 * unobtrusive["ambient_disparity_pbr"] < 0.5


def test_uncarved_mesh_measures_zero_over_a_nonzero_floor(carved_box):
    """The original against itself: the same seed gives the same image (0), another seed
    gives the floor."""
    original = carved_box.model.mesh
    verdict = _ambient_only(original, carved_box.report, original)
    assert verdict["ambient_disparity_pbr"] == 0.0
    assert verdict["ambient_noise_floor"] > 0.0


def test_deterministic_for_a_seed(carved_box, carved_verdict):
    again = _ambient_only(carved_box.mesh, carved_box.report, carved_box.model.mesh)
    assert again["unobtrusiveness"] == carved_verdict["unobtrusiveness"]
    other = _ambient_only(carved_box.mesh, carved_box.report, carved_box.model.mesh, seed=1)
    assert other["ambient_noise_floor"] != carved_verdict["ambient_noise_floor"]


def test_verify_line_names_the_noise_floor(carved_verdict):
    unobtrusive = carved_verdict["unobtrusiveness"]
    line = summary({**carved_verdict, "passed": True, "reason": "read"})
    assert (f"RMS {unobtrusive['rms']:.3f} (the render's noise floor "
            f"{unobtrusive['noise_floor']:.3f})") in line


@pytest.mark.slow
def test_embed_verify_writes_both_into_the_report(flat_box, tmp_path):
    source = tmp_path / "box.stl"
    source.write_bytes(mesh_bytes(flat_box, ".stl"))
    out = tmp_path / "box_qr.stl"
    code = main(["embed", str(source), "-o", str(out), "--text", "hello", "--at", "0,0,10",
                 "--version", "2", "--verify"])
    assert code == 0
    verification = json.loads((tmp_path / "box_qr.stl.report.json").read_text())["verification"]
    assert 0.0 < verification["ambient_noise_floor"] < verification["ambient_disparity_pbr"]
    assert verification["ambient_disparity_pbr"] == verification["unobtrusiveness"]["rms"]
