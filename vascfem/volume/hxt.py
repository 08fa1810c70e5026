"""The Gmsh HXT core mesher (`--core-mesher hxt`): the tetrahedra inside a closed surface, the surface
kept as it is.

HXT (Marot, Pellerin, Remacle 2019: parallel Delaunay, `Mesh.Algorithm3D = 10`) runs in a child
Python process (`vascfem.volume.hxt_child`, the same isolation as TetGen's). The surface goes in
as one discrete surface bounding one discrete volume, its nodes tagged 1..n in point order, so
Gmsh neither remeshes nor reparametrises it: HXT recovers the triangles as they are and inserts
points only inside (checked after, like TetGen's output). A triangle missing from the Delaunay
tetrahedralisation of the surface points makes HXT run its whole boundary recovery (TetGen's, on a copy of
the mesh: 0.5 of 1.5 s on cerebral_arteries for 4 missing triangles); the remesher's last pass leaves none
(`vascfem.remesh.flip.delaunay_pass`), so HXT skips it ("boundary not altered" in its log).

Sizes: the same per-point size as TetGen's (volume_factor × the point's mean surface edge), times
HXT_SIZE_SCALE, reaches HXT as a size field: a regular grid of about HXT_GRID_CELLS cells
over the surface's bounding box whose nodes carry the size of their nearest surface point (or,
with an external size field, its size at the node: `size_grid`), interpolated trilinearly as Gmsh's
"PostView" field over it would (`vascfem.volume.hxt_size`: a compiled size callback, the same bits
1.2-1.5 CPU s sooner on cerebral_arteries; `Mesh.MeshSizeExtendFromBoundary = 0`). HXT's
own sizes cannot be used: they come from the surface edges alone and ignore `Mesh.MeshSizeFactor`
(measured: 34 500 tets on the carotid's inner surface at factors 1, 0.5 and 0.3), and a field
over a Delaunay tetrahedralisation of the surface points took 2× as long to evaluate as the grid.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from vascfem.base.warmup import usable_cores
from vascfem.volume.child import Child, run_child

HXT_SIZE_SCALE = 0.87
"""HXT's size is an edge length, TetGen's a circumradius bound: with the size volume_factor × h, a
core tet's mean edge came out 1.45 × the size (carotid, median) against TetGen's 1.26, so HXT gets
1.26 / 1.45 ≈ 0.87 × the size and the same volume_factor gives the same core edges."""

HXT_GRID_CELLS = 50_000
"""Cells of the size grid (cerebral_arteries: a step of about 1.5 mm). On the carotid 20 000 and
200 000 cells gave 74 569 and 75 079 tets; building the grid (nearest surface point of each node)
took 0.7 and 3.3 s at load 13."""

HXT_PARALLEL_ABOVE = 200_000
"""Inner-surface triangles above which HXT gets every core by default (`hxt_threads`). HXT's parallel
Delaunay alone is not reproducible bit for bit (two 2-thread runs on cerebral_arteries' R_el 0.1 input:
two meshes of 13 384 922 tets), so a run on several threads sets Gmsh's `Mesh.Reproducible = 1`
(`run_hxt`): the same mesh every run for a given thread count (13 384 788 tets twice, the same bits),
for about 15 % more CPU s (72-74 against 61-66 at load 6-9). Idle, 2 threads meshed that input in 49.6 s
against 70.8 s on one (before the compiled size callback, `vascfem.volume.hxt_size`, which takes a third
off both). The default-size meshes (cerebral_arteries: 62 000 triangles, 0.43 M tets) stay on 1 thread,
where the option changes nothing (the five shared models' meshes the same) and is not set."""


def hxt_threads(n_triangles: int, threads: int | None = None) -> int:
    """Return HXT's thread count: `threads` when given, else every core (0) above HXT_PARALLEL_ABOVE
    inner-surface triangles and 1 below."""
    if threads is not None:
        return threads
    return 0 if n_triangles > HXT_PARALLEL_ABOVE else 1

HXT_OPTIONS = {
    "Mesh.Algorithm3D": 10,
    "Mesh.MeshSizeExtendFromBoundary": 0,
    "Mesh.MeshSizeFromPoints": 0,
    "Mesh.Optimize": 1,
    "Mesh.OptimizeThreshold": 0.3,
}
"""Gmsh options of every HXT run (the thread count is added per run): the size from the field alone
(not its minimum with HXT's own edge-based sizes), so it is exactly the per-point one; HXT's
optimisation on with Gmsh's default threshold (tets of quality under 0.3 improved): with it the
least dihedral angle on the five shared models is 14.4–15.2°."""


def start_child() -> Child:
    """Return HXT's child started now (`vascfem.volume.child.Child`: numpy, Gmsh and the compiled size
    callback, ~1 CPU s, loaded while the caller prepares the input: the pipeline starts it before the
    centerlines)."""
    return Child("vascfem.volume.hxt_child", "HXT",
                 preload=("numpy", "vascfem.base.gmsh_session", "vascfem.volume.hxt_size"))


def run_hxt(points: np.ndarray, triangles: np.ndarray, sizes: np.ndarray, timeout: float,
            threads: int | None = None, size_at=None, child: Child | None = None,
            meanwhile: Callable[[], None] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Return (nodes, tets) of HXT run in a child Python process: nodes[:n] are the n input points.

    `sizes`: the target edge per point (see the module docstring); `size_at`: None, or (h, mode,
    gradation) of an external size (`vascfem.volume.core._scaled`, `size_grid`); `threads`: HXT's
    threads (0: all cores; None: `hxt_threads`); `child`: one of `start_child` (closed here), else one
    is started (`run_child`); `meanwhile()` runs here while HXT meshes. A crash, a hang past `timeout` s or a Gmsh
    error in the child becomes a MeshingError.
    """
    n_threads = hxt_threads(len(triangles), threads)
    options = {**HXT_OPTIONS, "General.NumThreads": n_threads, **({"Mesh.Reproducible": 1} if n_threads != 1 else {})}
    points = np.asarray(points, dtype=np.float64)
    axes, values = size_grid(points, np.asarray(sizes, dtype=np.float64), HXT_GRID_CELLS, size_at)
    out = run_child("vascfem.volume.hxt_child", "HXT",
                    dict(points=points, triangles=triangles.astype(np.int32), grid_values=values,
                         **{f"grid_axis_{k}": axes[k] for k in range(3)},
                         option_names=np.array(list(options)),
                         option_values=np.array(list(options.values()), float)),
                    timeout, len(triangles), child=child, meanwhile=meanwhile)
    return out["nodes"], out["tets"]


def size_grid(points: np.ndarray, sizes: np.ndarray, cells: int, size_at=None) -> tuple[list[np.ndarray], np.ndarray]:
    """Return (axes, node values) of a regular grid of about `cells` cells over the points' bounding box.

    A node carries the size of its nearest point; with `size_at` = (h, mode, gradation) and h(node)
    finite, h(node) instead (`replace`) or the smaller of the two (`min`), then graded: the largest
    field under it whose growth between neighbouring nodes is at most gradation × their distance."""
    from scipy.spatial import cKDTree

    lo, hi = points.min(axis=0), points.max(axis=0)
    step = float(np.prod(hi - lo) / cells) ** (1 / 3)
    dims = np.ceil((hi - lo) / step).astype(int) + 1
    axes = [lo[k] + step * np.arange(dims[k]) for k in range(3)]
    nodes = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    # sliding-midpoint tree: most nodes lie far from the surface, where the median tree's query took
    # 5x as long (R_el 0.1: 3.5 against 0.65 CPU s); threads: each query is independent
    tree = cKDTree(points, balanced_tree=False, compact_nodes=False)
    value = sizes[tree.query(nodes, workers=usable_cores())[1]]
    if size_at is not None:
        h, mode, gradation = size_at
        given = np.asarray(h(nodes), dtype=np.float64)
        ok = np.isfinite(given) & (given > 0)
        value[ok] = given[ok] if mode == "replace" else np.minimum(value[ok], given[ok])
        if gradation is not None:
            value = _graded_grid(value.reshape(dims), step, gradation).ravel()
    return axes, value.reshape(dims)


def _graded_grid(value: np.ndarray, step: float, gradation: float) -> np.ndarray:
    """Return the largest grid field ≤ value whose neighbours (6-connected) differ by at most gradation × step."""
    out = value.copy()
    for _ in range(sum(value.shape)):  # a sweep moves the limit one node along each axis
        before = out.copy()
        for axis in range(3):
            for sl_a, sl_b in ((slice(1, None), slice(None, -1)), (slice(None, -1), slice(1, None))):
                a = [slice(None)] * 3
                b = [slice(None)] * 3
                a[axis], b[axis] = sl_a, sl_b
                out[tuple(a)] = np.minimum(out[tuple(a)], out[tuple(b)] + gradation * step)
        if np.array_equal(out, before):
            break
    return out
