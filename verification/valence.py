"""Valence statistics of a triangle surface: edges per vertex, 6 ideal inside, 4 on a boundary."""

from __future__ import annotations

import numpy as np

from vascfem.geometry.topology import boundary_edges, vertex_valence

from verification.metric import Metric


def valence_stats(triangles: np.ndarray, n_points: int) -> dict:
    """Return the valence histogram {valence: count}, the share of interior vertices at 6, the
    extremes, and the same for boundary (rim) vertices; vertices not in `triangles` are ignored."""
    valence = vertex_valence(triangles, n_points)
    used = np.zeros(n_points, dtype=bool)
    used[np.asarray(triangles).ravel()] = True
    on_boundary = np.zeros(n_points, dtype=bool)
    on_boundary[boundary_edges(triangles).ravel()] = True
    inner, rim = valence[used & ~on_boundary], valence[used & on_boundary]
    out = {"histogram": _histogram(inner), "share_at_6": float(np.mean(inner == 6)) if len(inner) else None,
           "min": int(inner.min()) if len(inner) else None, "max": int(inner.max()) if len(inner) else None,
           "interior_vertices": int(len(inner)), "boundary_vertices": int(len(rim))}
    if len(rim):
        out["boundary"] = {"histogram": _histogram(rim), "share_at_4": float(np.mean(rim == 4)),
                           "min": int(rim.min()), "max": int(rim.max())}
    return out


def valence_metric(points: np.ndarray, triangles: np.ndarray) -> Metric:
    """Return |valence − 6| of each interior vertex of the surface as a metric (0 ideal)."""
    valence = vertex_valence(triangles, len(points))
    used = np.zeros(len(points), dtype=bool)
    used[np.asarray(triangles).ravel()] = True
    used[boundary_edges(triangles).ravel()] = False
    index = np.flatnonzero(used)
    return Metric("wall_valence", "wall vertex valence (interior vertices; 6 ideal)", valence[index],
                  "wall vertex", points[index], bad="high", index=index)


def _histogram(valence: np.ndarray) -> dict[str, int]:
    """Return {valence: count} with string keys (JSON objects), ascending."""
    values, counts = np.unique(valence, return_counts=True)
    return {str(int(v)): int(c) for v, c in zip(values, counts)}
