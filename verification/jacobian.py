"""The Jacobian suite of the report: per cell type and region, certified det J bounds and the invalid
cells. The engine (Bézier bounds of det J) is `vascfem.highorder.jacobian`, shared with the
quadratic stage."""

from __future__ import annotations

import numpy as np

from vascfem.elements import LINEAR, N_CORNERS
from vascfem.highorder.jacobian import jacobian_bounds
from vascfem.model import VolumeMesh


def jacobian_suite(mesh: VolumeMesh, max_depth: int = 8) -> dict:
    """Return the Jacobian report: per cell type and region, counts, det J bounds, scaled Jacobian
    (lower / upper) min and mean, the invalid cells (lower bound <= 0, indices into the block) with
    the centroids of their corners, and `valid` (no invalid cell anywhere)."""
    blocks, n_invalid = [], 0
    for block in mesh.cells:
        lower, upper = jacobian_bounds(mesh.points, block.data, block.type, max_depth=max_depth)
        scaled = lower / np.where(upper > 0, upper, np.inf)
        for tag in np.unique(block.tags):
            sel = block.tags == tag
            bad = np.flatnonzero(sel & (lower <= 0))
            centroids = mesh.points[block.data[bad, :N_CORNERS[LINEAR.get(block.type, block.type)]]].mean(axis=1)
            blocks.append({
                "cell_type": block.type,
                "region": int(tag),
                "region_name": mesh.cell_names.get(int(tag), str(tag)),
                "cells": int(sel.sum()),
                "min_det_jacobian": float(lower[sel].min()),
                "max_det_jacobian": float(upper[sel].max()),
                "scaled_jacobian_min": float(scaled[sel].min()),
                "scaled_jacobian_mean": float(scaled[sel].mean()),
                "invalid": int(len(bad)),
                "invalid_cells": bad.tolist(),
                "invalid_centroids": centroids.tolist(),
            })
            n_invalid += len(bad)
    return {"valid": n_invalid == 0, "invalid": n_invalid, "blocks": blocks}
