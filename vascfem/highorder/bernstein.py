"""Bernstein polynomials on a simplex (the interval is the 1-simplex) and their interpolation
matrices: the Lagrange -> Bézier transform of a polynomial sampled at the equispaced lattice.

A degree-n Bernstein basis on a d-simplex has one function per multi-index i = (i_0, ..., i_d),
|i| = n: B_i(λ) = n! / (i_0! ... i_d!) · Π λ_k^{i_k}, with λ the barycentric coordinates. The
basis is a partition of unity with non-negative functions, so min coefficient <= p <= max
coefficient on the simplex, and every B_i integrates to |simplex| / C(n + d, d).
"""

from __future__ import annotations

from functools import lru_cache
from itertools import product
from math import comb, factorial

import numpy as np


@lru_cache(maxsize=None)
def multi_indices(dim: int, degree: int) -> np.ndarray:
    """Return the multi-indices (K, dim + 1) of degree `degree`, K = C(degree + dim, dim), lexicographic."""
    rows = [i for i in product(range(degree + 1), repeat=dim) if sum(i) <= degree]
    idx = np.array([(degree - sum(i),) + i for i in rows], dtype=np.int64).reshape(-1, dim + 1)
    assert len(idx) == comb(degree + dim, dim)
    return idx


@lru_cache(maxsize=None)
def lattice(dim: int, degree: int) -> np.ndarray:
    """Return the barycentric coordinates (K, dim + 1) of the equispaced points i / n (the centroid for n = 0)."""
    idx = multi_indices(dim, degree)
    if degree == 0:
        return np.full((1, dim + 1), 1.0 / (dim + 1))
    return idx / degree


def bernstein(dim: int, degree: int, bary: np.ndarray) -> np.ndarray:
    """Return B_i(λ) (..., K) at barycentric points `bary` (..., dim + 1)."""
    idx = multi_indices(dim, degree)
    coef = np.array([factorial(degree) / np.prod([factorial(k) for k in i]) for i in idx])
    return coef * np.prod(bary[..., None, :] ** idx, axis=-1)


@lru_cache(maxsize=None)
def lagrange_to_bezier(dim: int, degree: int) -> np.ndarray:
    """Return T (K, K) with Bézier coefficients c = T @ p(lattice points), the inverse of B_i(lattice_j)."""
    return np.linalg.inv(bernstein(dim, degree, lattice(dim, degree)))
