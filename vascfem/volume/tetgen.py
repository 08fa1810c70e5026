"""The TetGen core mesher (`--core-mesher tetgen`): the tetrahedra inside a closed surface, the surface kept as it is.

TetGen (MeshPy's build of TetGen 1.6) runs in a child Python process, so a crash (segfault) or a
hang on a bad surface becomes a MeshingError and never takes the caller down. Switches:
`pq1.414/10o/165YT1e-8m` (radius-edge ratio 1.414, min dihedral 10°, max dihedral 165° in the
optimisation, surface kept: no Steiner points on it) with a size per surface point (`-m`, TetGen's
point metric) = volume_factor × the mean length of its surface edges. TetGen splits a tetrahedron
whose circumradius exceeds the size at one of its vertices and gives each point it inserts the size
interpolated from the tetrahedron it falls in, so the core follows the local wall size and grades
between walls of different sizes; the size bounds the circumradius, it is not an edge length.
Measured on the five shared models (benchmarks/README.md, volume), a core tet's mean edge is a
median 1.26 × the size at the nearest surface point (p10–p90 1.12–1.39), the same near the wall
and further in: with the default 0.8 the core edges match the wall edges. No global volume bound
is added: every inserted point's size is a convex combination of surface sizes.
(The `tetgen` package, TetGen 1.6.0 behind pyvista's wrapper, only takes the sizes as a background
mesh, and that path segfaults in its "Interpolating mesh size" step on every shared model, even
with a single background tetrahedron around the surface; pyvista/tetgen issue 65.)
"""

from __future__ import annotations

import re

import numpy as np

from vascfem.volume.child import run_child

TETGEN_SWITCHES = "pq1.414/10o/165YT1e-8m"


def run_tetgen(points: np.ndarray, triangles: np.ndarray, switches: str, timeout: float,
               sizes: np.ndarray | None = None, size_at=None):
    """Return (nodes, tets, boundary faces) of TetGen run in a child Python process.

    `sizes`: one per point, TetGen's point metrics (the `m` switch uses them). The arrays travel
    through .npz files in a temporary folder (`vascfem.volume.child.run_child`); a crash, a hang
    past `timeout` or a TetGen exception in the child becomes a MeshingError here, naming where
    TetGen found the surface crossing itself. `size_at`: None, or (h, mode, gradation) of an
    external size (`vascfem.volume.core._scaled`): the first mesh is refined (`-r`, the surface kept)
    with the metric h(node) at its inner nodes (`replace`), or the smaller of h(node) and the size
    of the nearest surface point (`min`); TetGen interpolates it linearly, so no gradation is added.
    """
    arrays = {} if sizes is None else {"sizes": np.asarray(sizes, dtype=np.float64)}
    out = run_child("vascfem.volume.tetgen_child", "TetGen",
                    dict(points=points, triangles=triangles.astype(np.int32), switches=switches, **arrays),
                    timeout, len(triangles), where=lambda log: _tetgen_crossings(log, points))
    if size_at is None or sizes is None:
        return out["nodes"], out["tets"], out["faces"]
    from scipy.spatial import cKDTree

    nodes, h, mode = out["nodes"], size_at[0], size_at[1]
    inner = nodes[len(points):]
    metric = np.concatenate([sizes, np.asarray(sizes)[cKDTree(points).query(inner)[1]]])
    given = np.concatenate([np.full(len(points), np.nan), np.asarray(h(inner), dtype=np.float64)])
    ok = np.isfinite(given) & (given > 0)
    metric[ok] = given[ok] if mode == "replace" else np.minimum(metric[ok], given[ok])
    out = run_child("vascfem.volume.tetgen_child", "TetGen",
                    dict(points=nodes, triangles=out["faces"].astype(np.int32), tets=out["tets"],
                         switches="r" + switches.lstrip("p"), sizes=metric),
                    timeout, len(triangles), where=lambda log: _tetgen_crossings(log, points))
    return out["nodes"], out["tets"], out["faces"]


def _tetgen_crossings(log: str, points: np.ndarray) -> str:
    """Return ", k crossings reported, the first near (x, y, z)" from TetGen's log, or ""."""
    facets = re.findall(r"facet triangle: \[(\d+),(\d+),(\d+)\]", log)
    if not facets:
        return ""
    first = points[np.array(facets[0], dtype=np.int64)].mean(axis=0)
    return f", {len(facets)} crossing(s) reported, the first near {np.round(first, 4).tolist()}"
