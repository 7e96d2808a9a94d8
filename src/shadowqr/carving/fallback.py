"""The fallback ladder: what is carved when the full optimized plan fails its check.

The plans are tried shallowest first and the first that reads (and keeps the wall, and reads
with the light a little off) is carved; ``docs/method/fallback.md`` explains the order.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

from . import optimize

#: The optimized carving rates scaled down in turn (0 = the module flips alone).
FALLBACK_RATE_SCALES = (0.75, 0.5, 0.35, 0.25, 0.15, 0.0)


@dataclass(frozen=True, eq=False)
class Step:
    """A rung of the ladder that reads: its plan, carving, images and decode."""

    plan: object
    carving: object
    images: object
    readable: object
    label: str
    """Short name for ``metrics.method``: ``optimized (<label>)``."""
    what: str
    """What the warning says was carved."""
    unflipped: bool
    """The plan carves the symbol's own colours (no module flips)."""
    history: list | None
    """The rate optimization's history when this rung optimized its own rates."""
    raised_quiet: int


def first_plan_that_reads(judge, plan, flipped, rates) -> Step | None:
    """The first rung whose post-processed plan passes ``judge.problem``, or None."""
    for base, source, scale, label, what in _rungs(judge, plan, flipped, rates):
        trial = replace(base, rates=scale * source.rates)
        trial, carving, images = judge.post_process(
            trial, *judge.evaluate(trial, "fallback"), "fallback")
        readable = judge.readable(trial, images)
        if judge.problem(trial, carving, readable) is None:
            return Step(plan=trial, carving=carving, images=images, readable=readable,
                        label=label, what=what, unflipped=base is plan,
                        history=None if source is rates else source.history,
                        raised_quiet=source.raised_quiet_zone_modules if scale else 0)
    return None


def _rungs(judge, plan, flipped, rates):
    """(colours, rates, scale, label, what the warning says), shallowest first: the rates
    optimized again without lit steps in front of black modules, the optimized rates scaled
    down step by step, the module flips alone, then rates optimized for the unflipped code
    (the flips' share of the error correction back for the light's errors)."""
    stepless = _reoptimized(judge, flipped, no_front_steps=True)
    yield flipped, stepless, 1.0, "no lit steps", \
        "the optimized carving with no lit steps in front of black modules"
    for f in FALLBACK_RATE_SCALES:
        if f:
            yield flipped, rates, f, f"rates x{f:g}", \
                f"the optimized carving with its rates scaled by {f:g}"
        else:
            yield flipped, rates, 0.0, "flips only", "the module flips alone (no carving rates)"
    for no_steps in (False, True):
        unflipped = _reoptimized(judge, plan, no_front_steps=no_steps)
        yield plan, unflipped, 1.0, "no flips, no lit steps" if no_steps else "no flips", \
            "the carving optimized for the code without module flips" + (
                " or lit steps in front of black modules" if no_steps else "")


def _reoptimized(judge, plan, *, no_front_steps: bool):
    options = judge.options
    with judge.timer.stage("carve"):
        return optimize.optimize_rates(judge.field, plan, judge.tan_e, judge.shader,
                                       options.alpha, options.beta, tan_low=judge.tan_low,
                                       inward_limit=judge.inward_limit_or_none(),
                                       max_height_mm=options.max_height_mm,
                                       no_front_steps=no_front_steps)
