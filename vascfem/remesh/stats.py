"""What a remesh made, as records: the quality figures of a surface against its target edge length
(`SurfaceQuality`, `quality`) and the remesher's statistics (`RemeshStats`: those figures, the
iterations run, the distance to T0, where and how much the target was shrunk and what the repair
removed), with the measures they are made from: the area at each point, the largest shrunk places,
the triangles a sizing field asks for.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from scipy.sparse.csgraph import connected_components

from vascfem.geometry.topology import frobenius_aspect_ratio, point_adjacency, triangle_areas, unique_edges
from vascfem.model import Surface
from vascfem.remesh.halfedge import FREE
from vascfem.remesh.mesh import vertex_kinds


@dataclass
class SurfaceQuality:
    """The remesh quality figures of a surface against its target edge length."""

    triangles: int
    points: int
    share_f_le_1_2: float
    """Share of triangles with Frobenius aspect ratio f ≤ 1.2."""
    max_f: float
    valence_histogram: dict[int, int]
    """Interior vertices per valence."""
    share_valence_6: float
    min_valence: int
    max_valence: int
    edge_ratio_median: float
    """Median over triangles of mean edge length / mean target."""
    edge_ratio_p5_p95: list[float]
    share_edge_ratio_0_7_1_3: float

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass
class RemeshStats(SurfaceQuality):
    """What `remesh` made: the quality figures, the iterations run and the distance to T0."""

    seconds: float = 0.0
    iterations: int = 0
    operations: list[dict] | None = None
    """Operation counts of each iteration of the final level."""
    coarse_iterations: int = 0
    coarse_start: bool = False
    """True when the final level started from the subdivided coarse mesh, False when from T0."""
    max_distance_to_reference: float = 0.0
    feature_edges: int = 0
    """Edges of T0 on its feature lines."""
    feature_patches: int = 0
    """Patches the feature lines cut off the entities (0: no feature line)."""
    target_shrunk_area_share: float = 0.0
    """Share of T0's area where the target edge was shrunk below the sizing field (local feature size
    and repair together)."""
    target_shrunk_min_factor: float = 1.0
    """Smallest target / sizing field over T0 (1: nothing shrunk)."""
    feature_size_area_share: float = 0.0
    """Share of T0's area shrunk to the local feature size before remeshing (`vascfem.sizing.feature_size`)."""
    degenerate_repaired: int = 0
    """Triangles with f > `REPAIR_ASPECT_RATIO` in the first result that the repair removed."""
    crossings_repaired: int = 0
    """Crossing triangle pairs in the first result that the repair removed."""
    repair_rounds: int = 0
    shrunk_places: list[dict] | None = None
    """The largest connected places where the target was shrunk: centre (the point shrunk most), area
    share of T0, smallest factor."""
    delaunay_flips: int = 0
    """Edges flipped at the end because their opposite angles summed to more than π (`flip.delaunay_pass`)."""


def quality(surface: Surface, target: np.ndarray, kinds: np.ndarray | None = None,
            aspect_ratio: np.ndarray | None = None) -> SurfaceQuality:
    """Return the remesh quality figures: aspect ratio f (`aspect_ratio` when known), valence of interior
    vertices, edge / target.

    edge / target per triangle: mean edge length over the mean target of its vertices.
    """
    f = frobenius_aspect_ratio(surface.points, surface.triangles) if aspect_ratio is None else aspect_ratio
    edges, _ = unique_edges(surface.triangles)
    valence = np.bincount(edges.ravel(), minlength=surface.n_points)
    if kinds is None:
        kinds = vertex_kinds(surface)
    interior = valence[kinds == FREE]
    p = surface.points.take(surface.triangles, axis=0)  # `take`, and p[:, [1, 2, 0]] for np.roll: the same, faster
    mean_edge = np.linalg.norm(p - p[:, [1, 2, 0]], axis=2).mean(axis=1)
    ratio = mean_edge / np.asarray(target).take(surface.triangles).mean(axis=1)
    hist = np.bincount(interior, minlength=10)
    return SurfaceQuality(
        triangles=int(surface.n_triangles),
        points=int(surface.n_points),
        share_f_le_1_2=float((f <= 1.2).mean()),
        max_f=float(f.max()),
        valence_histogram={int(k): int(v) for k, v in enumerate(hist) if v},
        share_valence_6=float((interior == 6).mean()) if len(interior) else 1.0,
        min_valence=int(interior.min()) if len(interior) else 0,
        max_valence=int(interior.max()) if len(interior) else 0,
        edge_ratio_median=float(np.median(ratio)),
        edge_ratio_p5_p95=[float(np.percentile(ratio, 5)), float(np.percentile(ratio, 95))],
        share_edge_ratio_0_7_1_3=float(((ratio >= 0.7) & (ratio <= 1.3)).mean()),
    )


def point_areas(surface: Surface) -> np.ndarray:
    """Return a third of the area of the triangles at each point (they sum to the surface's area)."""
    return np.bincount(surface.triangles.ravel(), np.repeat(triangle_areas(surface.points, surface.triangles) / 3, 3),
                       minlength=surface.n_points)


SHRUNK_PLACES = 3
"""The warning and the statistics name this many of the largest shrunk places."""


def shrunk_places(surface: Surface, factor: np.ndarray, point_area: np.ndarray) -> list[dict]:
    """Return the `SHRUNK_PLACES` largest connected places of T0 with factor < 1 (by area): the point
    shrunk most (rounded to 4 digits), the place's share of the area, its smallest factor."""
    shrunk = np.flatnonzero(factor < 1)
    if not len(shrunk):
        return []
    adjacency = point_adjacency(surface.triangles, surface.n_points)[shrunk][:, shrunk]
    _, label = connected_components(adjacency, directed=False)
    area = np.bincount(label, point_area[shrunk])
    places = []
    for k in np.argsort(-area, kind="stable")[:SHRUNK_PLACES]:
        members = shrunk[label == k]
        worst = members[np.argmin(factor[members])]
        places.append(dict(centre=np.round(surface.points[worst], 4).tolist(), area_share=float(area[k] / point_area.sum()),
                           min_factor=float(factor[worst])))
    return places


def triangle_estimate(reference: Surface, edge_length: np.ndarray) -> float:
    """Return the number of triangles the field asks for: Σ A_t / (√3/4 · L_t²), L_t the mean at t's corners."""
    lt = edge_length[reference.triangles].mean(axis=1)
    return float((triangle_areas(reference.points, reference.triangles) / (np.sqrt(3) / 4 * lt**2)).sum())
