"""The measures on a rounded vessel end that place its cut: its radius, its apex, its shoulder, the tube behind.

The ends stage (`vascfem.surface.ends`, step 1) cuts each rounded tip of a surface, closed or open, at its dome's base
(`vascfem.surface.domes`). What it needs besides:
- `tip_radii`: the vessel's radius near a tip, read along the provisional centerline a few of the vessel's own
  radii in (TIP_DEPTHS), where the tube is and the dome is not;
- `apex`: where the provisional axis meets the end, for a geodesic tip that landed on the rim of a short,
  flat-topped end;
- `past_shoulder`: a real segmentation's end narrows over a shoulder before its dome, where the wall's
  inclination is below the dome's contours, so the cut at the base leaves a small cap; the cut moves in, at most
  SHOULDER × R, to the first clean cut where the section is full (its area-equivalent radius at least FULL × the
  tube's, the line fitted over TUBE_FIT radii behind the base; `domes.section_radius`);
- `opens_a_tube`: whether the vessel behind a cut is a tube (TUBE_BEHIND) or the neck of an aneurysm sac.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from vascfem.model import Opening, Surface
from vascfem.surface.cuts import STEP, along, direction, first_clean
from vascfem.surface.domes import section_radius

TIP_DEPTHS = (2.0, 3.0, 4.0)
"""A tip's vessel radius is measured this many of its own radii in from it (`tip_radii`)."""

SHOULDER = 0.3
"""A dome's cut moves at most this × R further in, past the shoulder before the dome (`past_shoulder`)."""

FULL = 0.995
"""... to where the section is full: its area-equivalent radius this × the tube's (the capped aorta's outlets
narrow 2-3% over the 0.2-0.4 R before their domes, where the wall's inclination is below the dome's contours;
a cap on that shoulder is 3-5% small in area, and so is the flow split by area)."""

TUBE_FIT = (0.5, 1.5)
"""The tube's radius there is the line fitted to the section radii over these radii behind the dome's base."""

TUBE_BEHIND = (0.5, 2.0)
"""A tip's cut opens a vessel when the wall stays ≥ [0] × its radius from the centerline over [1] radii inward
(measured on domed shared models and the capped aorta: ≥ 0.59; behind the aneurysm sac: 0.25)."""


def past_shoulder(s: Surface, base, radius: float, seeds, others, found, max_clip: float):
    """Return (cut, how far it lies behind `found`, in radii): the cut `found` at the dome's base moved in, parallel
    to the base, to the first clean cut from where its section is full, at most SHOULDER × radius behind the base
    and removing at most `max_clip` radii; `found` as it is when its section is full already, or is nowhere (a
    junction or a stenosis behind).

    Full: the area-equivalent radius ρ = √(A/π) of the section (`domes.section_radius`) is at least FULL × ρ_tube(t),
    the line fitted to ρ over TUBE_FIT radii behind the base; the crossing is interpolated between positions
    STEP / 2 apart. A segmentation's rounded end narrows over a shoulder before its dome, where the wall's inclination is
    below the dome's contours; an ellipsoidal dome has none, and its base section is the tube's."""
    origin, normal = base[0], base[1]
    near = (np.linalg.norm(s.points - origin, axis=1) < (TUBE_FIT[1] + 1.5) * radius)[s.triangles].any(axis=1)
    triangles = s.triangles[near]

    def rho(t):  # the section radius t radii behind the base, or None
        return section_radius(s, triangles, origin - t * radius * normal, normal, radius)

    behind = [(t, r) for t in np.linspace(*TUBE_FIT, 5) if (r := rho(t)) is not None]
    if len(behind) < 3:
        return found, 0.0
    tube = np.polyfit(*np.array(behind).T, 1)

    def deficit(t, r):  # < 0 while the section is not full
        return r / (FULL * np.polyval(tube, t)) - 1.0

    def depth(cut):  # how far behind the base a cut lies, in radii
        return float((origin - cut[0].points[cut[1][0]]) @ normal) / radius

    t = start = depth(found)
    last = -np.inf
    while t < SHOULDER:
        r = rho(t)
        d = -np.inf if r is None else deficit(t, r)
        if d >= 0:
            if t == start:
                break
            at = t - STEP / 2 * (1 + last / (d - last)) if np.isfinite(last) else t
            cut = first_clean(s, lambda u: (origin - u * normal, normal), radius, seeds, others, at, max_clip,
                               (SHOULDER + STEP) * radius, taper=False)
            return (found, 0.0) if cut is None else (cut, depth(cut) - start)
        last, t = d, t + STEP / 2
    return found, 0.0


def apex(s: Surface, normals: np.ndarray, axis: np.ndarray, radius: float) -> int:
    """Return the vertex where the provisional axis (from a tip inward) meets the end: of the vertices within
    2 radii of the axis point one radius in, beyond it along ν (`direction`) and facing out (n·ν > ½;
    `normals` the unit vertex normals), the one nearest the line through it along ν (on a dome its apex, on
    a flat-topped end the middle of the top)."""
    nu = direction(axis, radius)
    arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(axis, axis=0), axis=1))]
    d = s.points - along(axis, arc, radius)
    out = (np.linalg.norm(d, axis=1) < 2.0 * radius) & (d @ nu > 0) & (normals @ nu > 0.5)
    if not out.any():
        return int(np.argmax(d @ nu))
    ids = np.flatnonzero(out)
    lateral = np.linalg.norm(d[ids] - np.outer(d[ids] @ nu, nu), axis=1)
    return int(ids[np.argmin(lateral)])


def opens_a_tube(s: Surface, axis: np.ndarray, center: np.ndarray, radius: float) -> bool:
    """Return whether the vessel behind a cut of radius `radius` centred at `center` is a tube: along the
    provisional centerline, over TUBE_BEHIND[1] radii inward, the wall of `s` (the surface after the cut: the
    dome beyond it, 0.3 R from a short dome's base, must not count) stays at least TUBE_BEHIND[0] × radius
    away (behind an aneurysm sac the centerline runs through its neck, at 0.25 × the sac's radius)."""
    arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(axis, axis=0), axis=1))]
    start = arc[np.argmin(np.linalg.norm(axis - center, axis=1))]
    behind = np.array([along(axis, arc, t) for t in np.linspace(start, start + TUBE_BEHIND[1] * radius, 20)])
    return bool(cKDTree(s.points).query(behind)[0].min() >= TUBE_BEHIND[0] * radius)


def tip_radii(s: Surface, openings: list[Opening], axes: dict) -> list[float]:
    """Return the vessel radius near each provisional tip opening: the median of the distances ρ to the wall from
    the axis points where the depth t from the tip first reaches d × ρ(t), d in TIP_DEPTHS (the vessel's own radii:
    a small branch ends many of them from its junction; one such point may still lie in a long dome)."""
    tree = cKDTree(s.points)
    out = []
    for k in range(len(openings)):
        axis = axes[k]
        depth = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(axis, axis=0), axis=1))]
        rho = tree.query(axis)[0]
        at = [int(np.argmax(depth >= d * rho)) if (depth >= d * rho).any() else len(axis) - 1 for d in TIP_DEPTHS]
        out.append(float(np.median(rho[at])))
    return out
