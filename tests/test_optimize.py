"""Unobtrusive carving (paper §5): module suppression, carving rates, post-processing."""
import numpy as np
import pytest
import trimesh

import shadowqr
from shadowqr.carving import optimize, rates
from shadowqr.carving.judge import Judge
from shadowqr.carving.layouts import choose_layouts, choose_symbol
from shadowqr.io import previews
from shadowqr.code import qr
from shadowqr.carving.carve import canonical, subregions
from shadowqr.data import bundled_model
from shadowqr.config import Options

TEXT = "https://example.com/p/42"
#: The fallback-ladder and compensation tests count the judge's checks: on the paper's print
#: (grey resin, resin printer) no print orientation is judged and the surface is the mesh's.
PAPER_PRINT = dict(material="resin-grey", printer="resin")


@pytest.mark.parametrize("version,ecc", [(2, "L"), (4, "M"), (7, "Q")])
@pytest.mark.parametrize("axis", [0, 1, 2, 3])
def test_module_flips_stay_in_budget(version, ecc, axis):
    grid = qr.encode("https://example.com/p/42", version=version, ecc=ecc)
    plan = optimize.optimize_modules(grid, axis, ecc_budget=0.5)
    q = grid.quiet_zone
    changed = plan.dark[q:-q, q:-q] != grid.dark
    # Only black data/EC modules become white; function patterns and the quiet zone never change.
    assert not np.any(changed & grid.function)
    assert np.all(grid.dark[changed])
    assert not plan.dark[:q].any() and not plan.dark[-q:].any()
    assert len(plan.flipped) == int(changed.sum())
    assert sorted(map(tuple, plan.flipped)) == sorted(map(tuple, np.argwhere(changed).tolist()))
    # Codewords touched per block within floor(0.5 * capacity), counted independently.
    touched = {}
    for r, c in np.argwhere(changed):
        touched.setdefault(int(grid.block_index[r, c]), set()).add(int(grid.codeword_index[r, c]))
    for block, words in touched.items():
        assert len(words) == plan.budget_used[block] <= np.floor(0.5 * grid.block_capacity[block])
    # The flipped symbol still Reed-Solomon decodes, with the errors where they were spent.
    ok, errors = qr.rs_check(grid, plan.dark[q:-q, q:-q])
    assert ok and np.array_equal(errors, plan.budget_used)
    # Runs along the light got shorter: the L^2 cost went down.
    before = subregions(canonical(grid.padded_dark(), axis)).occluder_run_length
    after = subregions(canonical(plan.dark, axis)).occluder_run_length
    assert (after ** 2).sum() < (before ** 2).sum()


def test_zero_budget_flips_nothing():
    grid = qr.encode("hello", version=2, ecc="M")
    plan = optimize.optimize_modules(grid, 0, ecc_budget=0.0)
    assert plan.flipped == [] and np.array_equal(plan.dark, grid.padded_dark())


@pytest.fixture(scope="module")
def box_pair():
    box = trimesh.creation.box((120, 120, 20))
    args = (box, "https://example.com/p/42")
    # The paper's print: its depth target is for the ideal mesh in grey resin.
    return (shadowqr.embed(*args, at=(0, 0, 10), version=4, method="initial", rotate_deg=0,
                           **PAPER_PRINT),
            shadowqr.embed(*args, at=(0, 0, 10), version=4, rotate_deg=0, **PAPER_PRINT))


@pytest.mark.slow
def test_optimized_is_shallower_and_less_visible(box_pair):
    initial, optimized = box_pair
    mi, mo = initial.report["metrics"], optimized.report["metrics"]
    assert mo["decoded"] and mi["decoded"]
    assert mo["mean_depth_mm"] <= 0.55 * mi["mean_depth_mm"]
    assert mo["visual_disparity"] < mi["visual_disparity"]
    assert mo["max_outward_mm"] > 0          # bi-directional
    assert mo["flipped_modules"] > 0
    stages = mo["stages"]
    assert stages["carve"]["mean_depth_mm"] < stages["modules"]["mean_depth_mm"] \
        <= stages["initial"]["mean_depth_mm"]
    history = optimized.report["optimization"]["history"]
    assert history[0]["objective"] == 1.0 and history[-1]["objective"] < 0.7
    assert all(b["objective"] <= a["objective"] + 1e-9 for a, b in zip(history, history[1:]))


@pytest.mark.slow
def test_flat_face_meets_the_depth_target(box_pair):
    """The issue's target: D̄ <= 0.25 mm for 1.5 mm modules at 12° on a flat face (measured
    from the carved heights, mean over the carved samples as eq. 6) for a lamp aimed along the
    design azimuth; the default ±10° turn tolerance costs at most 30 % more."""
    initial, optimized = box_pair
    straight = shadowqr.embed(trimesh.creation.box((120, 120, 20)), TEXT, at=(0, 0, 10),
                              version=4, rotate_deg=0, azimuth_tolerance_deg=0.0,
                              **PAPER_PRINT)
    report = straight.report
    assert report["light"]["elevation_deg"] == pytest.approx(12.0)
    assert report["qr"]["module_size_mm"] == 1.5
    depth = straight.images["depth"]
    measured = float(np.abs(depth[np.abs(depth) > 1e-9]).mean())
    assert measured == pytest.approx(report["metrics"]["mean_depth_mm"], abs=1e-4)
    assert measured <= 0.25
    turned = optimized.report
    assert turned["options"]["azimuth_tolerance_deg"] == 10.0
    assert turned["metrics"]["mean_depth_mm"] <= 1.3 * measured
    lo, hi = turned["light"]["predicted_azimuth_window_deg"]
    assert lo <= -10.0 and hi >= 10.0
    # The initial method carves segno's mask; the optimized one chose its own.
    assert initial.report["qr"]["mask"] == qr.encode(TEXT, version=4).mask


def test_mask_and_turn_are_chosen_for_the_carving():
    options = Options(version=4)
    grid, rotate = choose_symbol(TEXT, options)
    turn = int(rotate // 90)

    def cost(g, k):
        return optimize.run_cost(optimize.optimize_modules(g, k, 0.5).dark, k)

    chosen = cost(grid, turn)
    segno_grid = qr.encode(TEXT, version=4)
    assert chosen <= min(cost(segno_grid, k) for k in range(4))
    # Every mask is costed: the choice is at least as cheap as the best of the eight at the
    # same turn.
    assert chosen <= min(cost(qr.encode(TEXT, version=4, mask=m), turn) for m in range(8)) + 1e-9
    assert (grid.version, grid.ecc) == (segno_grid.version, segno_grid.ecc)
    # What the user fixes stays fixed; the baselines carve the standard (ISO-chosen) symbol.
    assert choose_symbol(TEXT, Options(version=4, mask=5))[0].mask == 5
    assert choose_symbol(TEXT, Options(version=4, rotate_deg=270.0))[1] == 270.0
    for method in ("initial", "engrave", "pit"):
        assert choose_symbol(TEXT, Options(version=4, method=method))[0].mask == \
            segno_grid.mask


def test_other_turns_are_listed_after_the_choice():
    """The layouts embed falls back to: the choice first, then one symbol for each other quarter
    turn, cheapest first; none when the user fixes the turn or for the other methods."""
    candidates = choose_layouts(TEXT, Options(version=4))
    assert candidates[0][0].mask == choose_symbol(TEXT, Options(version=4))[0].mask
    turns = [int(rotate // 90) for _, rotate in candidates]
    assert sorted(turns) == [0, 1, 2, 3]

    def cost(g, k):
        return optimize.run_cost(optimize.optimize_modules(g, k, 0.5).dark, k)

    costs = [cost(g, k) for (g, _), k in zip(candidates, turns)]
    assert costs[1:] == sorted(costs[1:]) and costs[0] <= min(costs)
    assert len(choose_layouts(TEXT, Options(version=4, rotate_deg=90.0))) == 1
    assert len(choose_layouts(TEXT, Options(version=4, method="initial"))) == 1


@pytest.mark.slow
def test_beta_trades_disparity_for_depth():
    """The α/β weights of eq. 5 do what they say: all weight on the depth gives a shallower
    carving than all weight on the visual disparity, and vice versa."""
    box = trimesh.creation.box((120, 120, 20))
    runs = {ab: shadowqr.embed(box, TEXT, at=(0, 0, 10), version=3, alpha=ab[0], beta=ab[1])
            for ab in ((1.0, 0.0), (0.0, 1.0))}
    depth_only, disparity_only = runs[(0.0, 1.0)].report, runs[(1.0, 0.0)].report
    assert depth_only["metrics"]["mean_depth_mm"] < disparity_only["metrics"]["mean_depth_mm"]
    assert disparity_only["metrics"]["visual_disparity"] <= \
        depth_only["metrics"]["visual_disparity"] + 1e-3
    for r in runs.values():
        history = r.report["optimization"]["history"]
        assert history[-1]["objective"] < history[0]["objective"]


@pytest.mark.slow
def test_brightness_compensation_lifts_white_modules_that_read_dark():
    """§5.4 on a scanned surface with little light margin: some white modules of the carved
    code read darker than the threshold; compensation tilts them and fewer remain, which the
    report's stage metrics and the previews show."""
    # The paper's square-on view (tilt tolerance 0): a tilted-phone check picks another plan,
    # whose dim modules are not where this test looks for them.
    result = shadowqr.embed(bundled_model(), TEXT, at=(1.6, -25.3, 123.8), version=3,
                            module_size_mm=1.2, elevation_margin_deg=4.0,
                            tilt_tolerance_deg=0.0, **PAPER_PRINT)
    metrics = result.report["metrics"]
    # (With this little margin the light 2.5° lower leaves too little for the full plan: a
    # fallback plan is used, post-processed the same way.)
    assert metrics["method"].startswith("optimized") and metrics["decoded"]
    assert metrics["compensated_modules"] > 0
    stages = metrics["stages"]
    assert stages["carve"]["white_below_threshold"] > 0
    assert stages["post"]["white_below_threshold"] < stages["carve"]["white_below_threshold"]
    assert int(result.images["compensated"].sum()) == metrics["compensated_modules"]
    # The tilted modules appear in the profile preview's data and in the post depth map.
    assert result.images["profile"]["compensated"].any()
    files = previews.preview_files(result.images, 1.2, 5, result.report["optimization"]["history"])
    assert {"depth_post.png", "profile.png", "convergence.png"} <= set(files)


@pytest.mark.slow
def test_quiet_zone_is_only_raised_next_to_the_symbol(box_pair):
    """The quiet zone is never carved inward; only its ring next to the symbol, on the light's
    side of a black run, may be raised (outward carving of a quiet-zone occluder), so the
    region's outer three modules stay untouched and the seam sits on the original surface."""
    _, optimized = box_pair
    depth = optimized.images["depth"]
    s = optimized.report["options"]["samples_per_module"]
    q = optimized.report["qr"]["quiet_zone_modules"]
    border = np.ones(depth.shape, bool)
    border[q * s:-q * s, q * s:-q * s] = False
    assert depth[border].min() == 0.0
    outer = np.ones(depth.shape, bool)
    outer[(q - 1) * s:-(q - 1) * s, (q - 1) * s:-(q - 1) * s] = False
    assert np.abs(depth[outer]).max() == 0.0
    raised = optimized.report["metrics"]["raised_quiet_zone_modules"]
    n = depth.shape[0] // s
    module_max = depth.reshape(n, s, n, s).max(axis=(1, 3))
    ring = np.zeros((n, n), bool)
    ring[q - 1:n - q + 1, q - 1:n - q + 1] = True
    ring[q:n - q, q:n - q] = False
    assert raised > 0 and np.count_nonzero(module_max[ring] > 0) == raised

@pytest.mark.parametrize("failures,method,note", [
    (1, "optimized (no lit steps)", "no lit steps"),
    (2, "optimized (rates x0.75)", "scaled by 0.75"),
    pytest.param(8, "optimized (no flips)", "without module flips", marks=pytest.mark.slow)])
def test_an_unreadable_optimized_carving_falls_back_gradually(monkeypatch, failures, method,
                                                              note):
    """When the optimized carving would not decode, the shallowest plan that does is used:
    the rates optimized again without lit steps in front of black modules, then the rates
    scaled down step by step, then the flips alone, then rates for the unflipped code (seven
    flipped plans failed: the flips' share of the error correction is given back), and only
    then the initial carving."""
    from shadowqr.simulate import readability

    real = readability.failure_reason
    calls = []

    def first_fail(readable):
        calls.append(1)
        return "forced failure" if len(calls) <= failures else real(readable)

    monkeypatch.setattr(readability, "failure_reason", first_fail)
    box = trimesh.creation.box((120, 120, 20))
    # The turn fixed: with an automatic one the other turns' full plans are tried first.
    result = shadowqr.embed(box, TEXT, at=(0, 0, 10), version=3, rotate_deg=90.0,
                            **PAPER_PRINT)
    metrics = result.report["metrics"]
    assert metrics["method"] == method
    assert any("forced failure" in w and note in w for w in result.report["warnings"])
    stages = metrics["stages"]
    assert stages["carve"]["mean_depth_mm"] < metrics["mean_depth_mm"] \
        < stages["initial"]["mean_depth_mm"]
    assert metrics["mean_depth_mm"] == stages["fallback"]["mean_depth_mm"]
    assert metrics["decoded"] and metrics["finder_errors"] == 0
    flips = result.report["optimization"]["flipped"]
    if "no flips" in method:
        assert metrics["flipped_modules"] == 0 and flips == []
        assert result.report["optimization"]["budget_used_per_block"] == [0]
    else:
        assert metrics["flipped_modules"] == len(flips) > 0


@pytest.mark.slow
def test_a_failing_layout_tries_the_other_turns_before_shallower_plans(monkeypatch):
    """With the turn automatic, an optimized plan that fails its check is first replaced by the
    full optimized plan of the next turn (its finder patterns sit on other ground), with a
    warning naming both; when every turn's full plan fails, every layout's fallback ladder
    runs and the shallowest plan that reads wins."""
    from shadowqr.simulate import readability

    real = readability.failure_reason
    calls = []

    def failing(count):
        calls.clear()

        def fail(readable):
            calls.append(1)
            return "forced failure" if len(calls) <= count else real(readable)
        monkeypatch.setattr(readability, "failure_reason", fail)

    box = trimesh.creation.box((120, 120, 20))
    candidates = choose_layouts(TEXT, Options(version=3))
    failing(1)
    result = shadowqr.embed(box, TEXT, at=(0, 0, 10), version=3, **PAPER_PRINT)
    metrics = result.report["metrics"]
    assert metrics["method"] == "optimized" and metrics["decoded"]
    second_grid, second_turn = candidates[1]
    assert result.report["rotate_deg"] == second_turn
    assert result.report["qr"]["mask"] == second_grid.mask
    assert any("forced failure" in w and f"turned the code {second_turn:g}°" in w
               for w in result.report["warnings"])
    # Every turn's full plan fails: each layout's first rung reads; the shallowest is used,
    # and only it gets its windows walked (and its mesh built).
    failing(len(candidates))
    walked = []
    real_windows = Judge.windows
    monkeypatch.setattr(Judge, "windows",
                        lambda self, *a: walked.append(1) or real_windows(self, *a))
    result = shadowqr.embed(box, TEXT, at=(0, 0, 10), version=3, **PAPER_PRINT)
    assert len(walked) == 1
    monkeypatch.setattr(Judge, "windows", real_windows)
    assert result.report["metrics"]["method"] == "optimized (no lit steps)"
    depths = {}
    for grid, rotate in candidates:
        failing(1)
        alone = shadowqr.embed(box, TEXT, at=(0, 0, 10), version=3, mask=grid.mask,
                               rotate_deg=rotate, **PAPER_PRINT).report["metrics"]
        assert alone["method"] == "optimized (no lit steps)"
        depths[(grid.mask, rotate)] = alone["mean_depth_mm"]
    best = min(depths, key=depths.get)
    assert (result.report["qr"]["mask"], result.report["rotate_deg"]) == best
    assert result.report["metrics"]["mean_depth_mm"] == depths[best]
    if best != (candidates[0][0].mask, candidates[0][1]):
        assert any("every other turn's" in w for w in result.report["warnings"])


def test_front_step_caps_only_bound_occluders_with_a_black_module_in_front():
    """An occluder with a black module on its light side may be raised only as far as its
    top ramp absorbs: t <= MAX_RAMP_SLOPE (1 - 1/(2 s)) / L for a run of L behind it; other
    subregions are not bounded. The same in every light orientation."""
    from shadowqr.carving.carve import MAX_RAMP_SLOPE, uncanonical
    from shadowqr.datatypes import CarvePlan

    n, s = 9, 5
    dark_c = np.zeros((n, n), bool)          # canonical: the light comes from row 0
    dark_c[1, 4] = True                      # a black module in front of ...
    dark_c[3:6, 4] = True                    # ... the occluder at row 2, with a run of 3
    dark_c[4, 6] = True                      # an occluder at (3, 6) with white in front
    for axis in range(4):
        plan = CarvePlan(dark=uncanonical(dark_c, axis), rates=np.zeros((n, n)),
                         light_axis=axis, shadow_margin_mm=0.01)
        ids, occluder = rates.subregion_ids(plan.dark, axis)
        count = int(ids.max()) + 1
        caps = rates.front_step_caps(plan, ids, occluder, count, s)
        ids_c = canonical(ids, axis)
        assert caps[ids_c[2, 4]] == pytest.approx(MAX_RAMP_SLOPE * (1 - 0.5 / s) / 3)
        assert caps[ids_c[0, 4]] == 1.0      # occluder of the single black at row 1
        assert caps[ids_c[3, 6]] == 1.0


def _flat_field(total: int, module: float = 1.5, s: int = 5, wall: float = 0.02):
    """A Heightfield built directly on the plane h = 0."""
    from shadowqr.datatypes import Heightfield
    from shadowqr.surface import sampling

    xs = sampling.sample_centres(total, module, s)
    vx = sampling.lattice_coordinates(total, module, s + 1, 0.5 * wall)
    return Heightfield(module_size_mm=module, samples_per_module=s, total_modules=total,
                       sample_x_mm=xs, sample_y_mm=xs.copy(),
                       heights_mm=np.zeros((len(xs), len(xs))),
                       vertex_x_mm=vx, vertex_y_mm=vx.copy(),
                       vertex_heights_mm=np.zeros((len(vx), len(vx))),
                       wall_mm=wall, patch_faces=np.zeros(0, dtype=np.int64))


def test_rate_solvers_lower_the_objective_within_the_caps():
    """The rate optimization on its own: every accepted step lowers eq. 5 (1.0 for the initial
    carving), only occluders get a rate, the lower light's cap and the front-step caps hold,
    and a plan without a black module has no subregion."""
    from dataclasses import replace

    from shadowqr.datatypes import CarvePlan
    from shadowqr.simulate import shade

    grid = qr.encode(TEXT, version=2, ecc="M")
    field = _flat_field(grid.total_modules)
    shader = shade.Shader(field.sample_spacing_mm, field.samples_per_module)
    n = grid.total_modules
    plan = CarvePlan(dark=grid.padded_dark(), rates=np.zeros((n, n)), light_axis=1,
                     shadow_margin_mm=0.02)
    tan_e, tan_low = np.tan(np.radians(20.0)), np.tan(np.radians(16.0))
    result = optimize.optimize_rates(field, plan, tan_e, shader, 0.5, 0.5, tan_low=tan_low)
    history = result.history
    assert history[0]["objective"] == 1.0 and history[-1]["objective"] < 1.0
    assert all(b["objective"] <= a["objective"] + 1e-9 for a, b in zip(history, history[1:]))
    ids, occluder = rates.subregion_ids(plan.dark, plan.light_axis)
    count = int(ids.max()) + 1
    assert result.subregions == count
    assert not result.rates[~occluder].any() and result.rates.max() > 0
    assert result.rates.max() <= tan_low / tan_e - 0.05 + 1e-12
    stepless = optimize.optimize_rates(field, plan, tan_e, shader, 0.5, 0.5, no_front_steps=True)
    caps = rates.front_step_caps(plan, ids, occluder, count, field.samples_per_module)
    assert np.all(stepless.rates[occluder] <= caps[ids[occluder]] + 1e-12)
    empty = optimize.optimize_rates(field, replace(plan, dark=np.zeros((n, n), bool)), tan_e,
                                    shader, 0.5, 0.5)
    assert empty.subregions == 0 and empty.history == [] and not empty.rates.any()
