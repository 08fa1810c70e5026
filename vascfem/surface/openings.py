"""The open ends of a vessel surface: their rims, centres, outward normals, radii, and cap ids.

An opening is one boundary loop of the (outward-oriented) open wall. Its geometry is that of the
flat disc the rim spans: with the rim points p_i in wall winding order and c0 their mean,
the vector area is a = ½ Σ (p_i − c0) × (p_{i+1} − c0); the disc area is |a|, the outward normal is
−a/|a| (the wall's boundary runs clockwise seen from outside), and the centre is c0, the mean of the
rim points (as VMTK's profile barycentres, which seed its centerlines; the polygon's area centroid
differs by up to 0.2 radius on unevenly sampled real rims). The radius is the mean distance of the
rim points to the centre.

Order (stable, documented): by decreasing disc area; ties (areas equal to 1e-9 relative) by the
centre's x, then y, then z (coordinates equal to 1e-9 of the surface's extent count as ties). Cap ids follow `assign_caps`: the inlet gets 2 (the largest opening
unless the caller names one), the outlets 3, 4, ... in list order.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from vascfem.errors import BadInputError
from vascfem.model import Opening, Surface
from vascfem.surface.manifold import boundary_half_edges, loops as boundary_loops
from vascfem.options import Param, ParamGroup

PARAMS = ParamGroup("load", "Openings", (
    Param("inlet", int, None, "index of the opening that is the inlet, as `vascfem info` lists them",
          low=0, none="the largest opening", metavar="K"),
))


def rim_geometry(points: np.ndarray, rim: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Return (centre, outward unit normal, mean radius, disc area) of a rim in wall winding order.

    centre c0 = mean p_i, a = ½ Σ (p_i − c0) × (p_{i+1} − c0), n = −a/|a|, radius = mean |p_i − c0|.
    """
    p = points[rim]
    center = p.mean(axis=0)
    vector_area = 0.5 * np.cross(p - center, np.roll(p, -1, axis=0) - center).sum(axis=0)
    area = float(np.linalg.norm(vector_area))
    if area == 0.0:
        raise BadInputError(f"an opening with rim vertices {rim[:5].tolist()}... spans no area "
                            "(its rim is degenerate); check the surface with `vascfem info`")
    normal = -vector_area / area
    radius = float(np.linalg.norm(p - center, axis=1).mean())
    return center, normal, radius, area


def find_openings(surface: Surface) -> list[Opening]:
    """Return the openings (boundary loops) of an outward-oriented open surface, in the documented order.

    Each has its rim (vertex ids in wall winding order), centre (mean of the rim points), outward unit normal,
    mean radius and disc area; cap_id 0 and role "outlet" until `assign_caps`. A closed surface has none;
    a boundary vertex shared by two loops is refused (BadInputError).
    """
    loops = boundary_loops(surface.triangles)
    half = boundary_half_edges(surface.triangles)
    if sum(len(l) for l in loops) != len(half):
        start, count = np.unique(half[:, 0], return_counts=True)
        v = int(start[np.argmax(count)])
        raise BadInputError(f"the open boundary is not a set of simple loops: two open ends touch at "
                            f"vertex {v} {np.round(surface.points[v], 4).tolist()}; repair the surface "
                            "(`vascfem info` lists its defects)")
    openings = []
    for rim in loops:
        center, normal, radius, area = rim_geometry(surface.points, rim)
        openings.append(Opening(rim=rim, center=center, normal=normal, radius=radius, area=area))
    return [openings[i] for i in loop_order(surface.points, loops)]


def loop_order(points: np.ndarray, loops: list[np.ndarray]) -> np.ndarray:
    """Return the indices that put boundary loops in the documented order (module docstring): by
    decreasing disc area |½ Σ (p_i − c0) × (p_{i+1} − c0)|, ties by the centre's x, then y, then z."""
    if not loops:
        return np.zeros(0, dtype=np.int64)
    centers = np.array([points[rim].mean(axis=0) for rim in loops])
    areas = np.array([np.linalg.norm(np.cross(points[rim] - c, np.roll(points[rim], -1, axis=0) - c).sum(axis=0))
                      for rim, c in zip(loops, centers)])
    area_key = np.round(areas / max(areas.max(), 1e-300), 9)
    centre_key = np.round(centers / max(np.ptp(points, axis=0).max(), 1e-300), 9)
    return np.lexsort((centre_key[:, 2], centre_key[:, 1], centre_key[:, 0], -area_key))


def assign_caps(openings: list[Opening], inlet: int | None = None) -> list[Opening]:
    """Return copies of `openings` (same order) with cap ids and roles: the inlet 2, the outlets 3, 4, ...

    The inlet is `openings[inlet]` when given, else the opening of largest area.
    """
    if not openings:
        return []
    if inlet is None:
        inlet = int(np.argmax([o.area for o in openings]))
    elif not (isinstance(inlet, (int, np.integer)) and 0 <= inlet < len(openings)):
        raise BadInputError(f"--inlet {inlet} names no opening: the surface has {len(openings)} "
                            f"openings, numbered 0 to {len(openings) - 1} (see `vascfem info`)")
    out, next_id = [], 3
    for k, o in enumerate(openings):
        if k == inlet:
            out.append(replace(o, cap_id=2, role="inlet"))
        else:
            out.append(replace(o, cap_id=next_id, role="outlet"))
            next_id += 1
    return out


def carry_caps(openings: list[Opening], centers, old: list[Opening]) -> list[Opening]:
    """Return, per opening of `old` (in its order), the opening of `openings` whose centre is nearest
    to centers[k], with old[k]'s cap id and role: the caps keep their ids and names when the ends move."""
    if len(openings) != len(old):
        raise BadInputError(f"the surface has {len(openings)} openings where {len(old)} were expected")
    now = np.array([o.center for o in openings])
    nearest = [int(np.argmin(np.linalg.norm(now - c, axis=1))) for c in centers]
    if len(set(nearest)) != len(old):
        raise BadInputError("two moved ends are nearest to the same opening; the openings cannot be matched")
    return [replace(openings[j], cap_id=o.cap_id, role=o.role) for j, o in zip(nearest, old)]
