import numpy as np

from vascfem.model import MeshModel, Surface
from vascfem.geometry.topology import boundary_loops, signed_volume, frobenius_aspect_ratio, unique_edges


def tetrahedron():
    pts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
    tris = np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]])
    return Surface(pts, tris)


def test_closed_tetrahedron_has_no_boundary_and_positive_volume():
    s = tetrahedron()
    assert boundary_loops(s.triangles) == []
    assert np.isclose(signed_volume(s.points, s.triangles), 1 / 6)
    assert len(unique_edges(s.triangles)[0]) == 6


def test_open_surface_boundary_loop_follows_winding():
    s = tetrahedron()
    loops = boundary_loops(s.triangles[1:])
    assert len(loops) == 1 and sorted(loops[0].tolist()) == [0, 1, 2]


def test_equilateral_aspect_ratio_is_one():
    pts = np.array([[0, 0, 0], [1, 0, 0], [0.5, np.sqrt(3) / 2, 0]])
    assert np.isclose(frobenius_aspect_ratio(pts, np.array([[0, 1, 2]]))[0], 1.0)


def test_stage_log_records_name_params_and_counts():
    s = tetrahedron()
    model = MeshModel(reference=s, surface=s.copy())
    with model.stage("noop", alpha=1) as counts:
        counts["triangles"] = s.n_triangles
    rec = model.log[-1]
    assert (rec.name, rec.params, rec.counts["triangles"]) == ("noop", {"alpha": 1}, 4)
    assert rec.seconds >= 0


def test_flood_reaches_what_connected_components_join_and_works_locally():
    """flood (breadth first over `neighbours`) gives the component of the seeds among the allowed points, as
    connected_components over the edges inside them does; neighbours lists each row's columns."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    from vascfem.geometry.topology import flood, neighbours, point_adjacency

    rng = np.random.default_rng(3)
    n = 400
    triangles = rng.integers(0, n, size=(900, 3))
    triangles = triangles[(triangles[:, 0] != triangles[:, 1]) & (triangles[:, 1] != triangles[:, 2])
                          & (triangles[:, 0] != triangles[:, 2])]
    graph = point_adjacency(triangles, n)
    assert (graph != graph.T).nnz == 0
    rows = np.array([5, 17, 5])
    expected = np.concatenate([graph.indices[graph.indptr[r]:graph.indptr[r + 1]] for r in rows])
    np.testing.assert_array_equal(neighbours(graph, rows), expected)
    for _ in range(5):
        allowed = rng.random(n) < 0.6
        seeds = rng.choice(np.flatnonzero(allowed), 3, replace=False)
        inside = sp.diags(allowed.astype(float))
        _, label = connected_components(inside @ graph @ inside, directed=False)
        want = allowed & np.isin(label, label[seeds])
        np.testing.assert_array_equal(flood(graph, seeds, allowed), want)
    assert not flood(graph, np.array([0]), np.zeros(n, dtype=bool)).any()  # a seed not allowed reaches nothing
