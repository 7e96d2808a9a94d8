"""The carving methods: the paper's optimized carving (§5), its §4.1 initial carving, and the
baselines (plain engraving, self-shadow pits) used to compare against.

``carve_layout`` is a generator: with the optimized method it pauses, yielding why, when the
full optimized plan fails its check, and runs the fallback ladder only when resumed (``embed``
tries the other quarter turns in between).
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Generator

import numpy as np

from ..simulate import readability
from . import baselines, fallback, optimize


@dataclass(frozen=True, eq=False)
class Outcome:
    """The plan carved for one layout and what the report says about how it was found."""

    plan: object
    """The CarvePlan carved (colours, rates, tilts)."""
    carving: object
    """Its Carving (sample and lattice heights)."""
    images: object
    """Its simulated Images (U, Qa, Qad)."""
    readable: object
    """The Readability the method is judged by (lit image; ambient for pits)."""
    method: str
    """``metrics.method``: the method, or the fallback plan that was carved instead."""
    fallback_plan: str | None = None
    """What the warning says was carved instead of the full optimized plan."""
    module_plan: optimize.ModulePlan | None = None
    history: tuple = ()
    raised_quiet: int = 0
    baseline_info: dict | None = None


def carve_layout(judge) -> Generator[str, None, Outcome]:
    """Carve the layout ``judge`` holds with ``judge.options.method``."""
    options = judge.options
    plan = judge.initial_plan()
    carving, images = judge.evaluate(plan, "initial")
    if options.method == "optimized":
        return (yield from _optimized(judge, plan, carving, images))
    baseline_info = None
    if options.method in ("engrave", "pit"):
        carving, images, baseline_info = _baseline(judge, plan)
    if options.method == "pit":
        # The self-shadow method is designed to read under ambient light: judge it there.
        readable = readability.readability(images.Qa, judge.grid, options.samples_per_module)
    else:
        readable = judge.readable(plan, images)
    return Outcome(plan=plan, carving=carving, images=images, readable=readable,
                   method=options.method, baseline_info=baseline_info)


def _baseline(judge, plan):
    """A baseline's carving in place of the paper's (checks, report and build are shared)."""
    options, field = judge.options, judge.field
    with judge.timer.stage("carve"):
        if options.method == "engrave":
            carving = baselines.engrave(field, plan.dark, options.depth_mm)
            info = {"depth_mm": float(options.depth_mm)}
        else:
            carving, info = baselines.pit(field, plan.dark, judge.grid.padded_function(),
                                          judge.shader)
    with judge.timer.stage("shade"):
        images = judge.shader.images(field.heights_mm, carving.sample_heights_mm,
                                     judge.light_frame)
    judge.record(options.method, carving, images)
    return carving, images, info


def _optimized(judge, plan, carving, images) -> Generator[str, None, Outcome]:
    """Module flips (§5.2), carving rates (§5.3), brightness compensation (§5.4); the plan
    must read, keep the wall and read with the light a little off, or the ladder runs."""
    options, timer = judge.options, judge.timer
    with timer.stage("modules"):
        module_plan = optimize.optimize_modules(judge.grid, plan.light_axis, options.ecc_budget)
    flipped = replace(plan, dark=module_plan.dark)
    judge.evaluate(flipped, "modules")
    with timer.stage("carve"):
        rates = optimize.optimize_rates(judge.field, flipped, judge.tan_e, judge.shader,
                                        options.alpha, options.beta, tan_low=judge.tan_low,
                                        inward_limit=judge.inward_limit_or_none(),
                                        max_height_mm=options.max_height_mm)
    rated = replace(flipped, rates=rates.rates)
    carving_opt, images_opt = judge.evaluate(rated, "carve")
    final, carving_opt, images_opt = judge.post_process(rated, carving_opt, images_opt, "post")
    if "post" not in judge.stages:
        judge.stages["post"] = judge.stages["carve"]
        judge.depths["post"] = judge.depths["carve"]
    readable = judge.readable(final, images_opt)
    refused = judge.refusal(final, carving_opt, readable)
    if refused is None:
        return Outcome(plan=final, carving=carving_opt, images=images_opt, readable=readable,
                       method="optimized", module_plan=module_plan,
                       history=tuple(rates.history),
                       raised_quiet=rates.raised_quiet_zone_modules)
    yield str(refused)
    step = fallback.first_plan_that_reads(judge, plan, flipped, rates)
    if step is None:
        if not options.write_unreadable and (judge.wall_problem(carving) or
                                             judge.height_problem(carving)):
            # The §4.1 carving is the deepest of all: the optimized plan's reason is the one
            # that says what to change.
            raise type(refused)(f"no carving here passes its checks; the optimized one: "
                                f"{refused}")
        return Outcome(plan=plan, carving=carving, images=images,
                       readable=judge.readable(plan, images), method="initial (fallback)",
                       fallback_plan="the §4.1 initial carving",
                       history=tuple(rates.history), raised_quiet=0)
    if step.unflipped:
        module_plan = optimize.ModulePlan(
            dark=plan.dark, flipped=[], budget_used=np.zeros_like(module_plan.budget_used),
            budget_allowed=module_plan.budget_allowed)
    return Outcome(plan=step.plan, carving=step.carving, images=step.images,
                   readable=step.readable, method=f"optimized ({step.label})",
                   fallback_plan=step.what, module_plan=module_plan,
                   history=tuple(step.history if step.history is not None else rates.history),
                   raised_quiet=step.raised_quiet)
