"""Typed errors. A ``UserError`` is the user's to fix: the CLI prints its one-line message and
exits non-zero without a traceback. Anything else is a bug in shadowqr."""


class ShadowQRError(Exception):
    """Base class of every error shadowqr raises on purpose."""


class UserError(ShadowQRError):
    """Bad input or an impossible request; the message names the problem and the fix."""


class InputError(UserError):
    """The input file cannot be used (missing, unreadable, not a mesh, empty, NaN...)."""


class PlacementError(UserError):
    """The code cannot be placed where asked (off the surface, fold, hole, too curved...)."""


class WallError(PlacementError):
    """The carving would cut into the wall reserve behind it (--min-wall)."""


class HeightError(WallError):
    """The carving would rise above --max-height or cut below --max-depth."""


class PayloadError(UserError):
    """The payload does not fit the requested version / error-correction level."""


class OptionError(UserError):
    """An option is out of range or contradicts another."""


class UnreadableError(UserError):
    """The carved code would not decode; nothing was written (--write-unreadable writes it)."""


class FacesLayersError(UnreadableError):
    """A layer printer would print the code facing its layers (as a top surface), where the
    carving does not read as printed; the message names the orientations that do."""


class OutputError(UserError):
    """An output cannot be written (it exists, it is the input, the disk is full, no
    permission); nothing was written and existing files are unchanged."""


class MissingDependencyError(UserError):
    """An optional part of shadowqr needs a package that is not installed."""
