"""Flat caps that close the open ends of a vessel surface.

Each opening is closed by a planar disc in the rim's Newell plane (through the opening's centre,
normal to its outward normal). The rim vertices of the working surface are moved onto that plane
(T0 is never touched: the capped surface is a new one); a warning gives the amount when it exceeds
`PLANAR_WARN` of the radius. The disc is meshed by gmsh (geo kernel, Frontal-Delaunay) in the
plane's 2-D frame: every rim segment is one mesh edge (a transfinite line of 2 nodes), so the cap
shares exactly the rim vertices with the wall; the mesh size grows from each rim edge's length
inward (`SIZE_GROWTH`), so its triangles are near-equilateral rather than a fan of slivers. Rims
whose consecutive edges differ in length by large factors (raw marching-cubes cuts) still give
some poor triangles next to the shortest edges.
Cap triangles get the opening's cap id and face out of the vessel (+normal).
"""

from __future__ import annotations

import warnings
from typing import Callable

import numpy as np
from scipy.spatial import cKDTree

from vascfem.errors import BadInputError, MeshingError, VascfemError
from vascfem.base.gmsh_session import gmsh_model
from vascfem.model import WALL_ID, Opening, Surface
from vascfem.geometry.topology import triangle_normals

PLANAR_WARN = 0.01
"""Rim points farther than this × radius from the cap plane are moved with a warning."""

SIZE_GROWTH = 0.5
"""Cap mesh size h(x) = min(mean rim edge, min_i (l_i + SIZE_GROWTH·|x − m_i|)) over rim edges i
of length l_i and midpoint m_i: equilateral triangles on every rim edge, graded inward."""


def wall_points(capped: Surface) -> np.ndarray:
    """Return the ids of the points of the wall triangles (id WALL_ID) in ascending order: np.unique of their
    corners, by a mask (no sort of the 3m corners: 4 ms where np.unique took 116 on the subdivided T0 of R_el 0.1)."""
    on_wall = np.zeros(capped.n_points, dtype=bool)
    on_wall[capped.triangles[capped.ids == WALL_ID]] = True
    return np.flatnonzero(on_wall)


def plane_frame(normal: np.ndarray) -> np.ndarray:
    """Return the rows (e1, e2, n): an orthonormal right-handed frame with e1, e2 spanning the plane ⟂ n."""
    n = normal / np.linalg.norm(normal)
    helper = np.eye(3)[np.argmin(np.abs(n))]
    e1 = np.cross(helper, n)
    e1 /= np.linalg.norm(e1)
    return np.stack([e1, np.cross(n, e1), n])


def polygon_crossings(uv: np.ndarray) -> np.ndarray:
    """Return the (k, 2) index pairs of non-neighbouring edges (i, i+1), (j, j+1) of a closed 2-D polygon
    that cross (strict orientation signs: touching does not count)."""
    a, b = uv, np.roll(uv, -1, axis=0)
    n = len(uv)
    i, j = np.triu_indices(n, k=2)
    keep = (j - i) % n != n - 1  # the last and the first edge are neighbours
    i, j = i[keep], j[keep]

    def side(p, q, r):
        return np.sign((q[:, 0] - p[:, 0]) * (r[:, 1] - p[:, 1]) - (q[:, 1] - p[:, 1]) * (r[:, 0] - p[:, 0]))

    cross = (side(a[i], b[i], a[j]) * side(a[i], b[i], b[j]) < 0) & (side(a[j], b[j], a[i]) * side(a[j], b[j], b[i]) < 0)
    return np.stack([i[cross], j[cross]], axis=1)


def mesh_disc(uv: np.ndarray, label: str = "a cap") -> tuple[np.ndarray, np.ndarray]:
    """Return (interior points (k, 2), triangles (m, 3)) of a 2-D polygon meshed by gmsh.

    Triangle indices < len(uv) are the polygon's own vertices (each polygon edge is one mesh
    edge), larger ones point to the interior points; triangles are counter-clockwise. `label`
    names the cap in error messages.
    """
    n = len(uv)
    crossing = polygon_crossings(uv)
    if len(crossing):  # gmsh can loop forever on such a polygon
        i, j = crossing[0]
        raise BadInputError(f"the rim of {label} crosses itself in its cap plane ({len(crossing)} crossing "
                            f"rim segment pair(s), first between rim points {i} and {j}); the vessel end is "
                            "notched or ragged: cut it with a plane before meshing")
    edge = np.linalg.norm(np.roll(uv, -1, axis=0) - uv, axis=1)
    middle = 0.5 * (uv + np.roll(uv, -1, axis=0))
    largest = float(edge.mean())

    def size(dim, tag, x, y, z, lc):
        return float(min(largest, np.min(edge + SIZE_GROWTH * np.hypot(middle[:, 0] - x, middle[:, 1] - y))))

    with gmsh_model("vascfem_cap") as gmsh:
        geo = gmsh.model.geo
        pts = [geo.addPoint(u, v, 0.0) for u, v in uv.tolist()]
        lines = [geo.addLine(pts[i], pts[(i + 1) % n]) for i in range(n)]
        surface = geo.addPlaneSurface([geo.addCurveLoop(lines)])
        geo.synchronize()
        for line in lines:
            gmsh.model.mesh.setTransfiniteCurve(line, 2)
        gmsh.option.setNumber("Mesh.Algorithm", 6)
        gmsh.option.setNumber("Mesh.Smoothing", 5)
        gmsh.option.setNumber("Mesh.MeshSizeExtendFromBoundary", 0)
        gmsh.option.setNumber("Mesh.MeshSizeFromPoints", 0)
        gmsh.option.setNumber("Mesh.MeshSizeFromCurvature", 0)
        gmsh.model.mesh.setSizeCallback(size)
        try:
            gmsh.model.mesh.generate(2)
        except VascfemError:  # the --timeout
            raise
        except Exception as err:  # gmsh raises a bare Exception with its log message
            raise MeshingError(f"gmsh could not mesh {label} ({err}); the rim may self-intersect "
                               "in its plane: check the opening with `vascfem info`") from None
        tags, coords, _ = gmsh.model.mesh.getNodes()
        _, elem_nodes = gmsh.model.mesh.getElementsByType(2, surface)
    xy = coords.reshape(-1, 3)[:, :2]
    dist, nearest = cKDTree(uv).query(xy)
    on_rim = dist <= 1e-9 * max(edge.max(), 1e-300)
    if np.count_nonzero(on_rim) != n or len(np.unique(nearest[on_rim])) != n:
        raise MeshingError(f"gmsh changed the rim of {label} ({np.count_nonzero(on_rim)} of {n} rim "
                           "nodes kept); the rim polygon may touch itself")
    local = np.where(on_rim, nearest, n + np.cumsum(~on_rim) - 1)
    index = np.zeros(int(tags.max()) + 1, dtype=np.int64)
    index[tags.astype(np.int64)] = local
    triangles = index[elem_nodes.astype(np.int64)].reshape(-1, 3)
    p = np.concatenate([uv, xy[~on_rim]])[triangles]
    d1, d2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    ccw = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0] > 0
    triangles[~ccw] = triangles[~ccw][:, ::-1]
    return xy[~on_rim], triangles


def cap_openings(surface: Surface, openings: list[Opening],
                 warn: Callable[[str], None] | None = None) -> Surface:
    """Return the closed surface: `surface` (all its triangles id 1) plus one flat cap per opening (id opening.cap_id).

    Rim vertices move onto their cap plane {x : (x − c)·n = 0}; moves beyond PLANAR_WARN × radius
    are reported through `warn` (default: warnings.warn). `surface` itself is not modified. Point
    data of cap interior points is the mean over the cap's rim.
    """
    warn = warn or (lambda message: warnings.warn(message, stacklevel=3))
    if any(o.cap_id < 2 for o in openings):
        raise BadInputError("cap_openings needs cap ids ≥ 2 on every opening: call assign_caps first")
    points = surface.points.copy()
    frames = [plane_frame(o.normal) for o in openings]
    for k, (o, frame) in enumerate(zip(openings, frames)):
        offset = (points[o.rim] - o.center) @ frame[2]
        moved = float(np.abs(offset).max())
        if moved > PLANAR_WARN * o.radius:
            warn(f"{_label(k, o)}: the rim is not planar; its points were moved by up to {moved:.4g} mm "
                 f"({100 * moved / o.radius:.1f}% of the radius) onto the cap plane")
        points[o.rim] -= offset[:, None] * frame[2]
    _check_wall_not_flipped(surface.points, points, surface.triangles)
    new_points, new_triangles = [points], [surface.triangles]
    new_ids = [np.full(surface.n_triangles, WALL_ID, dtype=np.int32)]
    n_total = len(points)
    for k, (o, frame) in enumerate(zip(openings, frames)):
        interior_uv, local = mesh_disc((points[o.rim] - o.center) @ frame[:2].T, label=_label(k, o))
        global_id = np.concatenate([o.rim, n_total + np.arange(len(interior_uv))])
        new_points.append(o.center + interior_uv @ frame[:2])
        new_triangles.append(global_id[local])
        new_ids.append(np.full(len(local), o.cap_id, dtype=np.int32))
        n_total += len(interior_uv)
    points_all = np.concatenate(new_points)
    counts = [len(p) for p in new_points[1:]]
    point_data = {name: np.concatenate([values] + [np.repeat(values[o.rim].mean(axis=0, keepdims=True), c, axis=0)
                                                   for o, c in zip(openings, counts)])
                  for name, values in surface.point_data.items()}
    return Surface(points_all, np.concatenate(new_triangles), np.concatenate(new_ids), point_data)


def _label(k: int, o: Opening) -> str:
    """Return how messages name opening k: its index, cap id and centre."""
    return f"opening {k} (cap id {o.cap_id}, centre {np.round(o.center, 3).tolist()})"


def flattening_flips(surface: Surface, openings: list[Opening]) -> np.ndarray:
    """Return the mask of the triangles of `surface` that moving every rim onto its cap plane turns over (only
    the triangles at a rim move: the others are measured no more)."""
    points = surface.points.copy()
    moved = np.zeros(surface.n_points, dtype=bool)
    for o in openings:
        points[o.rim] -= np.outer((points[o.rim] - o.center) @ o.normal, o.normal)
        moved[o.rim] = True
    near = np.flatnonzero(moved[surface.triangles].any(axis=1))
    flips = np.zeros(surface.n_triangles, dtype=bool)
    flips[near] = _flipped(surface.points, points, surface.triangles[near])
    return flips


def _flipped(before: np.ndarray, after: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Return the mask of triangles whose normal turns by more than 90° from `before` to `after`."""
    return np.einsum("ij,ij->i", triangle_normals(before, triangles), triangle_normals(after, triangles)) < 0


def _check_wall_not_flipped(before: np.ndarray, after: np.ndarray, triangles: np.ndarray) -> None:
    """Raise BadInputError when moving the rims onto their planes turned a wall triangle over."""
    flipped = _flipped(before, after, triangles)
    if flipped.any():
        t = int(np.flatnonzero(flipped)[0])
        raise BadInputError(
            f"flattening the open ends onto their cap planes turns {int(flipped.sum())} wall triangle(s) "
            f"over (first: triangle {t} at {np.round(before[triangles[t]].mean(axis=0), 3).tolist()}); "
            "the vessel ends are not cut planar: cut them with a plane before meshing")


def fan_capped(surface: Surface, openings: list[Opening]) -> Surface:
    """Return the surface closed by one fan per opening from its centre (fan ids = cap ids): a provisional
    closed surface for the centerlines of ends that cannot be capped flat."""
    points, tris, ids = [surface.points], [surface.triangles], [surface.ids]
    n = surface.n_points
    for k, o in enumerate(openings):
        points.append(o.center[None])
        tris.append(np.stack([np.roll(o.rim, -1), o.rim, np.full(len(o.rim), n + k)], axis=1))
        ids.append(np.full(len(o.rim), o.cap_id))
    return Surface(np.vstack(points), np.vstack(tris), np.concatenate(ids))
