"""Clean planar cuts across a vessel end: the test of one cut and the search for the first clean one inward.

A cut by the plane (origin, normal ν, pointing out of the vessel) is clean (`clean_cut`) when the whole rim
of the end lies beyond the plane, the piece cut away (the part beyond the plane connected to the rim) reaches
no other end, the cut leaves one new loop and one piece, the section is round enough (ROUND) and centred on
the axis (CENTRED), and the wall behind it runs along the axis: the area-weighted mean of n·ν over a band
BAND × R deep is under TAPER (on a rounded tip the wall turns towards the axis). Without `taper` (the cuts
parallel to a dome's base or to a nearly flat cap) the wall behind the cut is not tested.

The search (`first_clean`) tries the planes from a start position inward in steps of STEP × R, refines the
first clean one by REFINE bisections towards the last one that was not, and gives up once the cut would remove
more than a limit of radii; `scan` searches along a provisional centerline, each plane normal to the axis chord
AXIS_CHORD × R behind it. Each trial cut is made by `trim.clip_by_plane`.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from vascfem.errors import BadInputError
from vascfem.geometry.topology import boundary_loops, triangle_areas, triangle_components, unique_edges
from vascfem.model import Surface
from vascfem.surface.closed_ends import wall_inclination
from vascfem.surface.openings import rim_geometry
from vascfem.surface.trim import clip_by_plane

STEP = 0.1
"""Cut positions are tried this × R apart along the axis."""

REFINE = 3
"""Bisections between the last position that is not clean and the first that is."""

AXIS_CHORD = 2.0
"""The cut's normal is the chord of the axis from the cut to this × R inward: the vessel's direction
behind the cut (the last radius of a provisional centerline bends towards the rim's or the tip's centre)."""

ROUND = 0.4
"""A clean section has min / max distance of its rim to its centre at least this (clean shared ends: ≥ 0.58)."""

CENTRED = 0.5
"""... and its centre within this × its radius of the axis point."""

BAND = 0.25
"""The wall direction is measured on the band this × R deep behind the cut."""

TAPER = 0.07
"""... where the mean n·ν of the wall may be at most this (sin 4°): on the rounded tips of the capped
aorta it reaches 0.15 (sin 8.6°) about where the open aorta was cut."""


def scan(s: Surface, axis: np.ndarray, radius: float, seeds, others, start: float, limit: float, label: str):
    """Return (surface, new rim, length removed) of the first clean cut normal to `axis` from `start` radii
    inward; BadInputError naming the end when every clean cut would remove more than `limit` radii."""
    arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(axis, axis=0), axis=1))]

    def plane(t):
        origin = along(axis, arc, t)
        normal = origin - along(axis, arc, t + AXIS_CHORD * radius)
        return origin, normal / np.linalg.norm(normal)

    found = first_clean(s, plane, radius, seeds, others, start, limit, arc[-1])
    if found is None:
        raise BadInputError(f"{label}: no clean planar cut within {limit:g} radii of the end (a cut there leaves "
                            "several loops, a section of odd shape, or a wall that does not run along the vessel); "
                            "cut the end by hand, raise --max-clip, or give a plane in clip_planes; if it is a "
                            "boundary loop the check kept as neither clearly a vessel end nor clearly a hole (`vascfem "
                            "info` lists the loops, K of each), `--fill-hole K` closes it as a hole in the wall, "
                            "`--keep-opening K` keeps it as an end")
    return found[:3]


def first_clean(s, plane, radius, seeds, others, start, limit, end, taper=True):
    """Return the clean_cut result of the first clean plane(t), t = start × radius, + STEP × radius, ... < end
    (refined by REFINE bisections), or None when it removes more than `limit` × the radius of the section it
    leaves (the vessel's local radius: a damaged rim's own radius is larger)."""
    edges = unique_edges(s.triangles)[0]
    t, last = start * radius, None
    while t < end:
        origin, normal = plane(t)
        if float(((s.points[seeds] - origin) @ normal).max()) > limit * radius:
            return None
        found = clean_cut(s, origin, normal, seeds, others, radius, edges, taper)
        if found is not None:
            if found[2] > limit * rim_geometry(found[0].points, found[1])[2]:
                return None
            if last is not None:
                lo, hi = last, t
                for _ in range(REFINE):
                    mid = 0.5 * (lo + hi)
                    trial = clean_cut(s, *plane(mid), seeds, others, radius, edges, taper)
                    lo, hi, found = (lo, mid, trial) if trial is not None else (mid, hi, found)
            return found
        last, t = t, t + STEP * radius
    return None


def along(axis: np.ndarray, arc: np.ndarray, t: float) -> np.ndarray:
    """Return the point of the polyline at arc length t (clamped to its ends)."""
    return np.array([np.interp(t, arc, axis[:, k]) for k in range(3)])


def direction(axis: np.ndarray, radius: float) -> np.ndarray:
    """Return the unit direction of the vessel out of its end: the chord of `axis` (from the end inward) from
    1 to 1 + AXIS_CHORD radii in, behind the last radius, where a provisional centerline bends towards the tip."""
    arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(axis, axis=0), axis=1))]
    d = along(axis, arc, radius) - along(axis, arc, (1 + AXIS_CHORD) * radius)
    return d / np.linalg.norm(d)


def clean_cut(s: Surface, origin, normal, seeds, others, radius: float, edges=None, taper: bool = True):
    """Return (clipped surface, new rim, length removed, area removed) of the cut by the plane (origin, normal), or None
    when the cut is not clean (the module docstring; without `taper`, the wall behind it is not tested)."""
    d = (s.points - origin) @ normal
    if not (d[seeds] > 0).all():
        return None
    beyond = d > 0
    edges = unique_edges(s.triangles)[0] if edges is None else edges
    e = edges[beyond[edges].all(axis=1)]
    _, label = connected_components(sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])),
                                                  shape=(s.n_points, s.n_points)), directed=False)
    piece = beyond & np.isin(label, label[seeds])
    if len(others) and piece[others].any():
        return None
    if taper and wall_inclination(s, origin, normal, radius, BAND) > TAPER:
        return None  # the wall closes behind the plane (cheap test first: the band barely changes by the cut)
    clipped = clip_by_plane(s, origin, normal, region=piece)
    tol = 1e-6 * radius
    new = [rim for rim in boundary_loops(clipped.triangles)
           if np.abs((clipped.points[rim] - origin) @ normal).max() < tol]
    if len(new) != 1 or triangle_components(clipped.triangles)[0] != 1:
        return None
    rim = new[0]
    center, rim_normal, r, _ = rim_geometry(clipped.points, rim)
    dist = np.linalg.norm(clipped.points[rim] - center, axis=1)
    if rim_normal @ normal < 0.99 or np.linalg.norm(center - origin) > CENTRED * r or dist.min() < ROUND * dist.max():
        return None
    if taper and wall_inclination(clipped, center, normal, r, BAND) > TAPER:
        return None
    removed_area = triangle_areas(s.points, s.triangles).sum() - triangle_areas(clipped.points, clipped.triangles).sum()
    return clipped, rim, float(d[piece].max()), float(removed_area)
