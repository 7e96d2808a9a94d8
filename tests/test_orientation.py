"""``--print-up auto``: which way of the part the simulator's judging puts up on the bed."""
import numpy as np
import pytest

from shadowqr.fabrication import orientation

UP = np.array([0.0, 0.0, 1.0])
LAMP = np.array([0.0, 0.9, 0.42])  # from +Y, 25° above a code facing +Z


def test_a_wall_wins_over_face_up_when_both_read():
    # Face up scores the better contrast, but FDM toolpaths of face-up codes did not read
    # where walls did (benchmarks/results/print.md): a wall that reads comes first.
    def score(up):
        return (1.0, -0.0, 0.9 if up @ UP > 0.9 else 0.6)

    chosen = orientation.choose(UP, LAMP, score)
    assert orientation.on_wall(chosen.up_model, UP)
    assert "vertical wall, lamp from above" in chosen.words


def test_reading_comes_before_the_wall():
    def score(up):
        return (1.0 if up @ UP > 0.9 else 0.0, 0.0, 0.5)

    chosen = orientation.choose(UP, LAMP, score)
    np.testing.assert_allclose(chosen.up_model, UP)
    assert "faces up" in chosen.words


def test_an_off_axis_up_is_named_by_its_nearest_axis():
    words = orientation.describe(np.array([0.956, -0.254, 0.147]), UP, LAMP)
    assert "direction (0.96, -0.25, 0.15), nearly +X" in words


@pytest.mark.slow
@pytest.mark.slow
def test_a_refusal_on_fdm_names_what_would_work():
    """With the lamp held at the automatic 20.6°, the demo spot in white PLA does not read as
    printed on FDM at any orientation 'auto' judged, with either shadow margin (the path
    tracer agrees: docs/method/printed_surface.md); the error says what may."""
    import shadowqr
    from shadowqr.data import DEMO_AT, DEMO_TEXT, bundled_model
    from shadowqr.errors import UnreadableError

    with pytest.raises(UnreadableError) as caught:
        shadowqr.embed(str(bundled_model()), DEMO_TEXT, at=DEMO_AT, module_size_mm=1.2,
                       ecc="L", version=2, material="pla-white", printer="fdm",
                       print_up="auto", light_elevation_deg=20.65)
    message = str(caught.value)
    assert "judged as printed on an FDM printer, 0.2 mm layers" in message
    assert "--printer resin" in message and "--material" in message and "\n" not in message


def test_a_layered_print_off_a_wall_is_warned_about():
    from shadowqr.report import print_warnings

    report = {"frame": {"normal": [0.0, 0.0, 1.0]},
              "print": {"shaded_as_printed": True, "up_model": [0.0, 0.0, 1.0]}}
    (warning,) = print_warnings(report)
    assert "0° from facing up, not on a wall" in warning and "--print-up auto" in warning
    report["print"]["up_model"] = [0.0, 1.0, 0.0]
    assert print_warnings(report) == []
    report["print"].update(up_model=[0.0, 0.0, 1.0], shaded_as_printed=False)  # resin
    assert print_warnings(report) == []


def test_a_code_faces_the_layers_within_45_degrees_of_up_or_down():
    tilted = lambda deg: np.array([np.sin(np.radians(deg)), 0.0, np.cos(np.radians(deg))])
    assert orientation.faces_layers(UP, tilted(0.0))
    assert orientation.faces_layers(UP, tilted(40.0))
    assert not orientation.faces_layers(UP, tilted(50.0))
    assert not orientation.faces_layers(UP, tilted(90.0))          # a wall
    assert orientation.faces_layers(UP, tilted(180.0))             # facing down
    assert orientation.tilt_from_up_deg(UP, tilted(50.0)) == pytest.approx(50.0)
