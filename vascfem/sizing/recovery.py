"""Hessian recovery of a field given at points: the indicator λ that `vascfem.sizing.adapt` sizes by.

At every point a quadratic f ≈ a + b·d + ½ dᵀH d is fitted by least squares to the points of its
neighbourhood (d the offset, scaled by the neighbourhood's radius for conditioning). The neighbourhood:

- on a mesh (the solution's volume cells, every node of each): the patch, the nodes of the cells that
  hold the point, grown by one ring of cells (at most PATCH_RINGS) while it has fewer than PATCH_MIN
  points. On a P2 mesh with a prism layer the patch of a wall node spans the layer's whole thickness:
  its wall, mid-layer and top nodes, so ∂²f/∂n² is determined.
- on a point cloud, or a point no cell holds: the HESSIAN_NEIGHBOURS nearest points. Inside a thin
  layer these are one-sided and can lie on two parallel planes (the wall's nodes and the mid-layer's):
  on such a set z² and z are the same function, the fit is singular in the normal direction and H
  comes out 100-1000× too large (measured on the layered carotid solutions: maxima 1.9e6-2.5e7 against
  the patch fit's 9.8e3-3.3e4, and 4.0e3-4.5e3 without the layer; benchmarks/README.md, issue 29 item 4).

The indicator λ is the largest |eigenvalue| of H: of the field's magnitude (`magnitude`, SimVascular's
choice: the speed), or the largest over its components (`components`).
"""

from __future__ import annotations

import numpy as np

from vascfem.errors import BadInputError

HESSIAN_NEIGHBOURS = 20
"""Points of a least-squares quadratic fit on a point cloud (10 unknowns: twice as many keeps it stable)."""

PATCH_MIN = 20
"""A cell patch with fewer points than this is grown by a ring of cells (a P2 node on the wall in one cell has 10)."""

PATCH_RINGS = 3
"""Rings of cells a patch grows to at most."""

HESSIAN_CHUNK = 200_000
"""(point, neighbour) pairs fitted at once (about 250 MB of work arrays), so millions of points fit in memory."""

HESSIANS = ("magnitude", "components")


def recover_hessian(points: np.ndarray, values: np.ndarray, cells=(), neighbours: int = HESSIAN_NEIGHBOURS) -> np.ndarray:
    """Return (n, 3, 3) Hessians of the scalar `values` at `points` by least-squares quadratic fits on each
    point's cell patch (`cells`: arrays (m, k) of point indices, every node of each cell) or, for the points
    that no cell holds, on its `neighbours` nearest points."""
    n = len(points)
    if n < 10:
        raise BadInputError(f"a Hessian needs at least 10 points, the solution has {n}")
    indptr, indices = _neighbourhoods(points, cells, neighbours)
    values = np.asarray(values, dtype=np.float64)
    out = np.empty((n, 3, 3))
    start = 0
    while start < n:
        stop = int(np.searchsorted(indptr, indptr[start] + HESSIAN_CHUNK, side="right")) - 1
        stop = min(max(stop, start + 1), n)
        out[start:stop] = _fitted_hessians(points, values, indptr[start: stop + 1], indices, start)
        start = stop
    return out


def indicator(points: np.ndarray, values: np.ndarray, hessian: str = "magnitude", cells=()) -> np.ndarray:
    """Return λ per point: the largest |eigenvalue| of the recovered Hessian of |values| (`magnitude`),
    or the largest over the components' Hessians (`components`)."""
    values = np.asarray(values, dtype=np.float64).reshape(len(points), -1)
    if hessian == "magnitude" or values.shape[1] == 1:
        fields = [np.linalg.norm(values, axis=1) if values.shape[1] > 1 else values[:, 0]]
    else:
        fields = list(values.T)
    return np.max([np.abs(np.linalg.eigvalsh(recover_hessian(points, f, cells))).max(axis=1) for f in fields], axis=0)


def cell_patches(n: int, cells) -> "scipy.sparse.csr_matrix":  # noqa: F821
    """Return the (n, n) boolean CSR matrix of points sharing a cell (a point's row: its patch, itself included)."""
    import scipy.sparse as sp

    blocks = [np.asarray(c, dtype=np.int64) for c in cells if len(c)]
    if not blocks:
        return sp.csr_matrix((n, n), dtype=bool)
    rows = np.concatenate([b.ravel() for b in blocks])
    owner, first = [], 0
    for b in blocks:
        owner.append(np.repeat(np.arange(first, first + len(b)), b.shape[1]))
        first += len(b)
    incidence = sp.csr_matrix((np.ones(len(rows), dtype=np.float32), (rows, np.concatenate(owner))), shape=(n, first))
    return (incidence @ incidence.T).astype(bool).tocsr()


def _neighbourhoods(points: np.ndarray, cells, neighbours: int) -> tuple[np.ndarray, np.ndarray]:
    """Return the CSR (indptr, indices) of every point's neighbourhood: its cell patch, grown while under
    PATCH_MIN points; its nearest points where no cell holds it."""
    import scipy.sparse as sp

    n = len(points)
    patch = cell_patches(n, cells)
    ring = patch
    for _ in range(PATCH_RINGS - 1):
        small = np.flatnonzero((np.diff(patch.indptr) < PATCH_MIN) & (np.diff(patch.indptr) > 0))
        if not len(small):
            break
        keep = sp.diags((np.diff(patch.indptr) >= PATCH_MIN).astype(np.float32))
        grown = sp.diags(np.isin(np.arange(n), small).astype(np.float32)) @ patch @ ring
        patch = (keep @ patch + grown).astype(bool).tocsr()
    counts = np.diff(patch.indptr)
    lone = np.flatnonzero(counts == 0)
    if len(lone):
        from scipy.spatial import cKDTree

        k = min(neighbours, n)
        nb = cKDTree(points).query(points[lone], k)[1]
        knn = sp.csr_matrix((np.ones(nb.size, dtype=bool), (np.repeat(lone, k), nb.ravel())), shape=(n, n))
        patch = (patch + knn).tocsr()
    patch.sort_indices()
    return patch.indptr.astype(np.int64), patch.indices.astype(np.int64)


def _fitted_hessians(points: np.ndarray, values: np.ndarray, indptr: np.ndarray, indices: np.ndarray,
                     start: int) -> np.ndarray:
    """Return the fitted Hessians at points[start: start + len(indptr) - 1], their neighbours indices[indptr[0]: indptr[-1]]."""
    count = np.diff(indptr)
    centre = np.repeat(np.arange(start, start + len(count)), count)
    nb = indices[indptr[0]: indptr[-1]]
    d = points[nb] - points[centre]
    seg = indptr[:-1] - indptr[0]
    r = np.maximum(np.maximum.reduceat(np.linalg.norm(d, axis=1), seg), 1e-300)
    u = d / np.repeat(r, count)[:, None]
    x, y, z = u.T
    a = np.stack([np.ones_like(x), x, y, z, x * x / 2, y * y / 2, z * z / 2, x * y, x * z, y * z], axis=1)
    f = values[nb] - values[centre]
    ata = np.add.reduceat((a[:, :, None] * a[:, None, :]).reshape(len(a), 100), seg).reshape(-1, 10, 10)
    atf = np.add.reduceat(a * f[:, None], seg)
    coef = np.linalg.solve(ata + 1e-10 * np.eye(10), atf[..., None])[..., 0]
    hxx, hyy, hzz, hxy, hxz, hyz = (coef[:, j] for j in range(4, 10))
    hessian = np.stack([np.stack([hxx, hxy, hxz], 1), np.stack([hxy, hyy, hyz], 1), np.stack([hxz, hyz, hzz], 1)], 1)
    return hessian / (r ** 2)[:, None, None]
