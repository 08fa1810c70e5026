"""Noisy surfaces for the smoothing and repair tests: vertices moved by a fixed fraction of their edge length."""

import numpy as np

from vascfem.geometry.topology import boundary_edges, unique_edges
from vascfem.model import Surface


def local_edge(surface: Surface) -> np.ndarray:
    """Return the mean length of the edges at each vertex."""
    edges, _ = unique_edges(surface.triangles)
    length = np.linalg.norm(surface.points[edges[:, 0]] - surface.points[edges[:, 1]], axis=1)
    total = np.bincount(edges.ravel(), np.repeat(length, 2), minlength=surface.n_points)
    return total / np.maximum(np.bincount(edges.ravel(), minlength=surface.n_points), 1)


def noisy(surface: Surface, fraction: float, seed: int = 0, rims: bool = False) -> Surface:
    """Return the surface with each vertex moved by `fraction` × its local edge length in a random
    direction (fixed seed); open-end rims stay unless `rims`."""
    rng = np.random.default_rng(seed)
    direction = rng.normal(size=(surface.n_points, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    move = fraction * local_edge(surface)[:, None] * direction
    if not rims:
        move[boundary_edges(surface.triangles).ravel()] = 0.0
    return Surface(surface.points + move, surface.triangles, surface.ids)
