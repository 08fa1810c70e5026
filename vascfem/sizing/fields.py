"""The sizing field: a target edge length at every point of the capped surface T0.

Mesh size follows vessel size (the seed's idea): L(u) = R_el · size(u), with the size taken from the
centerlines through the tube function (vascfem.centerlines.tube), so every vessel gets about 2π/R_el edges around
its lumen whatever its diameter. Modes:

- ``radius`` (default): size = R_c, the radius of the minimising centerline sphere. Robust on saccular
  aneurysms: a sac wall far from the centerline still gets the size of the vessel it hangs on.
- ``distance``: size = D_c, the distance to the minimising centerline point, optionally capped at
  `distance_threshold` (an upper bound on D_c). On an aneurysm the sac gets a much larger size.
- ``constant``: L = `edge_length` everywhere.
- ``vampy``: VaMPy's diameter law (REFERENCE.md §9): D = 2·D_c, N = clamp(13/35·D² + 6, 6, 20) elements
  across, L = D/N · `rel` (there `rel` is VaMPy's coarsening factor: use rel=1 to reproduce VaMPy).

R_el = 0.3 (the default) gives 2π/0.3 ≈ 21 edges around a vessel and 2/0.3 ≈ 7 across it (VMTK users' common
edge-length factor with a radius array).

Cap points (on cap triangles only, not on the rim) take the mean of their rim's values: a cap never
gets a size the vessel it closes does not have. Then optional clamping to [min_edge, max_edge] and an
optional gradation limit |∇L| ≤ g: L_i ← min_j (L_j + g·d_ij), d the shortest path along surface
edges, computed exactly by one Dijkstra run from a virtual source joined to every point i at cost L_i/g.
Target area (REFERENCE.md §1): A = √3/4 · L².
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra

from vascfem.errors import BadInputError
from vascfem.geometry.topology import signed_volume, triangle_areas, unique_edges
from vascfem.model import WALL_ID, Opening, Surface
from vascfem.options import Param, ParamGroup
from vascfem.surface.capping import wall_points

MODES = ("radius", "distance", "constant", "vampy")

PARAMS = ParamGroup("sizing", "Sizing field", (
    Param("sizing", str, "radius", "radius (R_c) | distance (D_c) | constant (--edge-length) | vampy", choices=MODES),
    Param("rel", float, 0.3, "R_el: target edge length / vessel size (0.3: about 21 edges around a vessel)",
          low=0, low_open=True, metavar="R"),
    Param("edge_length", float, None, "edge length for --sizing constant (mm)", low=0, low_open=True, metavar="L"),
    Param("min_edge", float, None, "lower bound of the target edge length (mm)", low=0, low_open=True, metavar="L"),
    Param("max_edge", float, None, "upper bound of the target edge length (mm)", low=0, low_open=True, metavar="L"),
    Param("gradation", float, None, "largest growth of the target edge length per unit length along the surface",
          low=0, low_open=True, metavar="G"),
    Param("distance_threshold", float, None, "upper bound of D_c for --sizing distance (mm)", low=0, low_open=True,
          metavar="D"),
))


def target_area(edge_length):
    """Return the target triangle area A = √3/4 · L² for target edge length L."""
    return np.sqrt(3.0) / 4.0 * np.asarray(edge_length, dtype=np.float64) ** 2


CELLS_PER_REGULAR_TET = 1.08
"""Core tetrahedra per regular tetrahedron of edge L (volume L³/(6√2)) that TetGen makes at the default
volume factor (measured on the shared models, benchmarks/README.md: the estimate is within ±7% at the default options, HXT or TetGen core)."""


def estimate_cells(capped: Surface, length: np.ndarray, n_layers: int = 0, tetrahedralize_bl: bool = False) -> int:
    """Return the number of volume cells the sizing field asks for, before any meshing.

    Core: N = c · V · Σ w_i / v(L_i) / Σ w_i with v(L) = L³/(6√2), c = CELLS_PER_REGULAR_TET and wall
    weights w_i = A_i · L_i (the volume behind a wall patch grows with its vessel's size, and so does L);
    plus one prism (three tets when split) per wall triangle, N_w = Σ A_i / target_area(L_i), per sublayer.
    """
    area = triangle_areas(capped.points, capped.triangles)
    edge = np.asarray(length, dtype=np.float64)[capped.triangles].mean(axis=1)
    if not (area.sum() > 0) or not np.all(edge > 0):
        return 0
    weight = area * edge
    density = np.sum(weight * 6 * np.sqrt(2) / edge ** 3) / weight.sum()
    core = CELLS_PER_REGULAR_TET * abs(signed_volume(capped.points, capped.triangles)) * density
    wall = capped.ids == WALL_ID
    layers = n_layers * np.sum(area[wall] / target_area(edge[wall])) * (3 if tetrahedralize_bl else 1)
    return int(min(core + layers, 2 ** 62))


def vampy_edge_length(distance, coarsening: float = 1.0) -> np.ndarray:
    """Return VaMPy's edge length: D = 2·D_c, N = clamp(13/35·D² + 6, 6, 20), L = D/N · coarsening."""
    diameter = 2.0 * np.asarray(distance, dtype=np.float64)
    n = np.clip(13.0 / 35.0 * diameter**2 + 6.0, 6.0, 20.0)
    return diameter / n * coarsening


def edge_length_field(capped: Surface, openings: list[Opening], centerlines,
                      sizing: str = PARAMS["sizing"].default, rel: float = PARAMS["rel"].default,
                      edge_length: float | None = None, min_edge: float | None = None,
                      max_edge: float | None = None, gradation: float | None = None,
                      distance_threshold: float | None = None) -> np.ndarray:
    """Return the target edge length per point of `capped`: R_el·R_c, R_el·min(D_c, threshold), constant, VaMPy's.

    `openings` name the caps; `centerlines` (a Centerlines, or None for constant sizing) must lie inside.
    Parameters: `PARAMS`.
    """
    PARAMS.check(sizing=sizing, rel=rel, edge_length=edge_length, min_edge=min_edge, max_edge=max_edge,
                 gradation=gradation, distance_threshold=distance_threshold)
    check_combination(sizing, edge_length, min_edge, max_edge)
    if sizing != "constant" and centerlines is None:
        raise BadInputError(f"bad option: --sizing {sizing} needs centerlines (computed or --centerlines)")
    wall = wall_points(capped)
    if len(wall) == 0:
        raise BadInputError("the capped surface has no wall triangles (id 1); cannot size it")
    length = np.full(capped.n_points, np.nan)
    if sizing == "constant":
        length[:] = edge_length
    else:
        from vascfem.centerlines.compute import validate_centerlines
        from vascfem.centerlines.tube import tube_function

        validate_centerlines(capped, centerlines)
        tube = tube_function(capped.points[wall], centerlines)
        distance = tube.distance if distance_threshold is None else np.minimum(tube.distance, distance_threshold)
        length[wall] = {
            "radius": lambda: rel * tube.radius,
            "distance": lambda: rel * distance,
            "vampy": lambda: vampy_edge_length(distance, rel),
        }[sizing]()
        _fill_caps(capped, openings, length)
    if min_edge is not None or max_edge is not None:
        length = np.clip(length, min_edge, max_edge)
    _check_field(capped, length, sizing)
    return length if gradation is None else limit_gradation(capped, length, gradation)


def _fill_caps(capped: Surface, openings: list[Opening], length: np.ndarray) -> None:
    """Set the points inside each cap (not on its rim) to the mean of that cap's rim values, in place."""
    on_wall = np.zeros(capped.n_points, dtype=bool)
    on_wall[capped.triangles[capped.ids == WALL_ID].ravel()] = True
    for cap_id in sorted({int(i) for i in np.unique(capped.ids)} - {WALL_ID}):
        cap_points = np.unique(capped.triangles[capped.ids == cap_id])
        rim = cap_points[on_wall[cap_points]]
        if len(rim) == 0:
            name = next((o.name for o in openings if o.cap_id == cap_id), f"cap {cap_id}")
            raise BadInputError(f"{name} (id {cap_id}) shares no point with the wall; the caps must close the "
                                "wall's open ends (cap it with vascfem's capping)")
        length[cap_points[~on_wall[cap_points]]] = length[rim].mean()


def limit_gradation(surface: Surface, length: np.ndarray, gradation: float) -> np.ndarray:
    """Return L'_i = min_j (L_j + g·d_ij), d along surface edges: the largest field ≤ L with |∇L'| ≤ g."""
    return limit_gradation_on_edges(surface.points, unique_edges(surface.triangles)[0], length, gradation)


def limit_gradation_on_edges(points: np.ndarray, edges: np.ndarray, length: np.ndarray, gradation: float) -> np.ndarray:
    """Return L'_i = min_j (L_j + g·d_ij), d the shortest path along `edges` (m, 2) between `points`."""
    n = len(points)
    d = np.linalg.norm(points[edges[:, 0]] - points[edges[:, 1]], axis=1) + 1e-300
    rows = np.concatenate([edges[:, 0], edges[:, 1], np.full(n, n)])
    cols = np.concatenate([edges[:, 1], edges[:, 0], np.arange(n)])
    weight = np.concatenate([d, d, length / gradation])
    graph = sp.csr_matrix((weight, (rows, cols)), shape=(n + 1, n + 1))
    return gradation * dijkstra(graph, directed=True, indices=n)[:n]


def check_combination(sizing: str, edge_length, min_edge, max_edge) -> None:
    """Raise BadInputError when the sizing options do not fit together (each alone is checked by `PARAMS`)."""
    if sizing == "constant" and edge_length is None:
        raise BadInputError("bad option: --sizing constant needs --edge-length L > 0")
    if min_edge is not None and max_edge is not None and min_edge > max_edge:
        raise BadInputError(f"bad option: --min-edge {min_edge} is larger than --max-edge {max_edge}")


def _check_field(surface: Surface, length: np.ndarray, mode: str) -> None:
    """Raise BadInputError when some target edge length is zero, negative or not a number."""
    bad = ~(np.isfinite(length) & (length > 0))
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise BadInputError(
            f"the {mode} sizing field is {length[k]} at surface point {k} {np.round(surface.points[k], 4).tolist()} "
            f"({bad.sum()} such points); the centerline radius or distance is zero there. Check the centerlines, "
            "or set --min-edge")
