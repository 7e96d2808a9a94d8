"""Carving: the §4.1 cut, its optimisation (§5), the fallback ladder, the baselines, the mesh
build and the printability checks."""
