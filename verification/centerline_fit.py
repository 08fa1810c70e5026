"""How closely a centerline follows a reference one (e.g. VMTK's): distances and radius medians."""

import numpy as np


def distance_to_polyline(x: np.ndarray, polyline: np.ndarray) -> np.ndarray:
    """Return the exact distance from each point x (n, 3) to the polyline (s + 1, 3): min over segments."""
    a, d = polyline[:-1], np.diff(polyline, axis=0)
    t = np.clip(np.einsum("nsj,sj->ns", x[:, None] - a, d) / np.maximum((d * d).sum(1), 1e-300), 0, 1)
    return np.linalg.norm(x[:, None] - (a + t[..., None] * d), axis=2).min(axis=1)


def arc_median(points: np.ndarray, values: np.ndarray) -> float:
    """Return the median of `values` along the polyline `points` by arc length (not by sample)."""
    s = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    return float(np.median(np.interp(np.linspace(0, s[-1], 4001), s, values)))
