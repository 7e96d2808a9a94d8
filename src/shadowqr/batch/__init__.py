"""Batches: a unique code on every part (``shadowqr batch``, ``shadowqr.batch``).

``payloads`` reads the rows and names the parts, ``run`` settles the shared spot and light and
drives the parts, ``work`` carves one part, ``executors`` runs them (this process, a local
process pool, Dask), ``manifest`` records them and decides what a resumed batch keeps.
"""
from .run import Interrupted, batch

__all__ = ["batch", "Interrupted"]
