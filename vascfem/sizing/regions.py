"""Refinement regions: spheres where the target edge length is a factor of the sizing field, blended into
the surroundings within a gradation limit (VaMPy's and SimVascular's refinement spheres).

Inside a sphere (centre c, radius r, factor f ≤ 1) the target is f·L; around it the target grows back
to L no faster than g per unit length along the surface: L'_i = min(L_i, min_{j in a sphere} (f_j·L_j +
g·d_ij)), d along surface edges (`vascfem.sizing.fields.limit_gradation` with only the sphere points as
sources), so the field away from the spheres is left exactly as it was. g is --gradation when given,
else BLEND_GRADATION. Overlapping spheres take the smallest factor. A factor above 1 (coarsening) is
not offered: blending a coarser patch into a finer field would need the opposite limit.
"""

from __future__ import annotations

import numpy as np

from vascfem.errors import BadInputError
from vascfem.model import Surface
from vascfem.options import Param, ParamGroup
from vascfem.sizing.fields import limit_gradation

BLEND_GRADATION = 0.2
"""Growth of the target edge per unit length around a sphere when no --gradation is given: from f·L back
to L over (1 − f)·L / 0.2, i.e. 2.5 edges of the finer size for f = 0.5 (the remesher keeps its f ≤ 1.2
and valence-6 shares through such a transition; measured on the carotid bifurcation)."""

PARAMS = ParamGroup("sizing", "Refinement regions", (
    Param("refine", float, (), "a sphere (centre X Y Z, radius R, in mm after --scale) where the target edge is "
          f"FACTOR (in (0, 1]) × the field, blended into the surroundings at the --gradation limit (else "
          f"{BLEND_GRADATION:g}); TOML: a list of [x, y, z, r, factor]", multiple=True, nargs=5,
          metavar="X Y Z R FACTOR", none="no regions"),
))


def check_regions(refine) -> None:
    """Raise BadInputError when a region's radius is not > 0 or its factor not in (0, 1]."""
    for k, (x, y, z, r, factor) in enumerate(refine):
        if not r > 0 or not 0 < factor <= 1:
            raise BadInputError(f"bad option: --refine region {k + 1} ({x:g} {y:g} {z:g} {r:g} {factor:g}) needs a "
                                f"radius R > 0 and a FACTOR in (0, 1]")


def refined_field(surface: Surface, length: np.ndarray, refine=PARAMS["refine"].default,
                  gradation: float | None = None) -> np.ndarray:
    """Return L'_i = min(L_i, min_{j in a sphere} (f_j·L_j + g·d_ij)): the field refined in the spheres of
    `refine` ((x, y, z, r, factor) each) and blended at gradation g (BLEND_GRADATION when None)."""
    refine = PARAMS["refine"].checked(refine)
    check_regions(refine)
    if not refine:
        return length
    target = np.full(surface.n_points, np.inf)
    for x, y, z, r, factor in refine:  # a handful of spheres
        inside = np.linalg.norm(surface.points - (x, y, z), axis=1) <= r
        target[inside] = np.minimum(target[inside], factor * length[inside])
    if not np.isfinite(target).any():
        return length
    g = BLEND_GRADATION if gradation is None else gradation
    sources = np.where(np.isfinite(target), target, length.max())  # ≥ every L_i: never the minimum
    return np.minimum(length, limit_gradation(surface, sources, g))


def regions_missing(surface: Surface, refine) -> list[int]:
    """Return the (1-based) numbers of the regions that contain no point of the surface."""
    return [k + 1 for k, (x, y, z, r, _) in enumerate(refine)
            if not (np.linalg.norm(surface.points - (x, y, z), axis=1) <= r).any()]
