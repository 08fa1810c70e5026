"""The directions the boundary layer grows along: per wall vertex a unit inward direction.

The smoothed inward normal (area-weighted normals of the incident wall triangles, Laplacian
smoothed, projected into the cap plane at a rim) is the direction of VMTK's layer. Where it grazes
one of its vertex's triangles (cosine under MIN_MARGIN, as smoothing across a sharp crease or a
fold leaves it) it is replaced by the direction that sees all of them best: a prism whose corner
directions all see its triangle is positive once thin enough, and no thinning helps otherwise.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from vascfem.geometry.topology import triangle_normals

MIN_MARGIN = 0.2
"""A layer direction closer than this (cosine) to tangent to an incident wall triangle is replaced by
the direction that sees the star best (`visible_directions`)."""


def smoothed_inward_normals(x, wall_tri, verts, pos, pe, rim, rim_normal, iterations) -> np.ndarray:
    """Return the unit inward directions per wall vertex: area-weighted normals, Laplacian smoothed,
    rim directions projected into their cap plane."""
    nv = len(verts)
    corner = pos[wall_tri].ravel()
    tn = np.repeat(-triangle_normals(x, wall_tri), 3, axis=0)
    d = _in_plane(_unit(_sum_at(corner, tn, nv)), rim, rim_normal)
    deg = np.bincount(pe.ravel(), minlength=nv)[:, None]
    ends, starts = np.concatenate([pe[:, 0], pe[:, 1]]), np.concatenate([pe[:, 1], pe[:, 0]])
    for _ in range(iterations):
        d = _in_plane(_unit(0.5 * d + 0.5 * _sum_at(ends, d[starts], nv) / deg), rim, rim_normal)
    return d


def visible_directions(x, wall_tri, pos, d, rim, rim_normal) -> tuple[np.ndarray, np.ndarray]:
    """Return (directions, the wall vertices whose direction was replaced): where the smoothed direction
    d_v is within MIN_MARGIN of tangent to an incident triangle (min_t d_v·n_t < MIN_MARGIN, n_t the unit
    inward normals), d_v becomes the direction that sees every incident triangle best,
    argmax_|d|=1 min_t d·n_t: the point of the convex hull of the n_t nearest the origin, normalised
    (in the cap plane at the rim). A prism whose corners' directions all see its triangle is positive
    once thin enough; smoothing across a crease or a fold leaves directions that no thinning helps."""
    n = -triangle_normals(x, wall_tri)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    corner = pos[wall_tri].ravel()
    tri_of = np.repeat(np.arange(len(wall_tri)), 3)
    margin = np.full(len(d), np.inf)
    np.minimum.at(margin, corner, np.einsum("ij,ij->i", d[corner], n[tri_of]))
    low = np.flatnonzero(margin < MIN_MARGIN)
    if len(low) == 0:
        return d, low
    plane = np.zeros((len(d), 3))
    plane[rim] = rim_normal
    star = sp.csr_matrix((tri_of + 1, (corner, np.arange(len(corner)))), shape=(len(d), len(corner)))
    d = d.copy()
    changed = []
    for v in low:
        normals = n[star[v].data - 1]
        normals = normals - np.outer(normals @ plane[v], plane[v])
        best = _nearest_hull_point(normals)
        length = np.linalg.norm(best)
        if length > 1e-12 and (normals @ best).min() / length > margin[v]:
            d[v] = best / length
            changed.append(v)
    return d, np.array(changed, dtype=np.int64)


def _nearest_hull_point(p: np.ndarray) -> np.ndarray:
    """Return the point of the convex hull of the rows of p nearest the origin: min |p^T λ| over
    λ ≥ 0, Σλ = 1 (non-negative least squares with the sum as a heavily weighted row)."""
    from scipy.optimize import nnls  # here: the defaults rarely get here, and scipy.optimize costs 0.1 s of imports

    weight = 1e3
    a = np.vstack([p.T, np.full(len(p), weight)])
    lam, _ = nnls(a, np.array([0.0, 0.0, 0.0, weight]))
    return p.T @ (lam / lam.sum())


def _sum_at(index: np.ndarray, values: np.ndarray, n: int) -> np.ndarray:
    """Return the (n, 3) sums of the rows of values per index (np.add.at, by bincount)."""
    return np.stack([np.bincount(index, values[:, k], n) for k in range(3)], axis=1)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _in_plane(d, rim, rim_normal) -> np.ndarray:
    """Return d with the rim rows projected onto their cap plane and renormalised."""
    d = d.copy()
    p = d[rim] - np.einsum("ij,ij->i", d[rim], rim_normal)[:, None] * rim_normal
    d[rim] = _unit(p)
    return d
