"""A size field from a flow solution: the recovered Hessian of a field, turned into an isotropic target
edge length h(x) for `vascfem adapt` (the mesh is then made again from T0 through `--size-field`).

The indicator λ per solution point: the largest |eigenvalue| of the field's Hessian, recovered by
least-squares quadratic fits on each point's cell patch (`vascfem.sizing.recovery`).

Size: with `--error E`, h = sqrt(E / λ) (SimVascular's isotropic rule: the P1 interpolation error
over an edge h is about λ h²). With `--cells N`, the L^p-optimal isotropic size h = C · λ^(-p/(2p+3))
(minimising ∫ (λ h²)^p dV at fixed complexity ∫ h^-3 dV; p = ∞ gives sqrt(E/λ) again), C chosen so
that the estimated cell count is N: N ≈ c · ∫ 6√2 h^-3 dV over the solution's cells (c cells per
regular tetrahedron, CELLS_PER_REGULAR_TET_ADAPT, then measured on the first result: `vascfem adapt` meshes again once with the measured c when it misses N by more than
RETRY_ABOVE) plus the layer's prisms, n_layers · ∫_wall (4/√3) h^-2 dA. Then h is clamped to
[h_low, h_high] (per point: the tube target at --rel divided by --adapt-refinement and times
--adapt-coarsening, or --min-edge / --max-edge where given) and graded (--gradation, else
ADAPT_GRADATION) along the solution mesh's edges. Several fields: with --cells each indicator is
first scaled so that it alone would give N cells (fields of any units weigh alike), then the
smallest size wins and is scaled to N again; with --error the smallest sqrt(E/λ) wins.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vascfem.errors import BadInputError
from vascfem.options import Param, ParamGroup
from vascfem.sizing.fields import limit_gradation_on_edges
from vascfem.sizing.recovery import HESSIANS

ADAPT_GRADATION = 0.3
"""Growth of the adapted size per unit length when no --gradation is given."""

CELLS_PER_REGULAR_TET_ADAPT = 0.71
"""The count model's first c (cells per regular tetrahedron of the size over the solution mesh's whole
volume, the layer's included): measured on the carotid at R_el 0.6 with a jet (0.71; the surface
estimate's CELLS_PER_REGULAR_TET, 1.08, gave 78% of N on the first run)."""

RETRY_ABOVE = 0.1
"""Mesh again once, with the measured cells per regular tetrahedron, when the cell count misses N by more than this share."""

PARAMS = ParamGroup("adapt", "Adaptation (`vascfem adapt` only; TOML: an [adapt] table beside the [mesh] one)", (
    Param("solution", str, (), "a solution on an earlier vascfem mesh of this surface: point data of a .vtu "
          ".vtkhdf .xdmf (DOLFINx write_function) or native .h5 (/point_data/NAME) file; repeat with one --field "
          "each (or one --field for all)", multiple=True, path=True, metavar="SOL", none="none"),
    Param("field", str, (), "the point data to adapt to (a scalar or a vector, e.g. the velocity)", multiple=True,
          metavar="NAME", none="none"),
    Param("cells", int, None, "cells asked for (prisms + tets): the size is scaled to it (L^p complexity "
          "normalisation)", low=1, metavar="N"),
    Param("error", float, None, "interpolation error per element: h = sqrt(E / |λ|), E in the field's units "
          "(instead of --cells)", low=0, low_open=True, metavar="E"),
    Param("hessian", str, "magnitude", "the Hessian of the field's magnitude, or of each component taking the "
          "largest eigenvalue", choices=HESSIANS),
    Param("adapt_norm", float, 2.0, "p of the L^p norm the --cells size is optimal in: h ∝ |λ|^(-p/(2p+3))",
          low=0, low_open=True, metavar="P"),
    Param("adapt_coarsening", float, 2.0, "largest size / the tube target at --rel (where the field is smooth)",
          low=1, metavar="F"),
    Param("adapt_refinement", float, 8.0, "smallest size = the tube target at --rel / this (unless --min-edge)",
          low=1, metavar="F"),
))


def check_field(values: np.ndarray, points: np.ndarray, source: str) -> None:
    """Raise BadInputError when the field is not finite everywhere, or zero or constant (nothing to adapt to)."""
    values = np.asarray(values, dtype=np.float64).reshape(len(points), -1)
    bad = ~np.isfinite(values).all(axis=1)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise BadInputError(f"{source}: {int(bad.sum())} point(s) have values that are not finite, the first at point "
                            f"{k} {np.round(points[k], 4).tolist()}; give a converged solution")
    if np.ptp(values, axis=0).max() <= 1e-12 * max(np.abs(values).max(), 1e-300):
        raise BadInputError(f"{source}: the field is {'zero' if not np.abs(values).max() else 'constant'} everywhere; "
                            "its Hessian vanishes and gives no size to adapt to (is it the right field and time step?)")


@dataclass
class CountModel:
    """Estimated cells of a size h given at the solution points: c_core · Σ_tets V · 6√2 · mean(h^-3) + n_layers ·
    Σ_wall A · (4/√3) · mean(h^-2) (the wall through `wall_index`, `wall_weight`: each T0 wall triangle corner
    interpolated from solution points)."""

    tet_volume: np.ndarray
    tets: np.ndarray
    wall_area: np.ndarray
    wall_index: np.ndarray
    """(m, 3, k) solution points whose weights give each wall triangle corner."""
    wall_weight: np.ndarray
    n_layers: int
    c_core: float = CELLS_PER_REGULAR_TET_ADAPT
    c_layer: float = 1.0
    """Prisms per target triangle area of wall, per sublayer (measured on a result like c_core)."""

    def __call__(self, h: np.ndarray) -> float:
        return sum(self.parts(h))

    def parts(self, h: np.ndarray) -> tuple[float, float]:
        """Return the estimated (core tetrahedra, layer cells)."""
        core = self.c_core * np.sum(self.tet_volume * 6 * np.sqrt(2) * (h[self.tets] ** -3.0).mean(axis=1))
        wall_h = np.sum(self.wall_weight * h[self.wall_index], axis=2)
        layer = self.c_layer * self.n_layers * np.sum(self.wall_area * 4 / np.sqrt(3) * (wall_h ** -2.0).mean(axis=1))
        return float(core), float(layer)


@dataclass
class AdaptedSize:
    """The adapted size at the solution points and what it was made from."""

    h: np.ndarray
    indicator: np.ndarray
    cells_asked: int | None
    estimated_cells: float
    scale: float
    exponent: float


def size_for_cells(lam: np.ndarray, cells: int, count: CountModel, low: np.ndarray, high: np.ndarray,
                   graded, exponent: float) -> AdaptedSize:
    """Return the size h = graded(clip(C · λ^-exponent, low, high)) whose estimated count is `cells`;
    BadInputError when even h = high (the coarsest allowed) gives more than 1.2 × cells."""
    lam = np.maximum(lam, lam.max() * 1e-12)
    shape = lam ** -exponent

    def size(c):
        return graded(np.clip(c * shape, low, high))

    coarsest = count(graded(high))
    if coarsest > 1.2 * cells:
        raise BadInputError(
            f"--cells {cells} is too few for this vessel: the coarsest mesh allowed (--adapt-coarsening × the tube "
            f"target, so that every vessel and opening keeps its edges around) has about {coarsest:.0f} cells; ask "
            f"for at least {coarsest:.0f}, or raise --rel or --adapt-coarsening")
    lo, hi = np.log(low.min() / shape.max()), np.log(high.max() / shape.min())
    for _ in range(32):  # bisection on log C (to 1e-8 of its range): the count falls as C grows
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if count(size(np.exp(mid))) > cells else (lo, mid)
    c = np.exp(hi)
    h = size(c)
    return AdaptedSize(h, lam, cells, count(h), float(c), exponent)


def size_for_error(lam: np.ndarray, error: float, low: np.ndarray, high: np.ndarray, graded,
                   count: CountModel) -> AdaptedSize:
    """Return h = graded(clip(sqrt(error / λ), low, high))."""
    lam = np.maximum(lam, lam.max() * 1e-12)
    h = graded(np.clip(np.sqrt(error / lam), low, high))
    return AdaptedSize(h, lam, None, count(h), 1.0, 0.5)


def grader(points: np.ndarray, tets: np.ndarray | None, gradation: float):
    """Return h -> h graded at `gradation` along the edges of `tets` (or of a k-nearest graph of a point cloud)."""
    if tets is not None and len(tets):
        edges = np.sort(tets[:, [[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]]].reshape(-1, 2), axis=1)
    else:
        from scipy.spatial import cKDTree

        nb = cKDTree(points).query(points, min(9, len(points)))[1]
        edges = np.sort(np.stack([np.repeat(nb[:, 0], nb.shape[1] - 1), nb[:, 1:].ravel()], axis=1), axis=1)
    edges = np.unique(edges, axis=0)
    return lambda h: limit_gradation_on_edges(points, edges, h, gradation)
