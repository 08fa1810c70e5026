"""Where the target edge is too long for the geometry under it: the local feature size of T0, and the
field shrunk to it (or around a place the remesher could not mesh) and blended back into the rest.

Two distances bound the edge at a wall point p with outward unit normal n (the area-weighted normal of
its wall triangles; the caps are left out, their corner with the wall is no feature):

- D(p), the distance across the lumen: from p along −n to the first wall beyond p (`first_hits`).
  In a tube of radius R, D = 2R; a chord of length L on a circle of radius R spans 2·asin(L / 2R),
  so L = R is a hexagon around the lumen (R_el = 1 on a tube, the coarsest the pipeline is asked for);
  much beyond it the remeshed wall's chords cut across the lumen and the projections of split
  midpoints land on the opposite wall;
- g(p), the gap to an opposite wall outside the lumen: from p along +n to the first wall (an aneurysm
  lying on its parent, two vessels side by side, the two legs of a tight bend). An edge that spans
  the gap has its midpoint projected onto the other wall, and the surface folds there.

Rays, not inscribed balls: on a marching-cubes staircase the ball at a vertex is stopped by the next
stair (0.8 voxel on the CT aorta: 56% of its wall read under 1.25·L), while a ray along the vertex
normal leaves the stair it starts on. The local feature size is λ(p) = min(D(p) / β_D, g(p) / β_g),
`DIAMETER_EDGES` and `GAP_EDGES` target edges, and the shrunk field is L' = min(L, λ) blended back
into L (`graded_minimum`).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from vascfem.geometry.intersections import first_hits
from vascfem.geometry.topology import vertex_normals
from vascfem.model import WALL_ID, Surface
from vascfem.sizing.fields import limit_gradation

DIAMETER_EDGES = 1.6
"""β_D: the target may be at most D / 1.6 = 1.25·R in a tube (five edges around it): a margin of 25%
over the hexagon, so that a tube at R_el ≤ 1.25 is not shrunk by the few per cent D reads off 2·R_c."""

GAP_EDGES = 1.0
"""β_g: the target may be at most the gap g to the opposite wall outside (the example vessel's
aneurysm overhangs its parent: at its neck g is 0.27 × the target at R_el 1, which folded the
remeshed surface at R_el 0.8)."""

FACING_COS = -0.5
"""A wall the ray hits bounds p only where it faces p: the normal at the hit point (the vertex normal
of T0's point nearest to it) is more than 120° from p's (an opposite wall in a tube: 180°; the
aneurysm's underside over its parent's wall at the neck: 150-180°). What the ray meets beside p is
not: a bump of the wall's own noise hit on its flank (the abdominal aorta with 30% vertex noise at
R_el 0.3: 0.6% of the wall shrunk to 0.15·L without this test; at R_el 1, 7.2% to 0.04·L), a folded
sliver of T0 next to p (the cerebral aneurysm: D read 0.07·L off a valence-3 vertex whose third
triangle is flipped)."""

REACH = 1.25
"""The rays look REACH·β·L(p) far (β_D inward, β_g outward): a wall farther than β·L gives λ ≥ L, which
shrinks nothing (`graded_minimum` takes only λ < L), so the rays stop a margin of 25% past it. The
first hit within that reach is the one a longer ray finds, so λ < L is the same and the field the same
bits as with the 4·L rays of before, in 0.7 of their CPU s (cerebral_arteries)."""

SHRINK_GRADATION = 0.3
"""Growth of the target per unit length from a shrunk place back to the field (1 / 0.3: from half the
field back to it over about 1.7 of its edges)."""


def local_feature_size(surface: Surface, length: np.ndarray) -> np.ndarray:
    """Return λ(p) = min(D(p) / β_D, g(p) / β_g) at each wall point of `surface` off the rims (inf on the
    rims and the caps, and where neither D / β_D nor g / β_g is within `REACH`·L(p)); `length`: the target edge
    per point. D, g: the first hits of p ∓ t·n, t > 0, on wall triangles not incident to p, where the
    wall hit faces p (`FACING_COS`; else inf). A rim point (its normal is one-sided and tilted: its
    rays graze its own end) reads nothing: the rims take their neighbours' values through the blend."""
    wall, tri = np.unique(surface.triangles[surface.ids == WALL_ID], return_inverse=True)
    out = np.full(surface.n_points, np.inf)
    if len(wall) == 0:
        return out
    points, tri, index = surface.points[wall], tri.reshape(-1, 3), np.arange(len(wall))
    normal = vertex_normals(points, tri)
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-300)
    origin, direction = np.r_[points, points], np.r_[-normal, normal]
    reach = REACH * np.r_[DIAMETER_EDGES * length[wall], GAP_EDGES * length[wall]]
    hit = first_hits(points, tri, origin, direction, np.r_[index, index], reach)
    found = np.flatnonzero(np.isfinite(hit))
    if len(found):
        q = cKDTree(points).query(origin[found] + hit[found, None] * direction[found])[1]
        hit[found[np.einsum("kd,kd->k", normal[q], normal[found % len(wall)]) >= FACING_COS]] = np.inf
    across, gap = hit.reshape(2, -1)
    out[wall] = np.minimum(across / DIAMETER_EDGES, gap / GAP_EDGES)
    out[surface.triangles[surface.ids != WALL_ID].ravel()] = np.inf
    return out


def graded_minimum(surface: Surface, length: np.ndarray, limit: np.ndarray,
                   gradation: float = SHRINK_GRADATION) -> np.ndarray:
    """Return L'_i = min(L_i, min_j (λ_j + g·d_ij)) over the points j with a finite limit λ_j < L_j,
    d along surface edges: the field shrunk to λ and blended back at gradation g, and exactly L wherever
    no shrunk point is near enough (`limit_gradation` with only those points as sources)."""
    shrunk = np.isfinite(limit) & (limit < length)
    if not shrunk.any():
        return length
    sources = np.where(shrunk, limit, length.max())  # ≥ every L_i elsewhere: never the minimum
    return np.minimum(length, limit_gradation(surface, sources, gradation))
