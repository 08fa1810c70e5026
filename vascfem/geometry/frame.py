"""The local frame of a model: where precision-sensitive libraries (Qhull, TetGen) should work.

Scanner coordinates can put a vessel 1e5 mm from the origin while its features are 0.1 mm: the
predicates of Qhull and TetGen then lose the digits that tell neighbouring points apart (Qhull
stops with a precision error). Those stages subtract `local_origin(points)` first and add it back.
A model near the origin (all five shared models: within 3 sizes) gets the zero vector, so its
results stay bit for bit what they were.
"""

from __future__ import annotations

import numpy as np

FAR_FROM_ORIGIN = 100.0
"""A model whose bounding-box centre is farther from the origin than this × its diagonal is moved."""


def local_origin(points: np.ndarray) -> np.ndarray:
    """Return the point to subtract before precision-sensitive work: the bounding-box centre of a model
    farther from the origin than FAR_FROM_ORIGIN × its diagonal, else zeros."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(points) == 0:
        return np.zeros(3)
    lo, hi = points.min(axis=0), points.max(axis=0)
    centre = 0.5 * (lo + hi)
    if np.linalg.norm(centre) > FAR_FROM_ORIGIN * np.linalg.norm(hi - lo):
        return centre
    return np.zeros(3)
