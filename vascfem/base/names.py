"""Names of cell-region and boundary ids as every writer spells them."""

from __future__ import annotations

import numpy as np

from vascfem.model import WALL_ID, VolumeMesh


def default_facet_name(facet_id: int) -> str:
    """Return the name of a boundary id by the cap-id convention: 1 wall, 2 inlet, k >= 3 outlet_<k-2>."""
    return {WALL_ID: "wall", 2: "inlet"}.get(facet_id, f"outlet_{facet_id - 2}" if facet_id > 2 else f"boundary_{facet_id}")


def facet_names(mesh: VolumeMesh) -> dict[int, str]:
    """Return boundary id -> name for every facet id used: mesh.facet_names, else the default."""
    used = np.unique(np.concatenate([b.tags for b in mesh.facets])) if mesh.facets else []
    return {int(i): mesh.facet_names.get(int(i), default_facet_name(int(i))) for i in used}


def cell_names(mesh: VolumeMesh) -> dict[int, str]:
    """Return region id -> name for every cell region id used (core, boundary_layer; else region_<id>)."""
    used = np.unique(np.concatenate([b.tags for b in mesh.cells]))
    return {int(i): mesh.cell_names.get(int(i), f"region_{int(i)}") for i in used}
