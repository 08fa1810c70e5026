"""Explicit surface remeshing T0 -> T (split, collapse, flip, relax, project), the driver and its compiled kernels."""
