"""Cell-block helpers shared by the readers and writers: corner counts, renumbering, merging."""

from __future__ import annotations

import numpy as np

from vascfem.elements import LINEAR, N_CORNERS
from vascfem.model import CellBlock, VolumeMesh


def corner_count(cell_type: str) -> int:
    """Return the number of corner vertices of a (linear or quadratic) cell type."""
    return N_CORNERS[LINEAR.get(cell_type, cell_type)]


def vertices_first(points: np.ndarray, blocks: list[list[CellBlock]]) -> tuple[np.ndarray, list[list[CellBlock]], int]:
    """Return (points, blocks, n_vertices) renumbered so used corner vertices come first, then the
    other used nodes, both in their original order; unused points are dropped."""
    corners = np.zeros(len(points), bool)
    used = np.zeros(len(points), bool)
    for group in blocks:
        for b in group:
            corners[b.data[:, :corner_count(b.type)]] = True
            used[b.data] = True
    order = np.concatenate([np.flatnonzero(corners), np.flatnonzero(used & ~corners)])
    new = np.full(len(points), -1, np.int64)
    new[order] = np.arange(len(order))
    renumbered = [[CellBlock(b.type, new[b.data], b.tags) for b in group] for group in blocks]
    return points[order], renumbered, int(corners.sum())


def merge_by_type(blocks: list[CellBlock]) -> list[CellBlock]:
    """Return one block per cell type (data and tags concatenated in the given order)."""
    by_type: dict[str, list[CellBlock]] = {}
    for b in blocks:
        by_type.setdefault(b.type, []).append(b)
    return [CellBlock(t, np.concatenate([b.data for b in bs]), np.concatenate([b.tags for b in bs]))
            for t, bs in by_type.items()]


def corner_mesh(mesh: VolumeMesh) -> VolumeMesh:
    """Return the linear (P1) mesh of a mesh: points[:n_vertices] and the corner columns of each block."""
    def linear(b: CellBlock) -> CellBlock:
        return CellBlock(LINEAR.get(b.type, b.type), b.data[:, :corner_count(b.type)], b.tags)
    return VolumeMesh(mesh.points[:mesh.n_vertices], [linear(b) for b in mesh.cells], [linear(b) for b in mesh.facets],
                      order=1, facet_names=dict(mesh.facet_names), cell_names=dict(mesh.cell_names))
