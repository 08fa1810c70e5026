"""Names of cell-region and boundary ids as every writer spells them."""

from __future__ import annotations

import numpy as np

from vascfem.model import WALL_ID, VolumeMesh


def facet_names(mesh: VolumeMesh) -> dict[int, str]:
    """Return boundary id -> name for every facet id used (wall, inlet, outlet_1, ...; else boundary_<id>)."""
    used = np.unique(np.concatenate([b.tags for b in mesh.facets])) if mesh.facets else []
    default = {WALL_ID: "wall"}
    return {int(i): mesh.facet_names.get(int(i), default.get(int(i), f"boundary_{int(i)}")) for i in used}


def cell_names(mesh: VolumeMesh) -> dict[int, str]:
    """Return region id -> name for every cell region id used (core, boundary_layer; else region_<id>)."""
    used = np.unique(np.concatenate([b.tags for b in mesh.cells]))
    return {int(i): mesh.cell_names.get(int(i), f"region_{int(i)}") for i in used}
