"""'Where it fails and why' in ``suite.md``: observations computed from the runs (the numbers and
lists come from the records; the explanations are fixed text)."""
from __future__ import annotations

import numpy as np

from benchmarks.common import yes_no
from benchmarks.suite_matrix import Suite, elevation_label
from shadowqr.config import Options

_OPT = Options()


def _where(r: dict) -> str:
    return f"{r['model']} v{r['version']} {elevation_label(r)}"


def observations(suite: Suite) -> list[str]:
    """The lines of the section, one bullet per observation."""
    ok = [r for r in suite.records if r["ok"]]
    opt = [r for r in ok if r["method"] == "optimized"]
    out = ["### Where it fails and why", ""]
    out += _depth_against_pits(suite, opt)
    out += _disparity_against_engraving(suite, opt)
    out += _engraving_shadows(ok)
    out += _unobtrusiveness(ok, opt)
    out += _capped_pits(ok)
    out += _thin_wall(ok)
    out += _own_checks_against_verifier(ok)
    out += _compensation(opt)
    return out


def _depth_against_pits(suite: Suite, opt: list[dict]) -> list[str]:
    """Where D̄ opt / pit ≤ 0.5 holds, why it follows the light, and the maximum depths."""
    pairs = []
    for r in opt:
        p = suite.find(r["model"], r["version"], r["elevation_requested"], "pit")
        if p is not None and p["ok"] and r["decoded"] and p["decoded"] and p["mean_depth_mm"]:
            pairs.append((r["elevation_used"], r["mean_depth_mm"] / p["mean_depth_mm"], r, p))
    if not pairs:
        return []
    out = []
    met = [e for e, q, _, _ in pairs if q <= 0.5]
    miss = [(e, r) for e, q, r, _ in pairs if q > 0.5]
    text = "- **D̄ opt / pit ≤ 0.5** "
    text += (f"at light elevations {min(met):.1f}–{max(met):.1f}°" if met else "nowhere")
    if miss:
        text += (f"; missed at {min(e for e, _ in miss):.1f}–{max(e for e, _ in miss):.1f}° ("
                 + ", ".join(sorted({r["model"] for _, r in miss})) + ")")
    out.append(text + ".")
    if len(pairs) > 2:
        e = np.array([p[0] for p in pairs])
        q = np.array([p[1] for p in pairs])
        out.append(
            f"- The ratio follows the light elevation (correlation r = "
            f"{np.corrcoef(e, q)[0, 1]:.2f} over {len(pairs)} settings). Why: the shadow "
            "carving of §4.1 sinks a black run until the light's shadow covers it, so its "
            "depth grows with tan(elevation) × the run length (and §5 only roughly halves "
            "it), while a pit's depth is set by the module size alone (ambient occlusion of "
            "a square hole) and does not depend on any light. The automatic elevation is "
            "the lowest one that still lights every white module "
            f"(+{_OPT.elevation_margin_deg:g}°, at least {_OPT.elevation_floor_deg:g}°): "
            f"flat spots get {_OPT.elevation_floor_deg:g}°, curved ones much more, and on a "
            "curved spot the more the larger the code (higher version) — there the paper's "
            "carving is as deep as the pits or deeper. On the flat box the ratio hardly "
            "depends on the version; the light elevation decides.")
    deep = [(r["max_depth_mm"], p["max_depth_mm"], r) for _, _, r, p in pairs]
    worst = max(deep, key=lambda d: d[0] / max(d[1], 1e-9))
    out.append(f"- Maximum depths: the paper's method reaches {min(d[0] for d in deep):.2f}–"
               f"{max(d[0] for d in deep):.2f} mm, the pits {min(d[1] for d in deep):.2f}–"
               f"{max(d[1] for d in deep):.2f} mm (largest gap: {worst[0]:.2f} vs "
               f"{worst[1]:.2f} mm at {_where(worst[2])}): a low D̄ hides a few deep cuts "
               "(outward ones included), which matter for the wall behind and for printing.")
    return out


def _disparity_against_engraving(suite: Suite, opt: list[dict]) -> list[str]:
    worse = []
    for r in opt:
        for label in ("engrave 1.0", "engrave 2.0"):
            e = suite.find(r["model"], r["version"], r["elevation_requested"], label)
            if e is not None and e["ok"] and r["visual_disparity"] >= e["visual_disparity"]:
                worse.append(f"{_where(r)} vs {label} ({r['visual_disparity']:.4f} ≥ "
                             f"{e['visual_disparity']:.4f}; the engraving "
                             f"{'decodes' if e['decoded'] else 'does not decode'} under the "
                             "light)")
    if not worse:
        return []
    return ["- **Visual disparity**: the paper's method is *not* below the engraving in: "
            + "; ".join(worse) + ". These are the steep-light spots where its carving is "
            "deep (see above)."]


def _engraving_shadows(ok: list[dict]) -> list[str]:
    """On the flat box: the shadow length (in modules) where an engraving stops decoding."""
    eng = [r for r in ok if r["method"].startswith("engrave") and r["model"] == "box"]

    def shadow_modules(r):
        d = float(r["method"].split()[1])
        return d / np.tan(np.radians(r["elevation_used"])) / 1.5

    good = [shadow_modules(r) for r in eng if r["decoded"]]
    bad = [shadow_modules(r) for r in eng if not r["decoded"]]
    if not (good and bad):
        return []
    return [f"- Engraving under the directional light (flat box): it decodes when the "
            f"shadow of a pit's wall, depth / tan(elevation), is "
            f"{min(good):.1f}–{max(good):.1f} modules long, and fails at "
            f"{min(bad):.1f}–{max(bad):.1f} modules: the floor of a longer black run "
            "is lit again and reads white."]


def _unobtrusiveness(ok: list[dict], opt: list[dict]) -> list[str]:
    vis = [r for r in opt if r["ambient_decoded"]]
    pits = [r for r in ok if r["method"] == "pit"]
    engravings = [r for r in ok if r["method"].startswith("engrave")]
    return [f"- Unobtrusiveness: the paper's method reads under ambient light alone (own "
            f"check) in {len(vis)} of {len(opt)} runs"
            + (": " + ", ".join(_where(r) for r in vis) if vis else "")
            + f"; pits in {sum(bool(r['ambient_decoded']) for r in pits)}"
            f" of {len(pits)} (they are meant to), engravings in "
            f"{sum(bool(r['ambient_decoded']) for r in engravings)}"
            f" of {len(engravings)}."]


def _capped_pits(ok: list[dict]) -> list[str]:
    capped = [r for r in ok if r["method"] == "pit" and r["pit_unsatisfied"]]
    if not capped:
        return []
    return ["- Pits at the 10 mm depth cap: " + ", ".join(
        f"{_where(r)} ({r['pit_unsatisfied']})" for r in capped) + "."]


def _thin_wall(ok: list[dict]) -> list[str]:
    walls = [r for r in ok if r["wall_note"]]
    if not walls:
        return []
    kinds = sorted({f"{r['method']}: {r['wall_note']}" for r in walls})
    return ["- Thin wall: forced baselines cut into the 0.8 mm wall reserve, the "
            "pipeline skipping its wall check under `write_unreadable` without a warning in the "
            "report (" + "; ".join(kinds) + f"; {len(walls)} runs, all on the "
            + ", ".join(sorted({r["model"] for r in walls})) + "), and the output "
            + ("is still reported watertight" if all(r["watertight_out"] for r in walls)
               else "is not always watertight") + ". initial (§4.1) is refused there "
            "(wall check), optimized stays within the reserve."]


def _own_checks_against_verifier(ok: list[dict]) -> list[str]:
    disagree = []
    for r in ok:
        if "verify_passed" not in r:
            continue
        if r["method"] == "pit":
            if r["verify_ambient_read"] != bool(r["decoded"]):
                disagree.append(f"{_where(r)} pit: own ambient check {yes_no(r['decoded'])}, "
                                f"verifier's ambient photo {yes_no(r['verify_ambient_read'])}")
        else:
            own = bool(r["decoded"]) and not r["ambient_decoded"]
            if own != r["verify_passed"]:
                disagree.append(f"{_where(r)} {r['method']}: own checks say "
                                f"{'pass' if own else 'fail'}, verifier "
                                f"{'passed' if r['verify_passed'] else 'failed'}")
    pit_v = [r for r in ok if r["method"] == "pit" and "verify_passed" in r]
    text = ("- Own checks vs the independent verifier: "
            + ("; ".join(disagree) if disagree else "they agree in every verified run") + ".")
    if pit_v:
        dark = sum(not r["verify_conditions"].get(0.0, False) for r in pit_v)
        amb = sum(r["verify_ambient_read"] for r in pit_v)
        text += (f" Pits: the verifier reads {amb} of {len(pit_v)} under ambient light (what the "
                 f"method is for) and fails {dark} of {len(pit_v)} under the directional design "
                 "light (the pit walls cast hard shadows across the code), so its verdict, made "
                 "for the paper's method, is 'failed' for them by construction.")
    return [text]


def _compensation(opt: list[dict]) -> list[str]:
    comp = [r for r in opt if r.get("compensated_modules")]
    return [f"- Brightness compensation (§5.4) changed modules in {len(comp)} of {len(opt)} "
            "optimized runs" + (" — at the default 7° light margin every white module is "
                                "bright enough; with less margin it does work (optimize.md "
                                "§6)." if not comp else ".")]
