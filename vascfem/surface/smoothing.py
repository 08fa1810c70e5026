"""Smoothing of a noisy lumen surface (segmentation staircase and speckle): Taubin or Laplace, with the
open ends fixed so every rim stays where it was and the caps stay planar.

Both methods step with the umbrella operator U = W − I (W averages each vertex's edge neighbours, a
row-stochastic sparse matrix; rows of fixed vertices are zero): x ← x + s·U x.

- ``taubin`` (Taubin 1995, "A signal processing approach to fair surface design"): each iteration is a
  shrinking step s = λ and an inflating step s = μ, with λ = 0.5 and μ from the pass band k_PB = 1/λ + 1/μ
  (μ = 1/(k_PB − 1/λ); the default k_PB 0.1 gives μ = −0.526). It is a low-pass filter: frequencies above
  k_PB are damped, the shape below them kept. VMTK's vmtksurfacesmoothing runs the windowed-sinc
  variant of the same filter (its defaults: pass band 0.1 as VaMPy uses it, 30 iterations); plain
  Taubin is used here. What little volume it still changes is then given back by moving the free
  vertices along their normals by one common offset (Newton steps on the enclosed volume, the open
  ends closed by fans), so the Taubin result keeps the volume to round-off.
- ``laplace``: s = `smooth_relaxation` (VMTK's default 0.01) every iteration; it shrinks the surface,
  which the stage reports.

Smoothing never makes a crossing. Where two parts of the wall lie closer than a step moves them (a thin
gap, a pinched tube), the steps, or Taubin's common volume offset, can carry one through the other: a
tube of edge 0.3 pinched to a gap of 0.05 gets 18 crossing pairs from Taubin at the defaults (measured:
none on the marching-cubes corpus of `tests/marching.py`, nor on two marching-cubes tubes 0.5–2 voxels
apart, whose walls stay a voxel apart). Every crossing triangle pair the result has and the surface
before had not is undone locally (`undo_crossings`): the vertices of the crossing triangles and their
ring go back towards where they started, their displacement halved each round (HALVINGS rounds, then
all the way back, the region growing by a ring each round it still crosses), until no new crossing
remains. The start had none of them, so this ends; vertices elsewhere keep their full displacement.

The stage reports the largest displacement (where, and over the mean edge), the largest distance of a
moved point from the surface before, the volume change, and the vertices pulled back (how many, where).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from vascfem.errors import BadInputError
from vascfem.geometry.intersections import self_intersections
from vascfem.geometry.locator import Locator
from vascfem.geometry.topology import boundary_edges, point_adjacency, umbrella_operator, unique_edges, vertex_normals
from vascfem.model import Surface
from vascfem.options import Param, ParamGroup
from vascfem.surface.loops import closed_volume

METHODS = ("none", "taubin", "laplace")

TAUBIN_LAMBDA = 0.5
"""Taubin's shrinking step λ (his paper's example value); μ follows from the pass band."""

VOLUME_STEPS = 3
"""Newton steps of the volume correction after Taubin (each leaves about the square of the error before)."""

HALVINGS = 4
"""Rounds that halve the displacement of a crossing region before it goes all the way back to its start
(1/2, 1/4, 1/8, 1/16, 0): most of the smoothing is kept where half of it already clears the crossing."""

PARAMS = ParamGroup("smooth", "Smoothing", (
    Param("smooth", str, "none", "smooth T0 before meshing: taubin (volume kept) | laplace (shrinks) | none; "
          "open ends stay fixed", choices=METHODS),
    Param("smooth_iterations", int, 30, "smoothing iterations (Taubin: one λ and one μ step each)", low=1,
          metavar="N"),
    Param("smooth_passband", float, 0.1, "Taubin pass band k_PB = 1/λ + 1/μ (λ = 0.5): lower smooths more",
          low=0, high=1, low_open=True, metavar="K"),
    Param("smooth_relaxation", float, 0.01, "Laplace relaxation factor per iteration", low=0, high=1,
          low_open=True, metavar="S"),
))


class PullBack(NamedTuple):
    """What `undo_crossings` did: the crossing pairs the smoothing made, the vertices pulled back towards
    their start, and per region of them (connected by edges) its centre, its vertex count and the least
    share of the smoothing's displacement a vertex there kept (0: back at its start)."""

    crossings: int
    pulled_back: int
    centres: np.ndarray
    sizes: np.ndarray
    least_kept: np.ndarray


NO_PULL_BACK = PullBack(0, 0, np.zeros((0, 3)), np.zeros(0, dtype=np.int64), np.zeros(0))


class SmoothingResult(NamedTuple):
    """What smoothing did: the largest displacement and where, the largest distance of a moved point from
    the surface before (the shape change: most of a displacement is along the surface), the enclosed
    volume before and after, and the crossings it would have made undone (`PullBack`)."""

    max_displacement: float
    where: np.ndarray
    max_deviation: float
    mean_edge: float
    volume_before: float
    volume_after: float
    pull_back: PullBack

    @property
    def volume_change(self) -> float:
        """Relative change of the enclosed volume (after / before − 1)."""
        return self.volume_after / self.volume_before - 1.0


def taubin_mu(passband: float, lam: float = TAUBIN_LAMBDA) -> float:
    """Return Taubin's inflating step μ = 1 / (k_PB − 1/λ)."""
    return 1.0 / (passband - 1.0 / lam)


def smooth_points(points: np.ndarray, triangles: np.ndarray, free: np.ndarray, method: str, iterations: int,
                  passband: float, relaxation: float) -> np.ndarray:
    """Return the points after `iterations` of Taubin (λ, μ) or Laplace (relaxation) steps x ← x + s·U x
    moving only the `free` ones; Taubin then restores the enclosed volume by a common normal offset."""
    U = umbrella_operator(triangles, len(points), free)
    steps = (TAUBIN_LAMBDA, taubin_mu(passband)) if method == "taubin" else (relaxation,)
    x = points.copy()
    for _ in range(iterations):
        for s in steps:
            x += s * (U @ x)
    if method == "taubin":
        target = closed_volume(Surface(points, triangles))
        for _ in range(VOLUME_STEPS):  # dV/dδ = Σ_free (area at i) / 3 = Σ_free |n_i| / 6
            n = vertex_normals(x, triangles)
            length = np.linalg.norm(n, axis=1)
            unit = np.where(free[:, None], n / np.maximum(length, 1e-300)[:, None], 0.0)
            rate = float(length[free].sum()) / 6.0
            delta = (target - closed_volume(Surface(x, triangles))) / rate
            x += delta * unit
    return x


def _pairs(points: np.ndarray, triangles: np.ndarray) -> set[tuple[int, int]]:
    return set(map(tuple, self_intersections(Surface(points, triangles)).tolist()))


def undo_crossings(start: np.ndarray, smoothed: np.ndarray, triangles: np.ndarray) -> tuple[np.ndarray, PullBack]:
    """Return (points, PullBack): `smoothed` with the crossing pairs that `start` had not undone locally.

    Each vertex keeps a share k of its displacement, x = start + k·(smoothed − start), k = 1 at first. Each
    round takes the new crossing pairs (those `start` has not), halves k on the vertices of their
    triangles grown by as many rings as the rounds they have been on such a triangle, and sets k = 0 on a
    vertex on one for more than HALVINGS rounds, until no new pair is left. A pair whose six vertices are
    all back at their start is a pair of `start`, so the rounds end."""
    pairs = _pairs(smoothed, triangles)
    before = _pairs(start, triangles) if pairs else set()
    new = pairs - before
    if not new:
        return smoothed, NO_PULL_BACK
    made = len(new)
    adjacency = point_adjacency(triangles, len(start))
    kept = np.ones(len(start))
    rounds = np.zeros(len(start), dtype=np.int64)  # rounds a vertex has been on a crossing triangle
    x = smoothed
    while new:
        core = np.unique(triangles[np.array(sorted(new))].ravel())
        rounds[core] += 1
        region = np.zeros(len(start), dtype=bool)
        region[core] = True
        for _ in range(int(rounds[core].max())):  # one ring, and one more per round it crossed before
            region |= adjacency @ region.astype(np.float64) > 0
        kept[region] *= 0.5
        kept[core[rounds[core] > HALVINGS]] = 0.0
        x = np.where((kept < 1)[:, None], start + kept[:, None] * (smoothed - start), smoothed)
        new = _pairs(x, triangles) - before
    moved = np.linalg.norm(smoothed - start, axis=1) > 0
    back = (kept < 1) & moved
    inside = sp.diags(back.astype(np.float64))
    _, label = connected_components(inside @ adjacency @ inside, directed=False)
    _, region = np.unique(label[back], return_inverse=True)
    sizes = np.bincount(region)
    centres = np.stack([np.bincount(region, start[back][:, k]) for k in range(3)], axis=1) / sizes[:, None]
    least = np.ones(len(sizes))
    np.minimum.at(least, region, kept[back])
    order = np.argsort(-sizes, kind="stable")
    return x, PullBack(made, int(back.sum()), centres[order], sizes[order], least[order])


def smooth_surface(surface: Surface, smooth: str = PARAMS["smooth"].default,
                   smooth_iterations: int = PARAMS["smooth_iterations"].default,
                   smooth_passband: float = PARAMS["smooth_passband"].default,
                   smooth_relaxation: float = PARAMS["smooth_relaxation"].default) -> tuple[Surface, SmoothingResult]:
    """Return (smoothed surface, SmoothingResult): `smooth` steps on every vertex not on an open end.

    Parameters: `PARAMS`. The triangles, ids and point data are kept; only the points move. The crossings
    the smoothing would make are undone locally (`undo_crossings`).
    """
    PARAMS.check(smooth=smooth, smooth_iterations=smooth_iterations, smooth_passband=smooth_passband,
                 smooth_relaxation=smooth_relaxation)
    if surface.n_triangles == 0:
        raise BadInputError("cannot smooth a surface without triangles")
    free = np.ones(surface.n_points, dtype=bool)
    free[boundary_edges(surface.triangles).ravel()] = False
    before = closed_volume(surface)
    if smooth == "none":
        points, pull_back = surface.points, NO_PULL_BACK
    else:
        points = smooth_points(surface.points, surface.triangles, free, smooth, smooth_iterations, smooth_passband,
                               smooth_relaxation)
        points, pull_back = undo_crossings(surface.points, points, surface.triangles)
    moved = np.linalg.norm(points - surface.points, axis=1)
    k = int(np.argmax(moved))
    edges, _ = unique_edges(surface.triangles)
    mean_edge = float(np.linalg.norm(surface.points[edges[:, 0]] - surface.points[edges[:, 1]], axis=1).mean())
    deviation = Locator(surface).closest(points).distance.max() if smooth != "none" else 0.0
    result = SmoothingResult(float(moved[k]), surface.points[k].copy(), float(deviation), mean_edge, before,
                             closed_volume(Surface(points, surface.triangles)), pull_back)
    return Surface(points, surface.triangles, surface.ids, surface.point_data), result
