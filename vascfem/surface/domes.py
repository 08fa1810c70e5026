"""Where a rounded vessel end's dome meets its tube (`vascfem.surface.ends` cuts the tips of closed ends there).

The base. With q = n·ν the wall's inclination towards the vessel's axis ν (sin θ, θ the wall's angle to the axis:
0 on a tube), two contours of q round the tip give it: on an ellipsoidal dome (the hemisphere included)
w = r tan θ grows linearly with the height z above the base (r the radius of the section), so the line through
(w, z) of the two contours, extrapolated to w = 0, finds the base (`dome_base`); its plane is the plane fitted
to the contours (a segmentation's image border is seldom normal to the vessel).

The sections. `section_radius` reads the area-equivalent radius of the loop in which a plane cuts a surface near
a point, without cutting it: the ends stage measures the tube behind a dome with it.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from vascfem.geometry.topology import unique_edges, vertex_normals
from vascfem.model import Surface
from vascfem.surface.capping import plane_frame

DOME_LEVELS = (0.25, 0.5)
"""The contours of the wall's inclination q = n·ν = sin θ that locate a dome's base (`dome_base`): levels
above the tube's own noise (|q| up to 0.15 on the capped aorta, whose wall converges before the dome)."""

TUBE_AXIS_ROUNDS = 2
"""The tube's axis and the contours are found again this many times (where the vessel bends behind its end,
the provisional centerline's direction is off it by up to 50°)."""

TUBE_BALL = 1.5
"""The tube's axis is fitted to the wall within this × R of the dome's first contour."""

MAX_DOME_TILT = 30.0
"""The base plane is the plane fitted to the two contours when it is tilted less than this (degrees) from
the tube's normal plane (the image border that closed a segmentation is seldom normal to the vessel), else
the tube's normal plane."""


def angle(a: np.ndarray, b: np.ndarray) -> float:
    """Return the angle between unit vectors a and b in degrees."""
    return float(np.degrees(np.arccos(np.clip(a @ b, -1.0, 1.0))))


def dome_base(s: Surface, rim: np.ndarray, tip: np.ndarray, nu: np.ndarray, radius: float, reach: float):
    """Return (point, unit normal, tilt from the tube's normal plane in degrees) of the plane where the dome
    beyond the provisional tip opening `rim` meets the tube, or None when the wall within `reach` radii of the
    `tip` point has no closed contours of inclination round the vessel's provisional direction `nu` (out of it).

    With q = n·ν (n the vertex normals, ν the axis of the tube behind the dome: `_tube_axis`, fitted behind
    the contours taken first round `nu`), the contours q = Q1 and q = Q2 (DOME_LEVELS)
    around the tip have mean heights z1, z2 along the normal of the plane fitted to both and mean radii
    r1, r2 about their centres. On an ellipsoidal dome with semi-axes R across and a along, r² = R² (1 − z²/a²)
    gives w = r tan θ = −r dr/dz = (R/a)² z, so with w_k = r_k Q_k / √(1 − Q_k²) the base is at
    z0 = z1 − w1 (z2 − z1) / (w2 − w1): exact for every such dome, the hemisphere (w = z) included.
    """
    n = vertex_normals(s.points, s.triangles)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    near = np.linalg.norm(s.points - tip, axis=1) < reach * radius

    def contours_along(nu):
        found = [_inclination_contour(s, n @ nu, level, near, rim, nu) for level in DOME_LEVELS]
        return None if any(c is None for c in found) else found

    contours = contours_along(nu)  # near a tip the provisional centerline can be off the vessel by 40°
    if contours is None:
        return None
    for _ in range(TUBE_AXIS_ROUNDS):
        nu = _tube_axis(s, n, n @ nu, _centroid(contours[0]), radius, nu)
        contours = contours_along(nu)
        if contours is None:
            return None
    means = [_centroid(c) for c in contours]
    spread = np.vstack([np.sqrt(w)[:, None] * (p - m) for (p, w), m in zip(contours, means)])
    normal = np.linalg.svd(spread, full_matrices=False)[2][-1]
    normal = normal if normal @ nu > 0 else -normal
    tilt = angle(normal, nu)
    if tilt < MAX_DOME_TILT:
        nu = normal
    else:
        tilt = 0.0
    z1, z2 = means[0] @ nu, means[1] @ nu
    w1, w2 = (_contour_radius(c, m, nu) * q / np.sqrt(1.0 - q * q) for c, m, q in zip(contours, means, DOME_LEVELS))
    if not (z2 > z1 and w2 > w1):
        return None
    z0 = z1 - w1 * (z2 - z1) / (w2 - w1)
    return means[0] + (z0 - z1) * nu, nu, tilt


def _centroid(contour) -> np.ndarray:
    """Return the centroid of a contour (segment midpoints, segment lengths): of the curve, not of its
    points, which crowd where the mesh is fine."""
    points, lengths = contour
    return np.average(points, axis=0, weights=lengths)


def _contour_radius(contour, center: np.ndarray, nu: np.ndarray) -> float:
    """Return the mean distance of a contour (segment midpoints, lengths) from the line through `center` along ν."""
    points, lengths = contour
    d = points - center
    return float(np.average(np.linalg.norm(d - np.outer(d @ nu, nu), axis=1), weights=lengths))


def _tube_axis(s: Surface, n: np.ndarray, q: np.ndarray, junction: np.ndarray, radius: float, nu: np.ndarray):
    """Return the unit axis (signed like ν) of the tube behind a dome: the direction most normal to the vertex
    normals within TUBE_BALL × radius of the junction where q < DOME_LEVELS[0] / 2 (least squares: the
    eigenvector of Σ n nᵀ with the smallest eigenvalue)."""
    tube = (np.linalg.norm(s.points - junction, axis=1) < TUBE_BALL * radius) & (q < 0.5 * DOME_LEVELS[0])
    axis = np.linalg.eigh(n[tube].T @ n[tube])[1][:, 0]
    return axis if axis @ nu > 0 else -axis


def _inclination_contour(s: Surface, q: np.ndarray, level: float, near: np.ndarray, rim, nu: np.ndarray):
    """Return (segment midpoints, segment lengths) of the curve q = level (linear along the edges) that borders
    the region q > level around the tip opening `rim`, or None when it leaves `near` or does not go round the
    axis ν (seen from its own centroid: the tip opening may lie on the side of a short end)."""
    up = near & (q > level)
    e = unique_edges(s.triangles[up[s.triangles].sum(axis=1) >= 2])[0]
    e = e[up[e].all(axis=1)]
    _, label = connected_components(sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])),
                                                  shape=(s.n_points, s.n_points)), directed=False)
    at_tip = label[rim[up[rim]]]
    if not len(at_tip):
        return None
    dome = up & (label == np.bincount(at_tip).argmax())
    t = s.triangles
    inside = dome[t]
    border = t[inside.any(axis=1) & ~inside.all(axis=1)]
    if not len(border) or not near[border].all():
        return None
    ends = []
    for a, b in ((0, 1), (1, 2), (2, 0)):  # each border triangle crosses the level on two of its edges
        va, vb = border[:, a], border[:, b]
        w = np.clip((q[va] - level) / np.where(q[va] == q[vb], 1.0, q[va] - q[vb]), 0.0, 1.0)
        ends.append((dome[va] != dome[vb], s.points[va] + w[:, None] * (s.points[vb] - s.points[va])))
    crossed = np.stack([c for c, _ in ends], axis=1)
    points = np.stack([p for _, p in ends], axis=1)
    first, second = np.argmax(crossed, axis=1), 2 - np.argmax(crossed[:, ::-1], axis=1)
    rows = np.arange(len(border))
    p, r = points[rows, first], points[rows, second]
    mid, length = 0.5 * (p + r), np.linalg.norm(r - p, axis=1)
    if not length.sum() > 0:
        return None
    frame = plane_frame(nu)
    d = mid - np.average(mid, axis=0, weights=length)
    azimuth = np.arctan2(d @ frame[1], d @ frame[0])
    return (mid, length) if len(np.unique(np.floor(4 * (azimuth / np.pi + 1)))) >= 8 else None


def section_radius(s: Surface, triangles: np.ndarray, origin: np.ndarray, normal: np.ndarray,
                    radius: float) -> float | None:
    """Return the area-equivalent radius √(A/π) of the loop in which the plane (origin, normal) cuts `triangles`
    (of s) whose area centroid lies nearest `origin`, within `radius` of it; None when none does. The segments
    are chained into loops through the edges they cross; A = ½ Σ ((p0 − o) × (p1 − o))·N over a loop's segments,
    each run the way the wall's normal turns round N."""
    d = (s.points - origin) @ normal
    below = d < 0
    t = triangles[below[triangles].any(axis=1) & ~below[triangles].all(axis=1)]
    if not len(t):
        return None
    a, b = t, np.roll(t, -1, axis=1)
    crossed = below[a] != below[b]
    rows = np.arange(len(t))
    two = [np.argmax(crossed, axis=1), 2 - np.argmax(crossed[:, ::-1], axis=1)]  # the two edges each crosses
    ea = np.stack([a[rows, k] for k in two], axis=1)
    eb = np.stack([b[rows, k] for k in two], axis=1)
    w = d[ea] / (d[ea] - d[eb])
    p = s.points[ea] + w[..., None] * (s.points[eb] - s.points[ea])
    wall = np.cross(s.points[t[:, 1]] - s.points[t[:, 0]], s.points[t[:, 2]] - s.points[t[:, 0]])
    flip = np.einsum("ij,ij->i", p[:, 1] - p[:, 0], np.cross(normal, wall)) < 0
    p[flip] = p[flip][:, ::-1]
    keys, node = np.unique(np.sort(np.stack([ea, eb], axis=-1), axis=-1).reshape(-1, 2), axis=0, return_inverse=True)
    node = node.reshape(-1, 2)
    n_loops, loop = connected_components(sp.coo_matrix((np.ones(len(t)), (node[:, 0], node[:, 1])),
                                                       shape=(len(keys), len(keys))), directed=False)
    degree = np.bincount(node.ravel(), minlength=len(keys))
    closed = np.bincount(loop, degree != 2, minlength=n_loops) == 0  # open chains end at a hole's rim
    seg = loop[node[:, 0]]
    area = np.cross(p[:, 0] - origin, p[:, 1] - origin) @ normal / 2
    total = np.bincount(seg, area, minlength=n_loops)
    moment = np.stack([np.bincount(seg, area * c, minlength=n_loops)
                       for c in ((p[:, 0] + p[:, 1] + origin) / 3).T], axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        off = np.linalg.norm(moment / total[:, None] - origin, axis=1)
    ok = np.flatnonzero(closed & (total > 0) & (off < radius))
    return None if not len(ok) else float(np.sqrt(total[ok[np.argmin(off[ok])]] / np.pi))
