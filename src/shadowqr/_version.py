"""The package version, in a module of its own so that anything may import it without
importing the package (no loop through ``__init__``)."""
__version__ = "0.1.0"
