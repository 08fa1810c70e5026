"""The kernels a demo run compiles from Python, in that order: (kernel, argument types as an
expression over numba.core.types, CPU s to compile from an empty cache), for the background
warm-up in vascfem.base.warmup. Written by `python benchmarks/cold_start.py --record`; do not edit."""

SIGNATURES = (
    ('vascfem.geometry.intersections._crossing_pairs', "(Array(float64, 2, 'C'), Array(int64, 2, 'C'), Array(float64, 2, 'C'), Array(float64, 2, 'C'), Array(int64, 1, 'C'), Array(int64, 1, 'C'), Array(int64, 1, 'C'), Array(float64, 1, 'C'), float64, Array(int64, 2, 'C'), )", 2.76),
    ('vascfem.centerlines.tube._tube_serial', "(Array(float64, 2, 'C'), Array(int64, 1, 'C'), Array(float64, 1, 'C'), Array(int64, 1, 'C'), Array(float64, 1, 'C'), Tuple((Array(float64, 2, 'C'), Array(float64, 1, 'C'), Array(float64, 2, 'C'), Array(float64, 1, 'C'), Array(float64, 2, 'C'), Array(float64, 1, 'C'), Array(float64, 1, 'C'), Array(float64, 2, 'C'), Array(float64, 1, 'C'), Array(float64, 1, 'C'), Array(float64, 2, 'C'), Array(float64, 1, 'C'), Array(float64, 1, 'C'), )), )", 1.55),
    ('vascfem.remesh.flip.flip_pass', "(Array(float64, 2, 'C'), Array(int8, 1, 'C'), Array(int64, 1, 'C'), Array(int64, 1, 'C'), Array(int64, 2, 'C'), Array(int32, 1, 'C'), Array(boolean, 1, 'C'), Array(int64, 1, 'C'), Array(int64, 1, 'C'), float64, float64, boolean, int64, )", 3.57),
    ('vascfem.remesh.split.split_pass', "(Array(float64, 2, 'C'), Array(float64, 1, 'C'), Array(int8, 1, 'C'), Array(int64, 1, 'C'), Array(int64, 1, 'C'), Array(boolean, 1, 'C'), Array(int8, 1, 'C'), Array(int64, 1, 'C'), Array(int64, 2, 'C'), Array(int32, 1, 'C'), Array(boolean, 1, 'C'), Array(int64, 1, 'C'), Array(int64, 1, 'C'), float64, )", 1.22),
    ('vascfem.remesh.halfedge.entity_range', "(Array(int64, 2, 'C'), Array(int32, 1, 'C'), Array(boolean, 1, 'C'), Array(int64, 1, 'C'), )", 0.53),
    ('vascfem.remesh.collapse.collapse_pass', "(Array(float64, 2, 'C'), Array(float64, 1, 'C'), Array(int8, 1, 'C'), Array(int64, 1, 'C'), Array(int64, 1, 'C'), Array(boolean, 1, 'C'), Array(int64, 2, 'C'), Array(int32, 1, 'C'), Array(boolean, 1, 'C'), Array(int64, 1, 'C'), Array(int64, 1, 'C'), float64, float64, float64, int64, int64, float64, )", 3.10),
    ('vascfem.remesh.relax.relaxed_positions', "(Array(float64, 2, 'C'), Array(float64, 1, 'C'), Array(int8, 1, 'C'), Array(int64, 1, 'C'), Array(boolean, 1, 'C'), Array(int64, 2, 'C'), Array(int32, 1, 'C'), Array(int64, 1, 'C'), Array(int64, 1, 'C'), float64, )", 0.95),
    ('vascfem.geometry.locator._closest_on_candidates', "(Array(float64, 2, 'C'), Array(float64, 2, 'C'), Array(int64, 2, 'C'), Array(int64, 1, 'C'), Array(int64, 1, 'C'), Array(float64, 1, 'C'), Array(int64, 1, 'C'), Array(float64, 2, 'C'), )", 1.12),
    ('vascfem.geometry.locator._bin_boxes', "(Array(int64, 2, 'C'), Array(int64, 2, 'C'), Array(int64, 1, 'C'), )", 0.87),
    ('vascfem.geometry.locator._grid_closest', "(Array(float64, 2, 'C'), Array(float64, 2, 'C'), Array(int64, 2, 'C'), Array(int64, 1, 'C'), Array(float64, 2, 'C'), Array(float64, 1, 'C'), Array(int64, 1, 'C'), Array(float64, 1, 'C'), Array(int64, 1, 'C'), float64, int64, Array(float64, 1, 'C'), Array(int64, 1, 'C'), Array(float64, 2, 'C'), )", 1.24),
    ('vascfem.geometry.projection.closest_on_segments', "(Array(float64, 2, 'C'), Array(float64, 2, 'C'), Array(float64, 2, 'C'), Array(int64, 1, 'C'), Array(int64, 1, 'C'), )", 0.83),
    ('vascfem.remesh.relax.turned_triangles', "(Array(float64, 2, 'C'), Array(float64, 2, 'C'), Array(int64, 2, 'C'), Array(boolean, 1, 'C'), Array(int64, 1, 'C'), float64, )", 0.29),
    ('vascfem.geometry.intersections._first_hits', "(Array(float64, 2, 'C'), Array(int64, 2, 'C'), Array(float64, 2, 'C'), Array(float64, 2, 'C'), Array(int64, 1, 'C'), Array(int64, 1, 'C'), Array(int64, 1, 'C'), Array(float64, 1, 'C'), float64, Array(float64, 2, 'C'), Array(float64, 2, 'C'), Array(int64, 1, 'C'), Array(float64, 1, 'C'), Array(float64, 1, 'C'), )", 2.18),
    ('vascfem.volume.measures._tet_volumes', "(Array(float64, 2, 'C'), Array(int64, 2, 'C'), )", 0.27),
    ('vascfem.volume.measures._dihedral_angles', "(Array(float64, 2, 'C'), Array(int64, 2, 'C'), Array(int64, 2, 'C'), Array(int64, 2, 'C'), )", 0.46),
    ('vascfem.volume.measures._sorted_columns', "(Array(int64, 2, 'C'), Array(int64, 1, 'C'), )", 0.27),
    ('vascfem.geometry.topology._row_ids', "(Array(int64, 2, 'C'), int64, )", 1.05),
    ('vascfem.highorder.jacobian.gather_node_major', "(Array(float64, 2, 'C'), Array(int64, 2, 'C'), )", 0.22),
    ('vascfem.highorder.jacobian._det3_samples', "(Array(float64, 4, 'C'), )", 0.33),
)
