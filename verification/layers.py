"""Boundary layer per wall facet: how many prism layers stand on it, how thick they are, coverage.

From each wall triangle the column of wedges is walked inward: the wedge whose triangle face is the
current face is entered and left through its opposite triangle face, until no further wedge shares
that face (the core). Thickness is the summed distance between successive face centroids.

Where the builder thinned the layer to fit (`vascfem.volume.boundary_layer`), its record in the
stage log says over what share of the wall and how far; `layer_thinning` carries that into the
coverage summary (a mesh read from a file has no log: then the thinning is not known).
"""

from __future__ import annotations

import numpy as np

from vascfem.geometry.topology import triangle_areas

from vascfem.geometry.topology import row_ids
from verification.metric import Metric


def layer_columns(points: np.ndarray, wall: np.ndarray, wedges: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return (number of wedge layers, their total thickness) over each wall triangle (corners)."""
    wall = wall[:, :3]
    w = wedges[:, :6]
    n = len(w)
    faces = np.concatenate([w[:, :3], w[:, 3:6]])
    keys = np.sort(np.concatenate([wall, faces]), axis=1)
    face_id, _ = row_ids(keys)
    wall_face, wedge_face = face_id[: len(wall)], face_id[len(wall):].reshape(2, n)
    owners = -np.ones((face_id.max() + 1, 2), dtype=np.int64)
    wedge_of = np.concatenate([np.arange(n), np.arange(n)])
    order = np.argsort(face_id[len(wall):], kind="stable")
    fid = face_id[len(wall):][order]
    first = np.r_[True, fid[1:] != fid[:-1]]
    owners[fid[first], 0] = wedge_of[order][first]
    owners[fid[~first], 1] = wedge_of[order][~first]
    centroid = points[faces].mean(axis=1)
    face_centroid = np.zeros((len(owners), 3))
    face_centroid[face_id[len(wall):]] = centroid
    face_centroid[wall_face] = points[wall].mean(axis=1)
    current, previous = wall_face.copy(), -np.ones(len(wall), dtype=np.int64)
    count, thickness = np.zeros(len(wall), dtype=np.int64), np.zeros(len(wall))
    active = np.ones(len(wall), dtype=bool)
    for _ in range(n):
        a = np.flatnonzero(active)
        if not len(a):
            break
        o = owners[current[a]]
        nxt = np.where(o[:, 0] != previous[a], o[:, 0], o[:, 1])
        active[a[nxt < 0]] = False
        a, nxt = a[nxt >= 0], nxt[nxt >= 0]
        at_bottom = wedge_face[0, nxt] == current[a]
        opposite = np.where(at_bottom, wedge_face[1, nxt], wedge_face[0, nxt])
        thickness[a] += np.linalg.norm(face_centroid[opposite] - face_centroid[current[a]], axis=1)
        count[a] += 1
        current[a], previous[a] = opposite, nxt
    return count, thickness


def layer_summary(points: np.ndarray, wall: np.ndarray, wedges: np.ndarray | None) -> tuple[dict, list[Metric]]:
    """Return ({coverage, layer-count histogram}, [layers, thickness, thickness / edge]) per wall facet."""
    if wedges is None or not len(wedges):
        return {"coverage": 0.0, "layers": {}, "note": "no wedge cells: no prism boundary layer"}, []
    if not len(wall):
        return {"coverage": 0.0, "layers": {}, "note": "no triangular wall facets (id 1) to stand on"}, []
    count, thickness = layer_columns(points, wall, wedges)
    area = triangle_areas(points, wall[:, :3])
    x = points[wall[:, :3]]
    edge = np.linalg.norm(x - np.roll(x, -1, axis=1), axis=2).mean(axis=1)
    values, counts = np.unique(count, return_counts=True)
    full = count == count.max()
    summary = {"coverage": float(area[count > 0].sum() / area.sum()),
               "full_coverage": float(area[full].sum() / area.sum()),
               "max_layers": int(count.max()),
               "layers": {str(int(v)): int(c) for v, c in zip(values, counts)}}
    centroid = x.mean(axis=1)
    metrics = [
        Metric("layer_count", "prism layers over each wall facet", count, "wall facet", centroid),
        Metric("layer_thickness", "boundary layer thickness over each wall facet", thickness, "wall facet", centroid),
        Metric("layer_thickness_rel", "boundary layer thickness / local edge length", thickness / edge,
               "wall facet", centroid),
    ]
    return summary, metrics


THINNING_KEYS = {"bl_area_share_full": "full_share", "bl_area_share_thinned": "thinned_share",
                 "bl_area_share_none": "none_share", "bl_area_below_half": "below_half_share",
                 "bl_min_factor": "least_factor", "bl_min_factor_at": "least_factor_at",
                 "bl_thinned_regions": "regions", "bl_wall_vertices_moved": "wall_vertices_moved"}
"""Volume-stage counts (the builder's layer report) -> names in the coverage summary."""


def layer_thinning(log) -> dict:
    """Return {"thinning": share of the wall area thinned, below half, below 10 %, least factor of the
    requested thickness and where, the regions below half} from the volume stage of a stage log,
    or {} when the log has no layer report."""
    for record in log or []:
        if record.name == "volume" and "bl_area_share_none" in record.counts:
            return {"thinning": {name: record.counts.get(key) for key, name in THINNING_KEYS.items()}}
    return {}
