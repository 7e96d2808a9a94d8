"""Which QR symbol to carve and its quarter turn on the surface."""
from __future__ import annotations

from ..code import qr
from ..config import Options
from ..datatypes import ModuleGrid
from . import optimize


def choose_symbol(text: str, options: Options) -> tuple[ModuleGrid, float]:
    """The QR symbol to carve and its quarter turn on the surface (``rotate_deg``).

    segno encodes ``text`` and picks the mask by the ISO 18004 penalty rules. With the optimized
    method and no ``mask`` given, the eight masks of the same version and level compete too:
    the mask and turn whose black runs along the light, after the module optimization, are
    cheapest to carve win (segno's mask on a tie). ``rotate_deg`` given keeps the turn.
    """
    return choose_layouts(text, options)[0]


def choose_layouts(text: str, options: Options) -> list[tuple[ModuleGrid, float]]:
    """``choose_symbol``'s choice, then (optimized method, automatic turn) the cheapest symbol of
    each other quarter turn: what ``embed`` tries when the first one's optimized carving fails
    its check (the turn moves the finder patterns to other corners of the spot)."""
    base = qr.encode(text, version=options.version, ecc=options.ecc, mask=options.mask)
    grids = [base]
    if options.method == "optimized" and options.mask is None:
        grids += [qr.encode(text, version=base.version, ecc=base.ecc, mask=m)
                  for m in range(8) if m != base.mask]
    if options.rotate_deg is None:
        turns = [0, 1, 2, 3]
    else:
        turns = [int(round(options.rotate_deg / 90.0)) % 4]
    budget = options.ecc_budget if options.method == "optimized" else None
    layouts = optimize.layout_order(grids, turns, budget)
    if options.method != "optimized":
        layouts = layouts[:1]
    return [(grids[index], 90.0 * turn if options.rotate_deg is None
             else float(options.rotate_deg)) for index, turn in layouts]
