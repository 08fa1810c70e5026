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

The stage reports the largest displacement (where, and over the mean edge), the largest distance of a
moved point from the surface before, and the volume change.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from vascfem.errors import BadInputError
from vascfem.geometry.locator import Locator
from vascfem.geometry.topology import boundary_edges, umbrella_operator, unique_edges, vertex_normals
from vascfem.model import Surface
from vascfem.options import Param, ParamGroup
from vascfem.surface.check import closed_volume

METHODS = ("none", "taubin", "laplace")

TAUBIN_LAMBDA = 0.5
"""Taubin's shrinking step λ (his paper's example value); μ follows from the pass band."""

VOLUME_STEPS = 3
"""Newton steps of the volume correction after Taubin (each leaves about the square of the error before)."""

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


class SmoothingResult(NamedTuple):
    """What smoothing did: the largest displacement and where, the largest distance of a moved point from
    the surface before (the shape change: most of a displacement is along the surface), the enclosed
    volume before and after."""

    max_displacement: float
    where: np.ndarray
    max_deviation: float
    mean_edge: float
    volume_before: float
    volume_after: float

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


def smooth_surface(surface: Surface, smooth: str = PARAMS["smooth"].default,
                   smooth_iterations: int = PARAMS["smooth_iterations"].default,
                   smooth_passband: float = PARAMS["smooth_passband"].default,
                   smooth_relaxation: float = PARAMS["smooth_relaxation"].default) -> tuple[Surface, SmoothingResult]:
    """Return (smoothed surface, SmoothingResult): `smooth` steps on every vertex not on an open end.

    Parameters: `PARAMS`. The triangles, ids and point data are kept; only the points move.
    """
    PARAMS.check(smooth=smooth, smooth_iterations=smooth_iterations, smooth_passband=smooth_passband,
                 smooth_relaxation=smooth_relaxation)
    if surface.n_triangles == 0:
        raise BadInputError("cannot smooth a surface without triangles")
    free = np.ones(surface.n_points, dtype=bool)
    free[boundary_edges(surface.triangles).ravel()] = False
    before = closed_volume(surface)
    if smooth == "none":
        points = surface.points
    else:
        points = smooth_points(surface.points, surface.triangles, free, smooth, smooth_iterations, smooth_passband,
                               smooth_relaxation)
    moved = np.linalg.norm(points - surface.points, axis=1)
    k = int(np.argmax(moved))
    edges, _ = unique_edges(surface.triangles)
    mean_edge = float(np.linalg.norm(surface.points[edges[:, 0]] - surface.points[edges[:, 1]], axis=1).mean())
    deviation = Locator(surface).closest(points).distance.max() if smooth != "none" else 0.0
    result = SmoothingResult(float(moved[k]), surface.points[k].copy(), float(deviation), mean_edge, before,
                             closed_volume(Surface(points, surface.triangles)))
    return Surface(points, surface.triangles, surface.ids, surface.point_data), result
