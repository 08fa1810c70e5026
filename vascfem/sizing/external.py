"""An external size field: a target edge length h(x) given at points (a file's point data, a callable,
or a field made from a flow solution by `vascfem.sizing.adapt`), evaluated anywhere in the vessel.

Evaluation (`SizeField`): on a volume mesh, linear on its cells (the corner tetrahedra of each cell,
`vascfem.sizing.point_data`; the cell holding x is found among the TET_CANDIDATES whose centroids are
nearest, a point just outside every cell, as T0 between a curved wall's nodes is, takes the nearest
cell's clamped barycentric weights); on a point cloud, inverse-distance weights of the IDW_NEIGHBOURS
nearest points. A point farther from every field point than SUPPORT_FACTOR × that point's spacing (the
distance to its SPACING_NEIGHBOUR-th nearest neighbour) is outside the field's support: h is NaN there, and the sizing stage
refuses a T0 with such points.

How it combines with the tube sizing (`size_field_mode`): `min` (the default) takes the smaller of the
two at every wall point, so the field can only refine the vessel-size mesh; `replace` takes h(x) alone
(`vascfem adapt` uses it, its field already bounded by the tube sizing). --min-edge / --max-edge clamp
the result and --gradation limits its growth, as for the tube sizing. The remeshed wall follows it, the
layer follows the wall (its thickness is --bl-thickness × the local wall edge), and the core gets it as
its mesher's background size inside (`vascfem.volume.core.CoreSize`).
"""

from __future__ import annotations

import os
from typing import Callable

import numpy as np

from vascfem.errors import BadInputError
from vascfem.model import Surface
from vascfem.options import Param, ParamGroup
from vascfem.sizing.fields import limit_gradation

MODES = ("min", "replace")

SUPPORT_FACTOR = 2.0
"""A point farther than this × the local point spacing from every point of the field is outside its support
(a T0 point of the mesh the field was given on lies within half a spacing of one: the carotid at
R_el 0.6, P2 nodes, T0 0.08–0.21 mm from the nearest node, spacing about 0.6 mm)."""

SPACING_NEIGHBOUR = 8
"""The local spacing at a field point is the distance to its 8th nearest neighbour: a prism layer's
nodes are stacked a few hundredths of a millimetre apart along the normal, its tangential
neighbours (what a point between them is far from) come after those."""

TET_CANDIDATES = 12
"""Cells, nearest by centroid, tried for the one that holds a point."""

IDW_NEIGHBOURS = 8
"""Points of a point cloud that give a value by inverse-distance weights (power 2)."""


class SizeFieldSource:
    """The value of `size_field`: a file (its point data named `size_field_name`), a callable h(x) taking
    (n, 3) points and giving n edge lengths (NaN outside its support), or a `SizeField`."""

    def __init__(self, value):
        if isinstance(value, SizeFieldSource):
            self.path, self.function = value.path, value.function
        elif isinstance(value, (str, os.PathLike)):
            self.path, self.function = os.fspath(value), None
        elif callable(value):
            self.path, self.function = None, value
        else:
            raise TypeError(f"a size field is a file or a callable h(x), not {type(value).__name__}")

    def __eq__(self, other):
        return isinstance(other, SizeFieldSource) and (self.path, self.function) == (other.path, other.function)

    def __hash__(self):
        return hash((self.path, id(self.function)))

    def __str__(self):
        return self.path if self.path is not None else getattr(self.function, "source", repr(self.function))

    __repr__ = __str__

    def field(self, name: str) -> "SizeField | Callable":
        """Return the evaluable field: the file's point data `name` read, or the callable."""
        if self.function is not None:
            return self.function
        from vascfem.sizing.point_data import read_point_field

        data = read_point_field(self.path, name)
        return SizeField(data.points, data.values, data.tets, data.source)


PARAMS = ParamGroup("sizing", "External size field", (
    Param("size_field", SizeFieldSource, None, "a target edge length h(x) at points: point data of a .vtu .vtk .vtp "
          ".vtkhdf .xdmf .h5 file (a volume mesh: linear on its cells; a point cloud: inverse-distance weights) "
          "covering the vessel; Python: also a callable h(x)", path=True, metavar="FILE", none="none"),
    Param("size_field_name", str, "h", "the point data of --size-field that holds h", metavar="NAME"),
    Param("size_field_mode", str, "min", "how h(x) combines with the tube sizing: min (the smaller: h only refines) "
          "or replace (h alone); wall, layer and core follow the result", choices=MODES),
))


class SizeField:
    """h(x) from values at points: linear on tetrahedra when given, else inverse-distance weights; NaN outside the support."""

    def __init__(self, points: np.ndarray, values: np.ndarray, tets: np.ndarray | None = None,
                 source: str = "the size field"):
        from scipy.spatial import cKDTree

        self.points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        self.values = np.asarray(values, dtype=np.float64)
        self.source = source
        if self.values.ndim != 1 or len(self.values) != len(self.points) or len(self.points) < 2:
            raise BadInputError(f"{source}: a size field needs one value per point and at least 2 points, got "
                                f"values of shape {self.values.shape} for {len(self.points)} points")
        check_positive(self.values, self.points, source)
        self.tree = cKDTree(self.points)
        k = min(SPACING_NEIGHBOUR + 1, len(self.points))
        self.spacing = self.tree.query(self.points, k)[0][:, -1]
        self.tets = None
        if tets is not None and len(tets):
            self._set_tets(np.asarray(tets, dtype=np.int64))

    def _set_tets(self, tets: np.ndarray) -> None:
        from scipy.spatial import cKDTree

        p = self.points[tets]
        edges = (p[:, 1:] - p[:, :1]).transpose(0, 2, 1)  # columns p1-p0, p2-p0, p3-p0
        det = np.linalg.det(edges)
        ok = np.abs(det) > 1e-12 * np.abs(edges).max() ** 3
        self.inverse = np.zeros_like(edges)
        self.inverse[ok] = np.linalg.inv(edges[ok])
        self.tets, self.usable = tets, ok
        self.cell_tree = cKDTree(p.mean(axis=1))

    def __call__(self, x: np.ndarray) -> np.ndarray:
        idx, w = self.weights(x)
        return np.sum(w * self.values[idx], axis=1)

    def weights(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Return (index, weight), each (n, k): the field at x[i] is Σ_j weight[i, j] · value[index[i, j]];
        the weights are NaN outside the support."""
        x = np.asarray(x, dtype=np.float64).reshape(-1, 3)
        distance, nearest = self.tree.query(x, 1, distance_upper_bound=SUPPORT_FACTOR * self.spacing.max())
        inside = np.flatnonzero(np.isfinite(distance))
        inside = inside[distance[inside] <= SUPPORT_FACTOR * self.spacing[nearest[inside]]]
        k = min(TET_CANDIDATES if self.tets is not None else IDW_NEIGHBOURS, len(self.points))
        idx, w = np.zeros((len(x), 4 if self.tets is not None else k), dtype=np.int64), np.full((len(x), 4 if self.tets is not None else k), np.nan)
        if len(inside):
            idx[inside], w[inside] = self._linear(x[inside]) if self.tets is not None else self._idw(x[inside])
        return idx, w

    def _linear(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        k = min(TET_CANDIDATES, len(self.tets))
        cand = self.cell_tree.query(x, k)[1].reshape(len(x), k)
        lam = np.einsum("nkij,nkj->nki", self.inverse[cand], x[:, None, :] - self.points[self.tets[cand, 0]])
        bary = np.concatenate([1 - lam.sum(axis=2, keepdims=True), lam], axis=2)
        score = np.where(self.usable[cand], bary.min(axis=2), -np.inf)
        best = score.argmax(axis=1)
        rows = np.arange(len(x))
        weights = np.clip(bary[rows, best], 0, None)
        weights /= np.maximum(weights.sum(axis=1, keepdims=True), 1e-300)
        return self.tets[cand[rows, best]], weights

    def _idw(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        k = min(IDW_NEIGHBOURS, len(self.points))
        d, idx = self.tree.query(x, k)
        d, idx = d.reshape(len(x), k), idx.reshape(len(x), k)
        w = 1.0 / np.maximum(d, 1e-12 * max(self.spacing.min(), 1e-300)) ** 2
        return idx, w / w.sum(axis=1, keepdims=True)


def check_positive(values: np.ndarray, points: np.ndarray, source: str) -> None:
    """Raise BadInputError when a size is not a finite number > 0, naming the first such point."""
    bad = ~(np.isfinite(values) & (values > 0))
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise BadInputError(f"{source}: the size is {values[k]} at point {k} {np.round(points[k], 4).tolist()} "
                            f"({int(bad.sum())} such points); every target edge length must be a finite number > 0")


def evaluate_on(surface: Surface, field: Callable, source: str) -> np.ndarray:
    """Return h at every point of `surface`; BadInputError when points lie outside the field's support
    (the first named) or the field gives a size that is not a finite number > 0 there."""
    h = np.asarray(field(surface.points), dtype=np.float64).reshape(-1)
    if len(h) != surface.n_points:
        raise BadInputError(f"{source} gave {len(h)} sizes for {surface.n_points} points")
    outside = np.isnan(h)
    if outside.any():
        k = int(np.flatnonzero(outside)[0])
        raise BadInputError(
            f"{source} does not cover the vessel: {int(outside.sum())} of {surface.n_points} surface points lie "
            f"outside its support, the first at {np.round(surface.points[k], 4).tolist()}; give a field on a mesh "
            "or point cloud of this vessel (same units, after --scale)")
    check_positive(h, surface.points, source)
    return h


def combined_field(surface: Surface, tube: np.ndarray, h: np.ndarray, mode: str, min_edge: float | None = None,
                   max_edge: float | None = None, gradation: float | None = None) -> np.ndarray:
    """Return the wall target: min(tube, h) (`min`) or h (`replace`), clamped to [min_edge, max_edge], graded at g."""
    length = np.minimum(tube, h) if mode == "min" else np.array(h, dtype=np.float64)
    if min_edge is not None or max_edge is not None:
        length = np.clip(length, min_edge, max_edge)
    return length if gradation is None else limit_gradation(surface, length, gradation)
