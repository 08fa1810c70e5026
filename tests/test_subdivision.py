"""Loop subdivision: exact vertex and edge rules, crease rules at rims and caps, ids and topology kept."""

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from test_openings import frustum
from vascfem.surface.capping import cap_openings
from vascfem.errors import BadInputError
from vascfem.model import Surface
from vascfem.surface.openings import assign_caps, find_openings
from vascfem.surface.subdivision import loop_beta, loop_subdivide
from vascfem.geometry.topology import boundary_loops, edge_valence, signed_volume, triangle_normals

PHI = (1 + np.sqrt(5)) / 2


def icosahedron() -> Surface:
    """Return the icosahedron with vertices (0, ±1, ±φ) and cyclic permutations, outward."""
    base = np.array([[0, s1, s2 * PHI] for s1 in (1, -1) for s2 in (1, -1)], dtype=float)
    pts = np.concatenate([base, np.roll(base, 1, axis=1), np.roll(base, 2, axis=1)])
    tri = ConvexHull(pts).simplices
    inward = np.einsum("ij,ij->i", triangle_normals(pts, tri), pts[tri].mean(axis=1)) < 0
    tri[inward] = tri[inward][:, ::-1]
    return Surface(pts, tri)


def capped_frustum(n=16):
    s = frustum(n=n, r0=2.0, r1=1.0, height=3.0)
    caps = assign_caps(find_openings(s))
    return s, caps, cap_openings(s, caps)


def test_beta_known_values():
    assert np.isclose(loop_beta(6), 1 / 16)
    assert np.isclose(loop_beta(3), 3 / 16)
    assert np.isclose(loop_beta(5), (5 / 8 - (3 / 8 + (np.sqrt(5) - 1) / 16) ** 2) / 5)


def test_icosahedron_vertices_and_edge_points_follow_loop_rules():
    s = icosahedron()
    out = loop_subdivide(s, 1)
    rho = np.sqrt(1 + PHI**2)
    beta = (5 / 8 - (3 / 8 + (np.sqrt(5) - 1) / 16) ** 2) / 5
    # a vertex v with five neighbours u, v·u = ρ²/√5:  v' = (1 − 5β) v + β Σ u = v (1 − 5β (1 − 1/√5))
    assert np.allclose(np.linalg.norm(out.points[:12], axis=1), rho * (1 - 5 * beta * (1 - 1 / np.sqrt(5))))
    assert np.allclose(out.points[:12] / np.linalg.norm(out.points[:12], axis=1)[:, None], s.points / rho)
    # edge (0, 1, φ)–(0, −1, φ) with opposite vertices (±φ, 0, 1): 3/8 (a + b) + 1/8 (c + d) = (0, 0, 3φ/4 + 1/4)
    assert np.allclose(np.linalg.norm(out.points[12:], axis=1), 3 * PHI / 4 + 1 / 4)
    assert np.any(np.all(np.isclose(out.points[12:], [0, 0, 3 * PHI / 4 + 1 / 4]), axis=1))
    assert out.n_triangles == 80 and out.n_points == 42


def test_closed_surface_two_levels_topology_and_ids():
    s, caps, capped = capped_frustum()
    out = loop_subdivide(capped, 2)
    assert out.n_triangles == 16 * capped.n_triangles
    _, _, count = edge_valence(out.triangles)
    assert np.all(count == 2)
    assert out.n_points - len(count) + out.n_triangles == 2  # Euler characteristic of a sphere
    assert signed_volume(out.points, out.triangles) > 0
    assert np.array_equal(np.bincount(out.ids), 16 * np.bincount(capped.ids))
    assert np.array_equal(out.ids, np.repeat(capped.ids, 16))
    for o in caps:
        used = np.unique(out.triangles[out.ids == o.cap_id])
        assert np.abs((out.points[used] - o.center) @ o.normal).max() < 1e-12, "caps stay flat"


def test_rim_follows_crease_rule_and_wall_ignores_the_caps():
    n = 16
    s, caps, capped = capped_frustum(n)
    open_out = loop_subdivide(s, 1)
    capped_out = loop_subdivide(capped, 1)
    # crease vertex on the rim: 3/4 v + 1/8 (a + b) → radius r (3/4 + cos(2π/n)/4), still in its plane
    bottom = caps[0].rim
    assert np.allclose(np.linalg.norm(capped_out.points[bottom, :2], axis=1), 2.0 * (3 / 4 + np.cos(2 * np.pi / n) / 4))
    assert np.allclose(capped_out.points[bottom, 2], 0.0)
    # the wall subdivides the same with or without caps: rims are creases, caps never leak into it
    wall = np.unique(capped_out.triangles[capped_out.ids == 1])
    key = lambda p: sorted(map(tuple, np.round(p, 9).tolist()))  # noqa: E731
    assert key(capped_out.points[wall]) == key(open_out.points)
    # crease edge point on an open boundary: the midpoint (a + b) / 2 → radius r cos(π/n)
    loops = boundary_loops(open_out.triangles)
    assert len(loops) == 2
    loop = next(l for l in loops if 0 in l)
    mids = loop[loop >= s.n_points]
    assert len(mids) == n and np.allclose(np.linalg.norm(open_out.points[mids, :2], axis=1), 2.0 * np.cos(np.pi / n))


def test_corner_where_three_ids_meet_stays_put():
    s, caps, capped = capped_frustum(16)
    ids = capped.ids.copy()
    wall = np.flatnonzero(ids == 1)
    centroid = capped.points[capped.triangles[wall]].mean(axis=1)
    ids[wall[centroid[:, 0] > 0]] = 7
    out = loop_subdivide(Surface(capped.points, capped.triangles, ids), 1)
    rim = caps[0].rim
    p = capped.points[rim]
    corners = rim[np.isclose(p[:, 0], 0.0, atol=1e-9)]  # where the id-7 border meets the bottom rim
    assert len(corners) == 2
    assert np.allclose(out.points[corners], capped.points[corners])


def test_point_data_constant_is_kept_and_levels_validated():
    s = icosahedron()
    s.point_data["h"] = np.full(s.n_points, 0.3)
    out = loop_subdivide(s, 2)
    assert np.allclose(out.point_data["h"], 0.3) and len(out.point_data["h"]) == out.n_points
    same = loop_subdivide(s, 0)
    assert np.array_equal(same.points, s.points) and np.array_equal(same.triangles, s.triangles)
    for bad in (-1, 1.5):
        with pytest.raises(BadInputError, match="subdivide"):
            loop_subdivide(s, bad)
