"""Where a code goes: the ranked spot search, automatic module size, spot previews."""
from .search import (check_spots, find_spots, largest_module_size, parse_box, parse_side,
                     preview_spots, resolve_auto, resolve_auto_at)

__all__ = ["check_spots", "find_spots", "largest_module_size", "parse_box", "parse_side",
           "preview_spots", "resolve_auto", "resolve_auto_at"]
