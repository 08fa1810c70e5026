"""Certified bounds of the Jacobian determinant of linear and quadratic tetrahedra and wedges.

det J of a Lagrange element is a polynomial over its reference element (see
`vascfem.highorder`: degree 3 on a tet10, degree 4 in the triangle × 5 along the axis on
a wedge18, 1 × 2 on a linear wedge, constant on a linear tet). It is sampled at the equispaced
lattice of that degree and turned into Bézier coefficients by the exact Lagrange -> Bernstein
transform; min coefficient <= det J <= max coefficient (Johnen, Remacle, Geuzaine, JCP 2013).
Where the bound is inconclusive (min coefficient <= 0 < every sampled value) the reference element
is subdivided (1 -> 8) and re-expanded, a few levels deep. Values are det ∂x/∂ξ in Gmsh's
reference elements, so they compare one to one with Gmsh's "minDetJac".
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from functools import lru_cache

import numba
import numpy as np
from numba.core import types
from numba.extending import intrinsic
from threadpoolctl import threadpool_limits

from vascfem.highorder import tetra, wedge
from vascfem.base.jit import kernel

FAMILY = {"tetra": tetra, "tetra10": tetra, "wedge": wedge, "wedge18": wedge}
"""Cell type -> its reference element module."""

CHUNK = 4096
"""Elements per vectorised block (bounds the memory of the (E, K, 3, 3) Jacobians)."""

THREADS = min(2, os.cpu_count() or 1)
"""Threads over the blocks (numpy releases the GIL in its array loops and GEMMs): 100 000 wedge18
took 5.2–6.1 s wall with 2 threads against 9.1–10.3 s with one, the same CPU seconds (load 16).
Each runs its GEMMs on one BLAS thread: OpenBLAS's own threads on top of them made the quadratic
stage of cerebral_arteries cost 4.9–5.4 s CPU against 3.0–3.6 s (load 10–12)."""


def det3(j: np.ndarray) -> np.ndarray:
    """Return det of (..., 3, 3) matrices by the cofactor formula."""
    return det3_leading(np.moveaxis(j, (-2, -1), (0, 1)))


def det3_leading(j: np.ndarray) -> np.ndarray:
    """Return det of 3 × 3 matrices stored on the two leading axes, j (3, 3, ...), by the cofactor formula."""
    return (j[0, 0] * (j[1, 1] * j[2, 2] - j[1, 2] * j[2, 1])
            - j[0, 1] * (j[1, 0] * j[2, 2] - j[1, 2] * j[2, 0])
            + j[0, 2] * (j[1, 0] * j[2, 1] - j[1, 1] * j[2, 0]))


def node_major(x: np.ndarray) -> np.ndarray:
    """Return the node coordinates x (E, n, 3) of elements as (n, 3, E), contiguous in E."""
    return np.ascontiguousarray(np.transpose(x, (1, 2, 0)))


@kernel(nogil=True)
def gather_node_major(points, cells):
    """Return points[cells] (E, n, 3) as node_major would lay it out, (n, 3, E), without the
    intermediate copy (5× faster than the fancy index on blocks of 4096 wedge18)."""
    n_cells, n = cells.shape
    out = np.empty((n, 3, n_cells))
    for e in range(n_cells):
        for a in range(n):
            for i in range(3):
                out[a, i, e] = points[cells[e, a], i]
    return out


@kernel(nogil=True)
def _det3_samples(jac):
    """det of J_ij = jac[j, s, i, e] per sample s and element e, (S, E): det3_leading's cofactor
    formula in one pass (numpy's 17 temporaries of the block cost 2× the GEMM that made jac)."""
    _, n_samples, _, n_cells = jac.shape
    out = np.empty((n_samples, n_cells))
    for s in range(n_samples):
        for e in range(n_cells):
            j00, j01, j02 = jac[0, s, 0, e], jac[1, s, 0, e], jac[2, s, 0, e]
            j10, j11, j12 = jac[0, s, 1, e], jac[1, s, 1, e], jac[2, s, 1, e]
            j20, j21, j22 = jac[0, s, 2, e], jac[1, s, 2, e], jac[2, s, 2, e]
            out[s, e] = (j00 * (j11 * j22 - j12 * j21)
                         - j01 * (j10 * j22 - j12 * j20)
                         + j02 * (j10 * j21 - j11 * j20))
    return out


@kernel(parallel=True)
def _straight_tet_det(points, cells, out):
    for e in numba.prange(cells.shape[0]):
        a, b, c, d = cells[e, 0], cells[e, 1], cells[e, 2], cells[e, 3]
        j00, j01, j02 = points[b, 0] - points[a, 0], points[c, 0] - points[a, 0], points[d, 0] - points[a, 0]
        j10, j11, j12 = points[b, 1] - points[a, 1], points[c, 1] - points[a, 1], points[d, 1] - points[a, 1]
        j20, j21, j22 = points[b, 2] - points[a, 2], points[c, 2] - points[a, 2], points[d, 2] - points[a, 2]
        out[e] = (j00 * (j11 * j22 - j12 * j21)
                  - j01 * (j10 * j22 - j12 * j20)
                  + j02 * (j10 * j21 - j11 * j20))


def straight_tet_det(points: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Return det[x1 - x0, x2 - x0, x3 - x0] per cell from its first four nodes (det J of a straight
    tetrahedron; the bits of det3 of the gathered columns, without the (n, 4, 3) gather), on every core."""
    out = np.empty(len(cells))
    _straight_tet_det(np.ascontiguousarray(points, dtype=float), np.ascontiguousarray(cells), out)
    return out


def stacked_gradients(grad: np.ndarray) -> np.ndarray:
    """Return ∂N_a/∂ξ_j at S points, grad (S, n, 3), as the (3 S, n) matrix of row j·S + s."""
    return np.ascontiguousarray(grad.transpose(2, 0, 1).reshape(-1, grad.shape[1]))


@lru_cache(maxsize=None)
def lattice_gradients(cell_type: str) -> np.ndarray:
    """Return `stacked_gradients` at the points of det J's Bézier lattice."""
    family = FAMILY[cell_type]
    return stacked_gradients(family.shape_grad(cell_type, family.sample_points(cell_type, family.ROOT_DOMAIN[None])[0]))


def det_jacobian(x: np.ndarray, cell_type: str, xi: np.ndarray) -> np.ndarray:
    """Return det J (E, S) of elements with node coordinates x (E, n, 3) at reference points xi (S, 3)."""
    return det_of_gradients(stacked_gradients(FAMILY[cell_type].shape_grad(cell_type, xi)), node_major(x))


def det_of_gradients(rows: np.ndarray, nodes: np.ndarray) -> np.ndarray:
    """Return det J (E, S) from `stacked_gradients` rows (3 S, n) and node coordinates (n, 3, E)
    (`node_major`); J_ij = Σ_a x_ai ∂N_a/∂ξ_j.

    One GEMM, (∂N/∂ξ_j at s) × (x_i of e), gives J_ij as (S, E) blocks contiguous in E: 2× faster
    than a stacked matmul into (E, S, 3, 3) on cerebral_arteries' wedge18 (4096 × 90 samples)."""
    n, _, n_cells = nodes.shape
    jac = (rows @ nodes.reshape(n, 3 * n_cells)).reshape(3, len(rows) // 3, 3, n_cells)
    return _det3_samples(jac).T


def bezier_coefficients(nodes: np.ndarray, cell_type: str):
    """Return (Bézier coefficients (E, K), values at the lattice (E, K)) of det J of elements
    with node coordinates `nodes` (n, 3, E)."""
    values = det_of_gradients(lattice_gradients(cell_type), nodes)
    return values @ FAMILY[cell_type].lagrange_to_bezier(cell_type).T, values


@lru_cache(maxsize=None)
def subdivision_values(cell_type: str) -> np.ndarray:
    """Return V (8, K, K): values of det J at the lattice of child c = V[c] @ the parent's Bézier
    coefficients (children of the 1 -> 8 split, in the parent's reference coordinates)."""
    family = FAMILY[cell_type]
    children = family.subdivide(family.ROOT_DOMAIN[None])[0]
    return family.bezier_basis(cell_type, family.sample_points(cell_type, children))


def local_bounds(x: np.ndarray, cell_type: str, max_depth: int = 8, rtol: float | None = None):
    """Return (lower, upper, sampled minimum) of det J per element, x (E, n, 3) node coordinates.

    lower <= min det J <= sampled minimum and max det J <= upper, certified. A sub-domain is
    subdivided (Bézier coefficients re-expanded on the 8 children, up to `max_depth` levels) while
    its element is undecided (lower <= 0 < sampled minimum) or, with `rtol`, while its bound lies
    more than rtol · max|det J| below the sampled minimum. An element still undecided at max_depth
    keeps its non-positive lower bound.
    """
    x = np.asarray(x, dtype=float)
    return _blocked_bounds(lambda part: node_major(x[part]), len(x), cell_type, max_depth, rtol)


def jacobian_bounds(points: np.ndarray, cells: np.ndarray, cell_type: str, rows: np.ndarray | None = None,
                    max_depth: int = 8, rtol: float | None = None):
    """Return certified (lower, upper) bounds of det J per cell (of cells[rows] with `rows`); options
    as in `local_bounds`, and the same bits.

    The first expansion of the cells of every full block of CHUNK is one compiled pass
    (`_first_bounds`: the nodes gathered in place, no (n, 3, E) block, no copy of the connectivity,
    no GEMM temporaries); only the cells it leaves undecided go through `local_bounds`' subdivision."""
    points, cells = np.ascontiguousarray(points, dtype=float), np.ascontiguousarray(cells)
    rows = np.arange(len(cells)) if rows is None else np.ascontiguousarray(rows)
    if len(rows) <= CHUNK:  # one block: numpy's GEMMs on OpenBLAS's threads, whose sums split differently
        return _blocked_bounds(lambda part: gather_node_major(points, cells[rows[part]]), len(rows), cell_type,
                               max_depth, rtol)[:2]
    lower, upper, sampled = (np.empty(len(rows)) for _ in range(3))
    ops, full = _sparse_operators(cell_type), len(rows) // CHUNK * CHUNK
    _first_bounds(points, cells, rows[:full], *ops, lower, upper, sampled, np.empty((0, len(ops[3]) - 1)))
    refine = (sampled[:full] > 0) & (lower[:full] <= 0)
    if rtol is not None:
        refine |= (sampled[:full] > 0) & (lower[:full] < sampled[:full] - rtol * np.maximum(np.abs(upper[:full]),
                                                                                          np.abs(lower[:full])))
    again = np.flatnonzero(refine) if max_depth > 0 else np.zeros(0, dtype=np.int64)
    # subdivided with the others of their block of `_blocked_bounds`: the same products as there
    groups = np.split(again, np.flatnonzero(np.diff(again // CHUNK)) + 1) if len(again) else []
    with threadpool_limits(1, user_api="blas"):  # as `_blocked_bounds` with several blocks
        for group in groups:
            coef = np.empty((len(group), len(ops[3]) - 1))
            _first_bounds(points, cells, rows[group], *ops, *(np.empty(len(group)) for _ in range(3)), coef)
            lower[group] = _subdivided(coef, lower[group], upper[group], sampled[group], cell_type, max_depth, rtol)
        if full < len(rows):  # the last, partial block in numpy (OpenBLAS's edge kernels add some sums otherwise)
            lower[full:], upper[full:], _ = _chunk_bounds(gather_node_major(points, cells[rows[full:]]), cell_type,
                                                          max_depth, rtol)
    return lower, upper


@lru_cache(maxsize=None)
def _sparse_operators(cell_type: str):
    """Return the nonzeros of `lattice_gradients` (row pointers, columns, values) and of the
    Lagrange -> Bézier transform, row by row in column order (CSR)."""
    def csr(matrix):
        nonzero = matrix != 0
        return (np.concatenate([[0], np.cumsum(nonzero.sum(axis=1))]), np.nonzero(nonzero)[1], matrix[nonzero])

    return csr(lattice_gradients(cell_type)) + csr(FAMILY[cell_type].lagrange_to_bezier(cell_type))


LANES = 32
"""Cells per vector of the compiled expansion (its working set stays in L1/L2)."""


@intrinsic
def _fma(typingctx, a, b, c):
    """a × b + c rounded once (LLVM's fma: one instruction where the CPU has it, as in OpenBLAS's kernels)."""
    def codegen(context, builder, signature, args):
        return builder.fma(*args)

    return types.float64(types.float64, types.float64, types.float64), codegen


@kernel(parallel=True)
def _first_bounds(points, cells, rows, grad_ptr, grad_col, grad_val, bez_ptr, bez_col, bez_val, lower, upper,
                  sampled, coef):
    """Bounds of `bezier_coefficients` + `_row_bounds` per cell, with their bits: each J entry and
    Bézier coefficient is the sum of its products in column order, fused multiply-adds from 0 as
    OpenBLAS's GEMM kernels add them (exact zeros skipped: from 0, adding a product 0 changes no
    sum), the determinant `_det3_samples`' formula, the min and max in `_row_bounds`' order; the
    coefficients themselves in `coef` (cells × K) unless it has no rows."""
    n_nodes, n_samples, n_cells = cells.shape[1], (len(grad_ptr) - 1) // 3, len(rows)
    for block in numba.prange((n_cells + LANES - 1) // LANES):
        e0 = block * LANES
        w = min(LANES, n_cells - e0)
        x = np.empty((n_nodes, 3, LANES))
        for e in range(w):
            for a in range(n_nodes):
                node = cells[rows[e0 + e], a]
                for i in range(3):
                    x[a, i, e] = points[node, i]
        jac = np.empty((3, 3, LANES))
        values = np.empty((n_samples, LANES))
        acc = np.empty(LANES)
        for s in range(n_samples):
            for d in range(3):
                r = d * n_samples + s
                for i in range(3):
                    acc[:] = 0.0
                    for p in range(grad_ptr[r], grad_ptr[r + 1]):
                        a, c = grad_col[p], grad_val[p]
                        for e in range(w):
                            acc[e] = _fma(c, x[a, i, e], acc[e])
                    jac[i, d, :] = acc
            for e in range(w):
                values[s, e] = _det3(jac, e)
        for k in range(len(bez_ptr) - 1):
            acc[:] = 0.0
            for p in range(bez_ptr[k], bez_ptr[k + 1]):
                j, c = bez_col[p], bez_val[p]
                for e in range(w):
                    acc[e] = _fma(values[j, e], c, acc[e])
            if len(coef):
                coef[e0:e0 + w, k] = acc[:w]
            for e in range(w):
                if k == 0:
                    lower[e0 + e] = upper[e0 + e] = acc[e]
                else:
                    lower[e0 + e], upper[e0 + e] = min(lower[e0 + e], acc[e]), max(upper[e0 + e], acc[e])
        for e in range(w):
            low = values[0, e]
            for s in range(1, n_samples):
                low = min(low, values[s, e])
            sampled[e0 + e] = low


@kernel()
def _det3(j, e):
    """det of the 3 × 3 matrix j[:, :, e] by `_det3_samples`' formula."""
    return (j[0, 0, e] * (j[1, 1, e] * j[2, 2, e] - j[1, 2, e] * j[2, 1, e])
            - j[0, 1, e] * (j[1, 0, e] * j[2, 2, e] - j[1, 2, e] * j[2, 0, e])
            + j[0, 2, e] * (j[1, 0, e] * j[2, 1, e] - j[1, 1, e] * j[2, 0, e]))


def _blocked_bounds(gather, n: int, cell_type: str, max_depth: int = 8, rtol: float | None = None):
    """Return local_bounds of n elements whose coordinates block `part` (a slice) are gather(part)."""
    lower, upper, sampled = (np.empty(n) for _ in range(3))

    def run(start: int) -> None:
        part = slice(start, start + CHUNK)
        lower[part], upper[part], sampled[part] = _chunk_bounds(gather(part), cell_type, max_depth, rtol)

    starts = range(0, n, CHUNK)
    if THREADS > 1 and len(starts) > 1:
        with threadpool_limits(1, user_api="blas"), ThreadPoolExecutor(THREADS) as pool:
            run(starts[0])  # on this thread: a cold cache compiles the kernels once, not once per worker
            list(pool.map(run, starts[1:]))
    else:
        for start in starts:
            run(start)
    return lower, upper, sampled


def _chunk_bounds(nodes, cell_type, max_depth, rtol):
    """Return local_bounds for one block of elements, node coordinates (n, 3, E)."""
    coef, values = bezier_coefficients(nodes, cell_type)
    dom_lower, upper, sampled = _row_bounds(coef, values.T)
    return _subdivided(coef, dom_lower, upper, sampled, cell_type, max_depth, rtol), upper, sampled


def _subdivided(coef, dom_lower, upper, sampled, cell_type, max_depth, rtol):
    """Return the certified lower bounds of elements with Bézier coefficients coef (E, K), their min
    and max (dom_lower, upper) and sampled minima (lowered in place by the children's samples)."""
    to_bezier = FAMILY[cell_type].lagrange_to_bezier(cell_type).T
    split = subdivision_values(cell_type)
    scale = np.maximum(np.abs(upper), np.abs(dom_lower))
    elem = np.arange(len(coef))
    settled = np.full(len(coef), np.inf)
    for depth in range(max_depth + 1):
        if depth:
            dom_lower = coef.min(axis=1)
        refine = (sampled[elem] > 0) & (dom_lower <= 0)
        if rtol is not None:
            refine |= (sampled[elem] > 0) & (dom_lower < sampled[elem] - rtol * scale[elem])
        np.minimum.at(settled, elem[~refine], dom_lower[~refine])
        if not refine.any() or depth == max_depth:
            np.minimum.at(settled, elem[refine], dom_lower[refine])
            break
        values = np.einsum("cij,dj->dci", split, coef[refine]).reshape(-1, split.shape[1])
        elem = np.repeat(elem[refine], len(split))
        coef = values @ to_bezier
        np.minimum.at(sampled, elem, values.min(axis=1))
    return settled


@kernel(nogil=True)
def _row_bounds(coef, samples):
    """Return (min, max) per row of coef (E, K) and min per column of samples (S, E), in one pass each
    (numpy's three reductions of the block, the same values)."""
    n_cells, n_coef = coef.shape
    low, high, sampled = np.empty(n_cells), np.empty(n_cells), samples[0].copy()
    for e in range(n_cells):
        lo = hi = coef[e, 0]
        for k in range(1, n_coef):
            lo, hi = min(lo, coef[e, k]), max(hi, coef[e, k])
        low[e], high[e] = lo, hi
    for s in range(1, samples.shape[0]):
        for e in range(n_cells):
            sampled[e] = min(sampled[e], samples[s, e])
    return low, high, sampled


def element_volumes(points: np.ndarray, cells: np.ndarray, cell_type: str) -> np.ndarray:
    """Return ∫ det J dξ per cell, exact: |reference| × mean of the Bézier coefficients."""
    points, cells = np.ascontiguousarray(points, dtype=float), np.ascontiguousarray(cells, dtype=np.int64)
    out = np.empty(len(cells))
    for s in range(0, len(cells), CHUNK):
        coef, _ = bezier_coefficients(gather_node_major(points, cells[s:s + CHUNK]), cell_type)
        out[s:s + CHUNK] = FAMILY[cell_type].REFERENCE_VOLUME * coef.mean(axis=1)
    return out
