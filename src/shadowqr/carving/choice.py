"""Which layout's carving is kept: the first whose full optimized plan reads, else the
shallowest plan any fallback ladder found (``docs/method/fallback.md``). The pipeline runs each
layout as a generator (``Embedder._layout``) that pauses before its ladder; this module drives
them and checks a carving before it is kept."""
from __future__ import annotations

from dataclasses import dataclass, replace

from ..errors import FacesLayersError, HeightError, UnreadableError, UserError, WallError
from ..simulate import readability
from ..surface.model import Model
from . import methods
from .judge import Judge, mean_depth_mm


@dataclass(frozen=True, eq=False)
class Carved:
    """One layout's carving that passed its checks, before its mesh, windows and report (made
    for the chosen layout only)."""

    model: Model
    judge: Judge
    outcome: methods.Outcome
    rotate: float
    reads: bool = True
    """Whether its plan decodes (False only when written with ``--write-unreadable``)."""

    @property
    def mean_depth_mm(self) -> float:
        return mean_depth_mm(self.outcome.carving.displacement(self.judge.spot.field))


def first_that_reads(layouts, attempts) -> tuple[Carved, str | None]:
    """Run the layouts in order: the first whose full optimized plan reads wins; if none does,
    every layout's fallback ladder runs and the shallowest plan that reads wins (the first
    layout on a tie, the §4.1 carving only if no ladder found a plan). A layout that fails a
    check of its own (hidden by the model, the wall, the height caps) gives way to the next;
    the error comes only when none passes. Returns the winner and the one warning saying what
    was carved instead and why (None when the first layout's plan read)."""
    paused, refused = [], []
    for k, attempt in enumerate(attempts):
        try:
            chosen, reason = _until_fallback(attempt)
        except FacesLayersError:
            raise                        # the orientation, not the layout: every turn faces it
        except UserError as exc:
            refused.append((k, exc))
            continue
        if chosen is not None:
            if not k:
                return chosen, None
            grid, rotate = layouts[k]
            return chosen, (f"{_failed(layouts, paused, refused)}; turned the code {rotate:g}° "
                            f"(mask {grid.mask}) instead, whose optimized carving reads")
        paused.append((k, reason))
    done, late = [], []
    for k, _ in paused:
        try:
            done.append((k, _resume(attempts[k])))
        except UserError as exc:
            late.append((k, exc))
    if not done:
        raise _best_refusal(late + refused, len(layouts))
    usable = [d for d in done if d[1].outcome.method != "initial (fallback)"] or done
    k, chosen = min(usable, key=lambda d: d[1].mean_depth_mm)
    instead = chosen.outcome.fallback_plan
    failed, why = _failed(layouts, paused, refused), ""
    if len(paused) + len(refused) > 1:
        grid, rotate = layouts[k]
        failed += ", and so did every other turn's"
        instead += f" of mask {grid.mask} turned {rotate:g}°"
        why = " (of the plans that read, the shallowest)" if len(usable) > 1 else ""
    return chosen, f"{failed}; carved {instead} instead{why}"


def _failed(layouts, paused, refused) -> str:
    """Why the first layout was not carved as planned, for the warning."""
    (k, why), = sorted(paused + refused, key=lambda item: item[0])[:1]
    grid, turn = layouts[k]
    which = f"the optimized carving of mask {grid.mask} turned {turn:g}°" \
        if len(layouts) > 1 else "the optimized carving"
    return f"{which} failed its check ({why})"


def _best_refusal(refusals, count: int) -> UserError:
    """The error of the layout that got furthest (through its fallback ladder first), the
    preferred one on a tie, saying that the others failed too."""
    k, error = refusals[0]
    if count == 1:
        return error
    return type(error)(f"{error} (and none of the other {count - 1} layouts, other turns "
                       "and masks, passed either)")


def _until_fallback(attempt) -> tuple[Carved | None, str | None]:
    """Run an ``Embedder._layout`` attempt: ``(result, None)`` if it finished, ``(None, why)`` if its
    full optimized plan failed and it paused before the fallback ladder."""
    try:
        return None, next(attempt)
    except StopIteration as finished:
        return finished.value, None


def _resume(attempt) -> Carved:
    """Finish a paused ``Embedder._layout`` attempt (its fallback ladder)."""
    try:
        next(attempt)
    except StopIteration as finished:
        return finished.value
    raise AssertionError("an embed attempt paused twice")


def checked(carved: Carved) -> Carved:
    """``carved``, unless it will not read or print (then the refusal)."""
    judge, outcome = carved.judge, carved.outcome
    write_anyway = judge.options.write_unreadable
    wall = judge.wall_problem(outcome.carving)
    if wall is not None and not write_anyway:
        raise WallError(wall)
    height = judge.height_problem(outcome.carving)
    if height is not None and not write_anyway:
        raise HeightError(height)
    reason = readability.failure_reason(outcome.readable)
    if reason is not None and not write_anyway:
        raise UnreadableError(f"the carved code would not decode: {reason}; try a larger "
                              "--module-size, a flatter spot, or --write-unreadable to write "
                              "it anyway")
    return replace(carved, reads=reason is None)
