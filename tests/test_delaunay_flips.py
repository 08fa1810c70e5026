"""The remesher ends with a Delaunay pass (vascfem.remesh.flip.delaunay_pass): no edge inside an entity keeps
opposite angles summing to more than π, so that the core mesher finds every surface triangle in the Delaunay
tetrahedralisation of the surface's points and has no boundary to recover."""

import numpy as np

from vascfem.pipeline import run_pipeline
from vascfem.remesh.flip import DELAUNAY_SLACK


def opposite_angle_sums(surface) -> np.ndarray:
    """Return, per edge with both triangles in one entity, the sum of the two angles opposite it."""
    P, T = surface.points, surface.triangles.astype(np.int64)
    half = np.concatenate([T[:, [0, 1]], T[:, [1, 2]], T[:, [2, 0]]])
    apex = np.concatenate([T[:, 2], T[:, 0], T[:, 1]])
    entity = np.tile(surface.ids, 3)
    key = np.minimum(half[:, 0], half[:, 1]) * len(P) + np.maximum(half[:, 0], half[:, 1])
    order = np.argsort(key, kind="stable")
    assert np.array_equal(key[order][0::2], key[order][1::2])  # closed and manifold: two half-edges per edge
    first, second = order[0::2], order[1::2]
    inside = entity[first] == entity[second]

    def angle(h):
        u, v = P[half[h, 0]] - P[apex[h]], P[half[h, 1]] - P[apex[h]]
        c = (u * v).sum(axis=1) / np.linalg.norm(u, axis=1) / np.linalg.norm(v, axis=1)
        return np.arccos(np.clip(c, -1, 1))

    return (angle(first) + angle(second))[inside]


def missing_from_delaunay(points, triangles) -> int:
    """Return how many triangles are no face of the Delaunay tetrahedralisation of the points (scipy's qhull)."""
    from scipy.spatial import Delaunay

    tets = np.sort(Delaunay(points).simplices, axis=1).astype(np.int64)
    faces = np.concatenate([tets[:, [0, 1, 2]], tets[:, [0, 1, 3]], tets[:, [0, 2, 3]], tets[:, [1, 2, 3]]])
    n = len(points)
    key = lambda f: (f[:, 0] * n + f[:, 1]) * n + f[:, 2]  # noqa: E731
    return int((~np.isin(key(np.sort(triangles, axis=1).astype(np.int64)), key(faces))).sum())


def test_no_edge_is_left_with_opposite_angles_over_pi(data_dir):
    """cerebral_aneurysm's remesh left one such edge before the pass (its pair at f 1.42 and 1.11); after it
    none, the flipped pair relaxed (max f 1.35), and every triangle is in the Delaunay tetrahedralisation."""
    model = run_pipeline(data_dir / "cerebral_aneurysm.stl", until="remesh", scale=1000.0)
    stats = model.remesh_stats
    assert stats.delaunay_flips >= 1
    assert opposite_angle_sums(model.surface).max() <= np.pi + DELAUNAY_SLACK
    assert stats.max_f < 1.42 and stats.share_f_le_1_2 > 0.998
    assert missing_from_delaunay(model.surface.points, model.surface.triangles) == 0


def test_the_layers_inner_surface_needs_no_boundary_recovery_either(data_dir, monkeypatch):
    """What HXT gets with the boundary layer on (the layer's inner surface and the caps' inner parts): every
    triangle a Delaunay face, on cerebral_arteries, which had two non-Delaunay edges before the pass."""
    import vascfem.volume.hxt as hxt

    given = {}
    run_child = hxt.run_child

    def keep(module, mesher, arrays, *args, **kwargs):
        given.update(arrays)
        return run_child(module, mesher, arrays, *args, **kwargs)

    monkeypatch.setattr(hxt, "run_child", keep)
    model = run_pipeline(data_dir / "cerebral_arteries.stl", until="volume", core_mesher="hxt")
    assert model.remesh_stats.delaunay_flips >= 2
    assert missing_from_delaunay(given["points"], given["triangles"]) == 0


def test_without_the_pass_the_edges_are_there(data_dir, monkeypatch):
    """The pass is what removes them: with no sweep, cerebral_aneurysm keeps its non-Delaunay edge."""
    import vascfem.remesh.flip as flip

    monkeypatch.setattr(flip, "DELAUNAY_SWEEPS", 0)
    model = run_pipeline(data_dir / "cerebral_aneurysm.stl", until="remesh", scale=1000.0)
    assert model.remesh_stats.delaunay_flips == 0
    assert opposite_angle_sums(model.surface).max() > np.pi + DELAUNAY_SLACK
