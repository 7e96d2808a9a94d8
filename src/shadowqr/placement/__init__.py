"""Where a code goes: the ranked spot search, automatic module size, spot previews."""
from .filters import parse_box, parse_side
from .find import check_spots, find_spots, resolve_auto_at
from .preview import preview_spots
from .sizing import largest_module_size, resolve_auto

__all__ = ["check_spots", "find_spots", "largest_module_size", "parse_box", "parse_side",
           "preview_spots", "resolve_auto", "resolve_auto_at"]
