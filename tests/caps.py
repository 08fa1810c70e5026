"""Closed vessel surfaces capped the way users' tools cap them, made here without those tools.

VMTK's `vmtksurfacecapper` closes each open end of a lumen surface in one of these styles (its
`annular` and `concaveannular` methods pair the boundaries of a vessel wall's inner and outer
surfaces: they refuse an odd number of ends and join a tube's inlet to its outlet, so they do not
apply to a lumen):

- `simple_capped`: the rim polygon triangulated with no interior points (VMTK's `simple`: an ear
  cut, long slivers across the cap, aspect ratios in the thousands on the aorta).
- `centerpoint_capped`: a fan from the rim's centre (VMTK's `centerpoint`; vascfem's own provisional
  fan, `capping.fan_capped`, is the same cap: VMTK's centre is the mean of the rim points too).
- `smooth_capped`: a curved cap bulging out of the end, tangent to the wall at the rim (VMTK's
  `smooth`, 8 rings, constraint 1: 0.44-0.67 R high on the shared models). Here the ellipsoidal dome
  of `test_ends.domed`, `BULGE` radii high.

A capper caps whatever rim it is given, and real rims are not quite planar (the shared aneurysm's
stray up to 0.07 R from their planes): `warped` bends the wall near each end so its rim strays
`amplitude` × R from its plane, and the caps above then are not coplanar (a fan from a saddle rim's
centre is a shallow saddle of triangles).
"""

from __future__ import annotations

import numpy as np

from test_ends import domed
from vascfem.model import Surface
from vascfem.surface.capping import plane_frame
from vascfem.surface.capping import fan_capped
from vascfem.surface.openings import assign_caps, find_openings

BULGE = 0.6
"""Height of a smooth cap over the radius (VMTK's smooth caps on the shared models: 0.44-0.67)."""

WARP_DEPTH = 2.0
"""`warped` bends the wall over this many radii behind each rim, fading linearly to nothing."""


def ear_cut(uv: np.ndarray) -> np.ndarray:
    """Return the (n − 2, 3) counter-clockwise triangles of a simple counter-clockwise 2-D polygon with no
    interior points, cut ear by ear as VTK's vtkPolygon does for VMTK's simple capper: each time the ear
    (a convex corner whose triangle holds no other corner) of least perimeter² / area."""
    left, triangles = list(range(len(uv))), []
    while len(left) > 3:
        p = uv[left]
        a, b = np.roll(p, 1, axis=0), np.roll(p, -1, axis=0)
        area = 0.5 * ((p[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1]) - (p[:, 1] - a[:, 1]) * (b[:, 0] - a[:, 0]))
        reflex = p[area <= 0]
        ear = area > 0
        for k in np.flatnonzero(ear):  # a reflex corner strictly inside the ear's triangle blocks it
            corners = (a[k], p[k], b[k])
            sides = [(q[0] - c[0]) * (reflex[:, 1] - c[1]) - (q[1] - c[1]) * (reflex[:, 0] - c[0])
                     for c, q in zip(corners, corners[1:] + corners[:1])]
            ear[k] = not np.all(np.stack(sides) > 0, axis=0).any()
        perimeter = np.linalg.norm(p - a, axis=1) + np.linalg.norm(b - p, axis=1) + np.linalg.norm(a - b, axis=1)
        k = int(np.argmin(np.where(ear, perimeter ** 2 / np.maximum(area, 1e-300), np.inf)))
        triangles.append((left[k - 1], left[k], left[(k + 1) % len(left)]))
        del left[k]
    return np.array(triangles + [tuple(left)], dtype=np.int64)


def simple_capped(surface: Surface) -> Surface:
    """Return the surface with each opening closed by its rim polygon ear-cut (`ear_cut`) in the rim's plane,
    facing out of the vessel (+ the opening's normal)."""
    triangles = [surface.triangles]
    for o in find_openings(surface):
        e1, e2, _ = plane_frame(o.normal)
        rim = o.rim[::-1]  # the wall's rim runs clockwise seen from outside: counter-clockwise in (e1, e2)
        d = surface.points[rim] - o.center
        triangles.append(rim[ear_cut(np.stack([d @ e1, d @ e2], axis=1))])
    return Surface(surface.points, np.vstack(triangles))


def centerpoint_capped(surface: Surface) -> Surface:
    """Return the surface with each opening closed by a fan from the mean of its rim points."""
    capped = fan_capped(surface, assign_caps(find_openings(surface)))
    return Surface(capped.points, capped.triangles)


def smooth_capped(surface: Surface, bulge: float = BULGE) -> Surface:
    """Return the surface with each opening closed by a dome `bulge` radii high, tangent to the wall at its rim."""
    return domed(surface, bulge)


def warped(surface: Surface, amplitude: float, waves: int = 2) -> Surface:
    """Return the open surface with the wall near each end moved along the end's normal n by
    amplitude × R × sin(waves θ) × (1 + s / (WARP_DEPTH R)) (θ the angle about the end's centre c, s = (x − c)·n
    in [−WARP_DEPTH R, 0] behind the rim, nothing beyond): the rim strays `amplitude` × R from its plane
    (2 waves: a saddle, which no plane fits better), the wall behind it bends gently back."""
    points = surface.points.copy()
    for o in find_openings(surface):
        e1, e2, n = plane_frame(o.normal)
        d = surface.points - o.center
        s, theta = d @ n, np.arctan2(d @ e2, d @ e1)
        near = (s <= 1e-9 * o.radius) & (s > -WARP_DEPTH * o.radius) & (np.linalg.norm(d, axis=1) < 3 * o.radius)
        fade = 1 + s[near] / (WARP_DEPTH * o.radius)
        points[near] += np.outer(amplitude * o.radius * np.sin(waves * theta[near]) * fade, n)
    return Surface(points, surface.triangles)
