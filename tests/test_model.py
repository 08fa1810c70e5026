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
