"""The print-quality grade (emulated ISO/IEC TR 29158) on synthetic photos of known symbols:
each parameter's thresholds, and the verifier's verdict carrying the grade."""
from dataclasses import replace

import numpy as np
import pytest

from shadowqr.code import qr
from shadowqr.phone.camera import PhoneCamera
from shadowqr.verify.grade import STANDARD, Calibration, grade_photo

PX = 8
LIGHT = 200


def draw(grid, dark_level, light_level=LIGHT, levels=None):
    """(photo, box): the symbol drawn PX pixels a module with its light quiet zone; ``levels``
    ((n, n) grey, optional) overrides the colours module by module."""
    n = grid.size
    if levels is None:
        levels = np.where(grid.dark, dark_level, light_level)
    padded = np.pad(levels, grid.quiet_zone, constant_values=light_level)
    photo = np.kron(padded, np.ones((PX, PX))).astype(np.uint8)
    side = (n + 2 * grid.quiet_zone) * PX
    return photo, (0, side, 0, side)


def flipped(grid, modules):
    """Grey levels with ``modules`` ((row, col) list) drawn in the other colour."""
    dark = grid.dark.copy()
    for r, c in modules:
        dark[r, c] = not dark[r, c]
    return np.where(dark, 60, LIGHT)


def one_module_per_codeword(grid, block, count):
    """The first module of each of ``count`` codewords of ``block``."""
    modules, seen = [], set()
    for r, c in zip(*np.nonzero(grid.block_index == block)):
        word = int(grid.codeword_index[r, c])
        if len(modules) < count and word not in seen:
            seen.add(word)
            modules.append((int(r), int(c)))
    return modules


@pytest.fixture(scope="module")
def grid_v5():
    """Version 5-M: two blocks of 24 error-correction codewords, no misdecode protection."""
    return qr.encode("https://example.com/grade", version=5, ecc="M", mask=2)


@pytest.mark.parametrize("contrast, expected", [(0.32, 4), (0.27, 3), (0.22, 2), (0.17, 1),
                                                (0.10, 0)])
def test_cell_contrast_thresholds(grid_v5, contrast, expected):
    photo, box = draw(grid_v5, round(LIGHT * (1.0 - contrast)))
    grade = grade_photo(photo, grid_v5, box, decoded=True)
    cc = grade.parameter("cell_contrast")
    assert cc.value == pytest.approx(contrast, abs=1e-9)
    assert cc.grade == expected
    # Every other parameter is perfect on a clean drawing: the contrast decides alone.
    assert all(p.grade == 4 for p in grade.parameters if p.name != "cell_contrast")
    assert grade.overall == expected
    if expected < 4:
        assert grade.weakest.name == "cell_contrast"


@pytest.mark.parametrize("errors, value, expected", [(0, 1.0, 4), (4, 1 - 8 / 24, 4),
                                                     (5, 1 - 10 / 24, 3), (7, 1 - 14 / 24, 2),
                                                     (9, 0.25, 1), (10, 1 - 20 / 24, 0)])
def test_unused_error_correction_thresholds(grid_v5, errors, value, expected):
    wrong = one_module_per_codeword(grid_v5, 0, errors)
    photo, box = draw(grid_v5, 60, levels=flipped(grid_v5, wrong))
    grade = grade_photo(photo, grid_v5, box, decoded=True)
    uec = grade.parameter("unused_error_correction")
    assert uec.value == pytest.approx(max(value, 0.0))
    assert dict(uec.details)["block_errors"] == [errors, 0]
    assert uec.grade == expected
    assert grade.overall == expected


def test_misdecode_protection_codewords_count_against_the_capacity():
    # Version 2-L: 10 error-correction codewords of which p = 2 only detect (ISO/IEC 18004
    # Table 9 note): one wrong codeword leaves 1 - 2/8 of the capacity, two leave 1 - 4/8.
    grid = qr.encode("https://example.com/shadowqr", version=2, ecc="L", mask=5)
    for errors, value, expected in ((1, 0.75, 4), (2, 0.5, 3), (3, 0.25, 1), (4, 0.0, 0)):
        photo, box = draw(grid, 60, levels=flipped(grid, one_module_per_codeword(grid, 0,
                                                                                 errors)))
        uec = grade_photo(photo, grid, box, decoded=True).parameter("unused_error_correction")
        assert (uec.value, uec.grade) == (pytest.approx(value), expected)


@pytest.mark.parametrize("damaged, expected", [(0, 4), (1, 3), (2, 2), (3, 1), (4, 0)])
def test_fixed_pattern_damage_of_a_finder(grid_v5, damaged, expected):
    # Modules of the top-left finder's outer ring and its 3 x 3 centre.
    modules = [(0, 0), (0, 3), (3, 3), (6, 6)][:damaged]
    photo, box = draw(grid_v5, 60, levels=flipped(grid_v5, modules))
    grade = grade_photo(photo, grid_v5, box, decoded=True)
    fpd = grade.parameter("fixed_pattern_damage")
    assert fpd.value == damaged
    segments = dict(fpd.details)["segments"]
    assert segments["finder_top_left"] == expected
    assert all(g == 4 for name, g in segments.items() if name != "finder_top_left")
    assert fpd.grade == expected and grade.overall == expected
    # Finder modules carry no codewords: the error correction is untouched.
    assert grade.parameter("unused_error_correction").grade == 4


@pytest.mark.parametrize("weak, expected", [(0, 4), (8, 4), (10, 3), (14, 2)])
def test_cell_modulation_counts_weak_codewords_against_the_capacity(grid_v5, weak, expected):
    # Light modules just above the threshold read right but have almost no modulation: each
    # costs its codeword one spare codeword of the 24 (notional UEC 1 - weak / 24).
    levels = np.where(grid_v5.dark, 60, LIGHT)
    light = [(r, c) for r, c in zip(*np.nonzero((grid_v5.block_index == 0) & ~grid_v5.dark))]
    seen, chosen = set(), []
    for r, c in light:
        if grid_v5.codeword_index[r, c] not in seen and len(chosen) < weak:
            seen.add(grid_v5.codeword_index[r, c])
            chosen.append((r, c))
    for r, c in chosen:
        levels[r, c] = 135
    photo, box = draw(grid_v5, 60, levels=levels)
    grade = grade_photo(photo, grid_v5, box, decoded=True)
    cm = grade.parameter("cell_modulation")
    assert dict(cm.details)["codewords_per_grade"][0] == weak
    assert cm.grade == expected
    assert grade.parameter("unused_error_correction").grade == 4


@pytest.mark.parametrize("decoded", [True, False])
def test_blank_image_grades_zero(grid_v5, decoded):
    photo = np.full((360, 360), 180, dtype=np.uint8)
    grade = grade_photo(photo, grid_v5, (0, 360, 0, 360), decoded=decoded)
    assert grade.overall == 0
    assert grade.parameter("cell_contrast").value == pytest.approx(0.0, abs=1e-9)
    assert grade.parameter("unused_error_correction").value == 0.0
    assert grade.parameter("decode").grade == (4 if decoded else 0)


def test_decode_failure_alone_grades_zero(grid_v5):
    photo, box = draw(grid_v5, 60)
    grade = grade_photo(photo, grid_v5, box, decoded=False)
    assert grade.overall == 0 and grade.weakest.name == "decode"
    assert all(p.grade == 4 for p in grade.parameters if p.name != "decode")


def test_minimum_reflectance_against_the_white_reference(grid_v5):
    photo, box = draw(grid_v5, 20, light_level=60)
    camera = PhoneCamera()
    # Grey 60 under a 1/2.2 tone curve is sensor level 0.042 of full scale.
    level = (60 / 255) ** 2.2
    assert Calibration(camera.tone, 1.0).reflectance(np.array([60]))[0] == \
        pytest.approx(level, rel=1e-3)
    dim = grade_photo(photo, grid_v5, box, decoded=True,
                      calibration=Calibration(camera.tone, white_level=1.0))
    bright = grade_photo(photo, grid_v5, box, decoded=True,
                         calibration=Calibration(camera.tone, white_level=0.5))
    assert dim.parameter("minimum_reflectance").value == pytest.approx(level, rel=1e-3)
    assert dim.parameter("minimum_reflectance").grade == 0 and dim.overall == 0
    assert bright.parameter("minimum_reflectance").value == pytest.approx(2 * level, rel=1e-3)
    assert bright.parameter("minimum_reflectance").grade == 4
    # Linearising changes the contrast: (1 - (20/60)^2.2) instead of 1 - 20/60.
    assert bright.parameter("cell_contrast").value == pytest.approx(1 - (20 / 60) ** 2.2,
                                                                    rel=1e-2)


def test_grade_dict_is_json_ready(grid_v5):
    import json

    photo, box = draw(grid_v5, 156)
    grade = grade_photo(photo, grid_v5, box, decoded=True)
    data = json.loads(json.dumps(grade.as_dict()))
    assert data["standard"] == STANDARD
    assert data["overall"] == grade.overall == 2
    assert data["weakest"] == "cell_contrast"
    assert set(data["parameters"]) == {"decode", "cell_contrast", "minimum_reflectance",
                                       "cell_modulation", "unused_error_correction",
                                       "fixed_pattern_damage"}
    assert all({"value", "grade"} <= set(p) for p in data["parameters"].values())


def test_module_grid_follows_the_box_and_quiet_zone():
    # A symbol drawn with a 2-module quiet zone at 6 px a module, offset in a larger photo.
    grid = replace(qr.encode("box", version=1, ecc="M", mask=0), quiet_zone=2)
    levels = np.pad(np.where(grid.dark, 50, 210), 2, constant_values=210)
    photo = np.full((200, 220), 210, dtype=np.uint8)
    symbol = np.kron(levels, np.ones((6, 6))).astype(np.uint8)
    photo[20:20 + symbol.shape[0], 30:30 + symbol.shape[1]] = symbol
    box = (20, 20 + symbol.shape[0], 30, 30 + symbol.shape[1])
    grade = grade_photo(photo, grid, box, decoded=True)
    assert grade.overall == 4
    shifted = grade_photo(photo, grid, (23, box[1] + 3, 33, box[3] + 3), decoded=True)
    assert shifted.overall < 4


def test_intended_symbol_from_the_report():
    from shadowqr.cli.verify import grade_line
    from shadowqr.verify.grade import intended_symbol

    report = {"payload": "https://example.com/grade",
              "qr": {"version": 5, "ecc": "M", "mask": 2, "modules": 37, "quiet_zone_modules": 2}}
    grid = intended_symbol(report)
    expected = qr.encode(report["payload"], version=5, ecc="M", mask=2)
    assert np.array_equal(grid.dark, expected.dark) and grid.quiet_zone == 2
    # The verifier only needs the size; without the symbol's options there is no grade.
    without_mask = {"payload": report["payload"],
                    "qr": {k: v for k, v in report["qr"].items() if k != "mask"}}
    assert intended_symbol(without_mask) is None
    assert intended_symbol(dict(report, qr=dict(report["qr"], modules=41))) is None
    assert grade_line(None).startswith("no print-quality grade: the report lacks")


@pytest.mark.slow
def test_verifier_grades_the_design_photo(carved_box, flat_box):
    from shadowqr.verify.render import RenderSettings
    from shadowqr.verify.run import run_verification

    fast = RenderSettings(px_per_module=6, spp=16)
    carved = run_verification(carved_box.mesh, carved_box.report, spp=16, settings=fast,
                              with_ambient_check=False).verdict
    plain = run_verification(flat_box, carved_box.report, spp=16, settings=fast,
                             with_ambient_check=False).verdict
    for verdict in (carved, plain):
        grade = verdict["grade"]
        assert grade["standard"] == STANDARD
        assert grade["parameters"]["decode"]["grade"] == (4 if verdict["conditions"][0]["ok"]
                                                          else 0)
        assert grade["overall"] == min(p["grade"] for p in grade["parameters"].values())
    assert carved["conditions"][0]["ok"]
    assert plain["grade"]["overall"] == 0
    # A flat white resin plate (albedo 0.36) lit from the design light: its light modules
    # reflect about 0.36 of the white reference.
    assert 0.25 < carved["grade"]["parameters"]["minimum_reflectance"]["value"] < 0.5
