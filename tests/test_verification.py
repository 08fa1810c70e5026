"""Each verification metric on elements with known answers."""

import numpy as np
import pytest
from scipy.optimize import minimize
from scipy.spatial import cKDTree

from vascfem.elements import EDGES
from vascfem.model import Surface
from verification.boundary import lattice, lattice_triangles, map_triangles
from verification.conformity import area_conformity, edge_conformity
from verification.deviation import reference_to_wall, wall_to_reference
from verification.layers import layer_columns
from verification.metric import Metric, summarize
from verification.quality import triangle_aspect_ratio
from vascfem.volume.measures import (face_node_table, tet_dihedral_angles, tet_radius_ratio,
                                     wedge_corner_scaled_jacobian, wedge_shape)
from verification.valence import valence_stats
from verification.volume import face_flux

REGULAR_TET = np.array([[1, 1, 1], [-1, 1, -1], [1, -1, -1], [-1, -1, 1]], dtype=float)
CORNER_TET = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=float)
EQUILATERAL = np.array([[0, 0, 0], [1, 0, 0], [0.5, np.sqrt(3) / 2, 0]])


def test_fixtures_are_positive():
    for p in (REGULAR_TET, CORNER_TET):
        assert np.linalg.det(p[1:] - p[0]) > 0


def test_triangle_aspect_ratio():
    right = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0.0]])
    f = triangle_aspect_ratio(np.vstack([EQUILATERAL, right]), np.array([[0, 1, 2], [3, 4, 5]]))
    assert f == pytest.approx([1.0, 2 / np.sqrt(3)])


def test_regular_tet():
    tet = np.array([[0, 1, 2, 3]])
    assert tet_radius_ratio(REGULAR_TET, tet) == pytest.approx([1.0])
    assert tet_dihedral_angles(REGULAR_TET, tet) == pytest.approx(np.full((1, 6), np.degrees(np.arccos(1 / 3))))
    assert tet_radius_ratio(REGULAR_TET, tet[:, [1, 0, 2, 3]]) == pytest.approx([-1.0])


def test_corner_tet():
    """Right-corner tet: ρ = √3 − 1; 90° at the three edges from the origin, arccos(1/√3) at the others."""
    tet = np.array([[0, 1, 2, 3]])
    assert tet_radius_ratio(CORNER_TET, tet) == pytest.approx([np.sqrt(3) - 1])
    angles = tet_dihedral_angles(CORNER_TET, tet)[0]
    from_origin = np.array([0 in e for e in EDGES["tetra"].tolist()])
    assert angles[from_origin] == pytest.approx([90.0] * 3)
    assert angles[~from_origin] == pytest.approx([np.degrees(np.arccos(1 / np.sqrt(3)))] * 3)


def _prism(height: float, shear: float = 0.0) -> np.ndarray:
    return np.vstack([EQUILATERAL, EQUILATERAL + [shear, 0.0, height]])


@pytest.mark.parametrize("height", [0.01, 1.0, 5.0])
def test_right_prism_is_ideal_whatever_its_height(height):
    assert wedge_corner_scaled_jacobian(_prism(height), np.array([np.arange(6)])) == pytest.approx(np.ones((1, 6)))
    assert wedge_shape(_prism(height), np.array([np.arange(6)])) == pytest.approx([1.0])


@pytest.mark.parametrize("height,shear", [(1.0, 0.3), (0.2, 0.5), (2.0, -1.0)])
def test_sheared_prism(height, shear):
    """A prism whose top is shifted by s over height h has q = h / √(h² + s²) at every corner."""
    q = wedge_shape(_prism(height, shear), np.array([np.arange(6)]))
    assert q == pytest.approx([height / np.hypot(height, shear)])


def test_mirrored_prism_is_negative():
    assert wedge_shape(_prism(1.0), np.array([[0, 2, 1, 3, 5, 4]])) == pytest.approx([-1.0])


def test_right_isosceles_prism():
    """A right prism over a right isosceles triangle: its 45° corners give sin 45° / sin 60°, below
    the triangle's 1/f = √3/2."""
    tri = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0.0]])
    q = wedge_shape(np.vstack([tri, tri + [0, 0, 1]]), np.array([np.arange(6)]))
    assert q == pytest.approx([np.sqrt(2 / 3)])


def _torus_grid(n: int, m: int) -> np.ndarray:
    """Periodic n × m grid, each quad split along the same diagonal: every vertex has valence 6."""
    i, j = np.meshgrid(np.arange(n), np.arange(m), indexing="ij")
    v = lambda a, b: (a % n) * m + (b % m)  # noqa: E731
    return np.concatenate([np.stack([v(i, j), v(i + 1, j), v(i + 1, j + 1)], -1).reshape(-1, 3),
                           np.stack([v(i, j), v(i + 1, j + 1), v(i, j + 1)], -1).reshape(-1, 3)])


def test_valence_histograms():
    octahedron = np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]])
    assert valence_stats(octahedron, 6)["histogram"] == {"4": 6}
    assert valence_stats(octahedron, 6)["share_at_6"] == 0.0
    torus = valence_stats(_torus_grid(5, 7), 35)
    assert torus["histogram"] == {"6": 35} and torus["share_at_6"] == 1.0 and torus["boundary_vertices"] == 0
    fan = valence_stats(np.array([[0, k, k % 6 + 1] for k in range(1, 7)]), 7)
    assert fan["histogram"] == {"6": 1}
    assert fan["boundary"]["histogram"] == {"3": 6}


def test_valence_metric_histogram_has_unit_bins():
    s = summarize(Metric("v", "valence", np.array([5, 6, 6, 6, 7, 7]), "vertex", np.zeros((6, 3)), bad="high"))
    assert s["histogram"]["edges"] == [4.5, 5.5, 6.5, 7.5] and s["histogram"]["counts"] == [1, 3, 2]
    assert [w["value"] for w in s["worst"][:2]] == [7, 7]


def test_conformity():
    points = 2 * EQUILATERAL
    tri = np.array([[0, 1, 2]])
    _, ratio = edge_conformity(points, tri, np.full(3, 2.0))
    assert ratio == pytest.approx([1, 1, 1])
    _, ratio = edge_conformity(points, tri, np.array([1.0, 1.0, 3.0]))
    assert sorted(ratio) == pytest.approx([1.0, 1.0, 2.0])
    assert area_conformity(points, tri, np.full(3, 1.0)) == pytest.approx([4.0])


def test_lattice_subdivision():
    bary = lattice(4)
    assert len(bary) == 15 and np.allclose(bary.sum(1), 1)
    sub = lattice_triangles(4)
    assert len(sub) == 16
    u, v = bary[sub[:, 1], 1:] - bary[sub[:, 0], 1:], bary[sub[:, 2], 1:] - bary[sub[:, 0], 1:]
    area = u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]
    assert np.allclose(area, 1 / 16)


def test_tet10_faces_are_outward_and_close():
    """The boundary faces of one curved tet10 are outward; their flux is its volume."""
    mid = np.array([(REGULAR_TET[i] + REGULAR_TET[j]) / 2 for i, j in EDGES["tetra"]])
    x = np.vstack([REGULAR_TET, mid])
    x[:, 0] += 0.1 * x[:, 0] ** 2
    table = face_node_table("tetra10")
    assert [t for t, _ in table] == ["triangle6"] * 4
    assert table[0][1].tolist() == [1, 2, 3, 5, 8, 9]
    total = sum(face_flux(x, local[None], t)[0] for t, local in table)
    assert total == pytest.approx(8 / 3)
    table = face_node_table("wedge18")
    assert sorted(t for t, _ in table) == ["quad9"] * 3 + ["triangle6"] * 2


def _plane(size=4.0, n=8, z=0.0) -> Surface:
    g = np.linspace(-size, size, n + 1)
    x, y = np.meshgrid(g, g, indexing="ij")
    points = np.stack([x.ravel(), y.ravel(), np.full(x.size, z)], 1)
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    a = (i * (n + 1) + j).ravel()
    return Surface(points, np.concatenate([np.stack([a, a + n + 1, a + n + 2], 1), np.stack([a, a + n + 2, a + 1], 1)]))


def test_deviation_samples_curved_facet_interior():
    """A tri6 with every node on the cylinder r = 1 leaves it between the nodes; the sampled
    deviation equals the exact distance |r − 1| at the lattice samples, while the nodes show 0."""
    theta = np.linspace(0, 2 * np.pi, 721)[:-1]
    z = np.linspace(-1, 2, 31)
    t, zz = np.meshgrid(theta, z, indexing="ij")
    cyl_points = np.stack([np.cos(t).ravel(), np.sin(t).ravel(), zz.ravel()], 1)
    i, j = np.meshgrid(np.arange(720), np.arange(30), indexing="ij")
    a, b = (i * 31 + j).ravel(), (((i + 1) % 720) * 31 + j).ravel()
    cylinder = Surface(cyl_points, np.concatenate([np.stack([a, b, b + 1], 1), np.stack([a, b + 1, a + 1], 1)]))
    angle = lambda s: [np.cos(s), np.sin(s)]  # noqa: E731
    nodes = np.array([angle(0.0) + [0.0], angle(1.2) + [0.0], angle(0.0) + [1.0],
                      angle(0.6) + [0.0], angle(0.6) + [0.5], angle(0.0) + [0.5]])
    samples = map_triangles(nodes, np.array([np.arange(6)]), lattice(4))[0]
    exact = np.abs(np.hypot(samples[:, 0], samples[:, 1]) - 1).max()
    assert exact > 1e-3
    measured = wall_to_reference(nodes, np.array([np.arange(6)]), cylinder)
    assert measured == pytest.approx([exact], abs=2e-5)
    at_nodes = np.abs(np.hypot(nodes[:, 0], nodes[:, 1]) - 1).max()
    assert at_nodes < 1e-12


def test_deviation_reference_to_wall():
    plane = _plane()
    wall = np.array([[-20, -20, 0.1], [20, -20, 0.1], [0, 20, 0.1]])
    vertices, distance, facet = reference_to_wall(wall, np.array([[0, 1, 2]]), plane)
    assert len(vertices) == plane.n_points
    assert distance == pytest.approx(np.full(plane.n_points, 0.1)) and (facet == 0).all()


def test_layer_columns():
    """Two wall triangles with 3 prism layers (0.1, 0.2, 0.3 thick) inward, one bare triangle."""
    base = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [2, 0, 0]], dtype=float)
    heights = [0.0, -0.1, -0.3, -0.6]
    points = np.concatenate([base + [0, 0, h] for h in heights])
    wall = np.array([[0, 2, 1], [1, 2, 3], [1, 3, 4]])
    wedges = np.array([np.r_[w[[0, 2, 1]] + 5 * k, w[[0, 2, 1]] + 5 * (k + 1)] for k in range(3) for w in wall[:2]])
    rng = np.random.default_rng(1)
    count, thickness = layer_columns(points, wall, wedges[rng.permutation(len(wedges))])
    assert count.tolist() == [3, 3, 0]
    assert thickness == pytest.approx([0.6, 0.6, 0.0])


def test_closest_point_on_a_curved_facet():
    """A tri6 on the paraboloid z = x² + y² (exact in P2): the distance from points above it
    matches a constrained minimisation started at the nearest of 20 000 points of the facet."""
    from verification.deviation import closest_on_tri6

    corners = np.array([[0, 0], [1, 0], [0, 1.0]])
    xy = np.vstack([corners, (corners[[0, 1, 0]] + corners[[1, 2, 2]]) / 2])
    nodes = np.column_stack([xy, (xy**2).sum(1)])
    rng = np.random.default_rng(3)
    inside = rng.dirichlet([2, 2, 2], size=40)
    base = np.einsum("mk,kj->mj", inside, corners)
    query = np.column_stack([base, (base**2).sum(1) + rng.uniform(0.02, 0.1, 40)])
    bary = lattice(200)
    dense = map_triangles(nodes, np.array([np.arange(6)]), bary)[0]
    nearest = cKDTree(dense).query(query)[1]

    def distance(uv, q):
        lam = np.array([[1 - uv[0] - uv[1], uv[0], uv[1]]])
        return np.linalg.norm(map_triangles(nodes, np.array([np.arange(6)]), lam)[0, 0] - q)

    brute = np.array([minimize(distance, bary[k, 1:], args=(q,), method="SLSQP", bounds=[(0, 1)] * 2,
                               constraints={"type": "ineq", "fun": lambda uv: 1 - uv.sum()}, tol=1e-14).fun
                      for k, q in zip(nearest, query)])
    start = np.tile([1 / 3, 1 / 3, 1 / 3], (40, 1))
    found = closest_on_tri6(np.broadcast_to(nodes, (40, 6, 3)), query, start, steps=8)
    assert found == pytest.approx(brute, abs=1e-7)


def test_row_ids_match_numpy_unique():
    from vascfem.geometry.topology import row_ids

    # values up to 4 pack with the row index into one sort key; up to 2^20 on 4 columns they do
    # not (80 bits), and the radix-sort kernel orders them
    for high in (4, 2 ** 20):
        for columns in (1, 2, 4):
            rows = np.random.default_rng(5).integers(0, high, size=(500, columns))
            rows[250:] = rows[:250]  # every row twice: the first of each group is the smaller index
            _, first, inverse = np.unique(rows, axis=0, return_index=True, return_inverse=True)
            ids, mine = row_ids(rows)
            assert (ids == inverse.ravel()).all() and (mine == first).all()
    assert len(row_ids(np.zeros((0, 2), dtype=np.int64))[1]) == 0
