"""Size conformity: how the edges and triangles compare with the target of the sizing field.

Per edge r = l / ((L(a) + L(b)) / 2); per triangle A / A(u) with A(u) = (√3/4)·L̄², L̄ the mean
target at its corners. 1 is on target; VMTK-style remeshing settles at r ≈ 0.83 (REFERENCE.md §1).
"""

from __future__ import annotations

import numpy as np

from vascfem.geometry.topology import triangle_areas, unique_edges

from verification.metric import Metric


def edge_conformity(points: np.ndarray, triangles: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return (unique edges (e, 2), l / mean target at the two ends) of the triangles."""
    edges, _ = unique_edges(triangles)
    length = np.linalg.norm(points[edges[:, 1]] - points[edges[:, 0]], axis=1)
    return edges, length / target[edges].mean(axis=1)


def area_conformity(points: np.ndarray, triangles: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Return A / ((√3/4)·L̄²) per triangle, L̄ the mean corner target edge length."""
    mean_target = target[triangles].mean(axis=1)
    return triangle_areas(points, triangles) / (np.sqrt(3.0) / 4.0 * mean_target**2)


def conformity_metrics(points: np.ndarray, triangles: np.ndarray, target: np.ndarray) -> list[Metric]:
    """Return the edge and triangle conformity metrics of the wall (`target` per point)."""
    target = np.asarray(target, dtype=np.float64)
    edges, ratio = edge_conformity(points, triangles, target)
    area = area_conformity(points, triangles, target)
    return [
        Metric("edge_conformity", "wall edge length / target (1 on target)", ratio, "wall edge",
               points[edges].mean(axis=1), bad="high"),
        Metric("area_conformity", "wall triangle area / target area (√3/4)·L²", area, "wall facet",
               points[triangles].mean(axis=1), bad="high"),
    ]
