"""The kernels a demo run compiles from Python, in that order: (kernel, argument types as an
expression over numba.core.types, CPU s to compile from an empty cache), for the background
warm-up in vascfem.jit. Written by `python benchmarks/cold_start.py --record`; do not edit."""

SIGNATURES = (
    ('vascfem.geometry.intersections._crossing_pairs', "(Array(float64, 2, 'C'), Array(int64, 2, 'C'), Array(float64, 2, 'C'), Array(float64, 2, 'C'), Array(int64, 1, 'C'), Array(int64, 1, 'C'), Array(int64, 1, 'C'), Array(float64, 1, 'C'), float64, Array(int64, 2, 'C'), )", 3.27),
    ('vascfem.centerlines.tube._tube_serial', "(Array(float64, 2, 'C'), Array(int64, 1, 'C'), Array(float64, 1, 'C'), Array(int64, 1, 'C'), Array(float64, 1, 'C'), Tuple((Array(float64, 2, 'C'), Array(float64, 1, 'C'), Array(float64, 2, 'C'), Array(float64, 1, 'C'), Array(float64, 2, 'C'), Array(float64, 1, 'C'), Array(float64, 1, 'C'), Array(float64, 2, 'C'), Array(float64, 1, 'C'), Array(float64, 1, 'C'), Array(float64, 2, 'C'), Array(float64, 1, 'C'), Array(float64, 1, 'C'), )), )", 2.10),
    ('vascfem.remesh.kernels.flip_pass', "(Array(float64, 2, 'C'), Array(int8, 1, 'C'), Array(int64, 1, 'C'), Array(int64, 1, 'C'), Array(int64, 2, 'C'), Array(int32, 1, 'C'), Array(boolean, 1, 'C'), Array(int64, 1, 'C'), Array(int64, 1, 'C'), float64, float64, boolean, int64, )", 4.45),
    ('vascfem.remesh.kernels.split_pass', "(Array(float64, 2, 'C'), Array(float64, 1, 'C'), Array(int8, 1, 'C'), Array(int64, 1, 'C'), Array(int64, 1, 'C'), Array(boolean, 1, 'C'), Array(int8, 1, 'C'), Array(int64, 1, 'C'), Array(int64, 2, 'C'), Array(int32, 1, 'C'), Array(boolean, 1, 'C'), Array(int64, 1, 'C'), Array(int64, 1, 'C'), float64, )", 1.31),
    ('vascfem.remesh.kernels.entity_range', "(Array(int64, 2, 'C'), Array(int32, 1, 'C'), Array(boolean, 1, 'C'), Array(int64, 1, 'C'), )", 0.65),
    ('vascfem.remesh.kernels.collapse_pass', "(Array(float64, 2, 'C'), Array(float64, 1, 'C'), Array(int8, 1, 'C'), Array(int64, 1, 'C'), Array(int64, 1, 'C'), Array(boolean, 1, 'C'), Array(int64, 2, 'C'), Array(int32, 1, 'C'), Array(boolean, 1, 'C'), Array(int64, 1, 'C'), Array(int64, 1, 'C'), float64, float64, float64, int64, int64, float64, )", 3.79),
    ('vascfem.remesh.kernels.relaxed_positions', "(Array(float64, 2, 'C'), Array(float64, 1, 'C'), Array(int8, 1, 'C'), Array(int64, 1, 'C'), Array(boolean, 1, 'C'), Array(int64, 2, 'C'), Array(int32, 1, 'C'), Array(int64, 1, 'C'), Array(int64, 1, 'C'), float64, )", 1.05),
    ('vascfem.geometry.locator._closest_on_candidates', "(Array(float64, 2, 'C'), Array(float64, 2, 'C'), Array(int64, 2, 'C'), Array(int64, 1, 'C'), Array(int64, 1, 'C'), Array(float64, 1, 'C'), Array(int64, 1, 'C'), Array(float64, 2, 'C'), )", 1.45),
    ('vascfem.geometry.locator._bin_boxes', "(Array(int64, 2, 'C'), Array(int64, 2, 'C'), Array(int64, 1, 'C'), )", 0.69),
    ('vascfem.geometry.locator._grid_closest', "(Array(float64, 2, 'C'), Array(float64, 2, 'C'), Array(int64, 2, 'C'), Array(int64, 1, 'C'), Array(float64, 2, 'C'), Array(float64, 1, 'C'), Array(int64, 1, 'C'), Array(float64, 1, 'C'), Array(int64, 1, 'C'), float64, int64, Array(float64, 1, 'C'), Array(int64, 1, 'C'), Array(float64, 2, 'C'), )", 1.59),
    ('vascfem.geometry.projection.closest_on_segments', "(Array(float64, 2, 'C'), Array(float64, 2, 'C'), Array(float64, 2, 'C'), Array(int64, 1, 'C'), Array(int64, 1, 'C'), )", 0.55),
    ('vascfem.remesh.kernels.turned_triangles', "(Array(float64, 2, 'C'), Array(float64, 2, 'C'), Array(int64, 2, 'C'), Array(boolean, 1, 'C'), Array(int64, 1, 'C'), float64, )", 0.32),
    ('vascfem.geometry.intersections._first_hits', "(Array(float64, 2, 'C'), Array(int64, 2, 'C'), Array(float64, 2, 'C'), Array(float64, 2, 'C'), Array(int64, 1, 'C'), Array(int64, 1, 'C'), Array(int64, 1, 'C'), Array(float64, 1, 'C'), float64, Array(float64, 2, 'C'), Array(float64, 2, 'C'), Array(int64, 1, 'C'), Array(float64, 1, 'C'), Array(float64, 1, 'C'), )", 2.80),
    ('vascfem.geometry.topology._row_ids', "(Array(int64, 2, 'C'), int64, )", 1.20),
    ('vascfem.highorder.jacobian.gather_node_major', "(Array(float64, 2, 'C'), Array(int64, 2, 'C'), )", 0.25),
    ('vascfem.highorder.jacobian._det3_samples', "(Array(float64, 4, 'C'), )", 0.36),
)
