"""Probe points for a flow solver: N points per centerline, evenly spaced in arc length, inside the lumen.

Line k of length L gets the points at s_j = L·(j + 1)/(N + 1), j = 0 .. N−1 (the cap centres at
s = 0 and s = L are left out: they lie on the boundary), with the centerline radius there. Points
that `points_inside` does not place inside the capped surface (possible with imported lines) are
dropped and counted.
"""

from __future__ import annotations

import numpy as np

from vascfem.centerlines.compute import Centerlines, points_inside
from vascfem.errors import BadInputError
from vascfem.model import Surface


def probe_points(cl: Centerlines, n: int, capped: Surface) -> dict:
    """Return {"per_line", "points" (m, 3), "line" (m,), "radius" (m,), "dropped"} for n probes per line."""
    if n < 0:
        raise BadInputError(f"probes: {n} points per centerline; give N >= 0")
    points, line_ids, radii = [], [], []
    for k, line in enumerate(cl.lines):
        p, r = cl.points[line], cl.radius[line]
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
        at = s[-1] * (np.arange(n) + 1) / (n + 1)
        points.append(np.stack([np.interp(at, s, p[:, j]) for j in range(3)], axis=1))
        radii.append(np.interp(at, s, r))
        line_ids.append(np.full(n, k))
    points, line_ids, radii = (np.concatenate(a) if a else np.zeros((0,)) for a in (points, line_ids, radii))
    points = points.reshape(-1, 3)
    inside = points_inside(capped, points) if len(points) else np.zeros(0, bool)
    return {"per_line": int(n), "points": points[inside].tolist(), "line": line_ids[inside].astype(int).tolist(),
            "radius": radii[inside].tolist(), "dropped": int((~inside).sum())}
