"""Quadratic upgrade: numbering, wall nodes on T0, rim and cap nodes, layer curving, repair,
Gmsh's own validity bound on every element, and the volume of a coarse cylinder."""

import numpy as np
import pytest
from test_jacobian import gmsh_min_det_jacobian
from volume_fixtures import cylinder

from vascfem.elements import EDGES, FACES
from vascfem.errors import BadInputError, VerificationError
from vascfem.geometry.locator import Locator
from vascfem.model import WALL_ID, CellBlock, Surface, VolumeMesh
from vascfem.geometry.projection import Projector
from vascfem.highorder.quadratic import upgrade_to_quadratic
from vascfem.volume.build import build_volume
from vascfem.highorder.jacobian import element_volumes, jacobian_bounds

R, LENGTH = 1.0, 4.0


def true_cylinder(radius, length, cap_ids=(2, 3), n=1024, outward=True):
    """Return the capped cylinder along z sampled with n points per rim (chord error ~5e-6 R):
    wall id 1, the z = 0 cap cap_ids[0], the z = length cap cap_ids[1]."""
    t = 2 * np.pi * np.arange(n) / n
    ring = np.stack([radius * np.cos(t), radius * np.sin(t), np.zeros(n)], axis=1)
    points = np.vstack([ring, ring + [0, 0, length], [[0, 0, 0], [0, 0, length]]])
    i, j = np.arange(n), (np.arange(n) + 1) % n
    wall = np.vstack([np.stack([i, j, j + n], 1), np.stack([i, j + n, i + n], 1)])
    caps = np.vstack([np.stack([np.full(n, 2 * n), j, i], 1), np.stack([np.full(n, 2 * n + 1), i + n, j + n], 1)])
    ids = np.concatenate([np.full(2 * n, WALL_ID), np.full(n, cap_ids[0]), np.full(n, cap_ids[1])])
    tris = np.vstack([wall, caps])
    return Surface(points, tris if outward else tris[:, ::-1], ids)


def edge_nodes(block):
    """Return (node ids of the edge nodes (n, ne), their corner pairs (n, ne, 2)) of a quadratic block."""
    lin = {"tetra10": "tetra", "wedge18": "wedge", "triangle6": "triangle", "quad9": "quad"}[block.type]
    n_corners = {"tetra": 4, "wedge": 6, "triangle": 3, "quad": 4}[lin]
    ne = len(EDGES[lin])
    return block.data[:, n_corners:n_corners + ne], block.data[:, EDGES[lin]]


@pytest.fixture(scope="module")
def cylinder_meshes():
    """The linear mixed mesh of a coarse cylinder (edge 0.5 R, 3 sublayers), its reference T0, and
    the quadratic upgrade."""
    linear, _ = build_volume(cylinder(R, LENGTH, 0.5 * R), boundary_layer=3, bl_thickness=0.25)
    tri = linear.block("triangle")
    z = {int(k): linear.points[tri.data[tri.tags == k]][..., 2].mean() for k in np.unique(tri.tags) if k != WALL_ID}
    bottom, top = sorted(z, key=z.get)
    reference = true_cylinder(R, LENGTH, (bottom, top))
    quad, report = upgrade_to_quadratic(linear, reference)
    return linear, reference, quad, report


def test_edge_buckets_number_the_edges_as_unique_rows_in_lexicographic_order(cylinder_meshes):
    from vascfem.highorder.numbering import edge_table, number_edges

    linear = cylinder_meshes[0]
    nv = len(linear.points)
    for dtype in (np.int64, np.int32):  # the linear mesh's connectivity may be either
        blocks = [CellBlock(b.type, b.data.astype(dtype), b.tags) for b in linear.cells + linear.facets]
        ends = np.sort(np.concatenate([b.data[:, EDGES[b.type]].reshape(-1, 2) for b in blocks]), axis=1)
        unique, ids = np.unique(ends, axis=0, return_inverse=True)
        outs = [np.full((len(b.data), b.data.shape[1] + len(EDGES[b.type]) + 1), -7, dtype=dtype) for b in blocks]
        buckets = number_edges(blocks, nv, EDGES, outs)
        pairs, mid = edge_table(buckets, linear.points)
        assert np.array_equal(pairs, unique)
        assert np.array_equal(mid, linear.points[unique].sum(axis=1) / 2)  # the bits of corner_mean
        start = 0
        for b, out in zip(blocks, outs):
            nc, ne = b.data.shape[1], len(EDGES[b.type])
            assert np.array_equal(out[:, :nc], b.data)
            assert np.array_equal(out[:, nc:-1], nv + ids.ravel()[start:start + len(b.data) * ne].reshape(-1, ne))
            assert (out[:, -1] == -7).all()
            start += len(b.data) * ne


def test_compiled_corner_sum_and_straight_det_have_the_bits_of_numpy(cylinder_meshes):
    from vascfem.highorder.jacobian import det3, straight_tet_det
    from vascfem.highorder.numbering import corner_sum

    linear = cylinder_meshes[0]
    rng = np.random.default_rng(5)
    x = linear.points + rng.normal(scale=1e-3, size=linear.points.shape)
    tets = linear.block("tetra").data
    for cells in (tets, tets.astype(np.int32)):
        assert np.array_equal(corner_sum(x, cells), x[cells[:, 0]] + x[cells[:, 1]] + x[cells[:, 2]] + x[cells[:, 3]])
        p = x[cells]
        expected = det3(np.swapaxes(p[:, 1:] - p[:, :1], 1, 2))
        assert np.array_equal(straight_tet_det(x, cells), expected) and (expected > 0).all()


def numpy_propagate_columns(topo, source):
    """The sweep of `propagate_columns` in numpy (its first form), for comparison."""
    from vascfem.highorder.columns import WEDGE_COLUMN

    source, nv = source.copy(), len(topo.points) - len(topo.edges) - len(topo.faces)
    lo, hi = np.concatenate([b.data[:, 6 + WEDGE_COLUMN].reshape(-1, 2) - nv for b in topo.cells
                             if b.type == "wedge18"]).T
    while True:
        up, down = (source[lo] >= 0) & (source[hi] < 0), (source[hi] >= 0) & (source[lo] < 0)
        if not (up.any() or down.any()):
            return source
        source[hi[up]] = source[lo[up]]
        source[lo[down]] = source[hi[down]]


def test_sparse_cell_sources_answer_as_the_dense_table(cylinder_meshes):
    from vascfem.highorder.columns import chord_ratio, propagate_columns
    from vascfem.highorder.quadratic import cell_sources, quadratic_topology
    from vascfem.highorder.wall_nodes import wall_edges

    linear = cylinder_meshes[0]
    topo = quadratic_topology(linear)
    nv = len(linear.points)
    wall, rim, _ = wall_edges(topo, nv)
    source = np.full(len(topo.edges), -1)
    targets = np.concatenate([wall, rim])
    source[targets] = np.arange(len(wall) + len(rim))
    for start in (source, np.where(np.arange(len(source)) % 3 == 0, source, -1)):  # every wall edge, or some
        assert np.array_equal(propagate_columns(topo, start), numpy_propagate_columns(topo, start))
    source = propagate_columns(topo, source)
    assert (source >= 0).sum() > len(targets)
    x, e, has = linear.points, topo.edges, np.flatnonzero(source >= 0)
    length = lambda edges: np.linalg.norm(x[edges[:, 1]] - x[edges[:, 0]], axis=1)  # noqa: E731
    ratio = np.zeros(len(e))
    ratio[has] = length(e[has]) / length(e[targets[source[has]]])
    assert np.array_equal(chord_ratio(x, e, source, targets), ratio)  # the bits of numpy's norms
    for block, n, ne in zip(topo.cells, (4, 6), (6, 9)):
        dense = source[block.data[:, n:n + ne] - nv]
        sparse = cell_sources(block, source, nv)
        assert np.array_equal(sparse.rows, np.flatnonzero((dense >= 0).any(axis=1)))
        assert 0 < len(sparse.rows) and (block.type == "wedge18" or len(sparse.rows) < len(block.data))
        rows = np.random.default_rng(1).permutation(len(block.data))
        assert np.array_equal(sparse.of(rows), dense[rows])


def test_int32_or_int64_connectivity_gives_the_same_quadratic_mesh_in_its_own_type(cylinder_meshes):
    linear, reference, quad, _ = cylinder_meshes
    for dtype in (np.int32, np.int64):
        blocks = [[CellBlock(b.type, b.data.astype(dtype), b.tags) for b in bs] for bs in (linear.cells, linear.facets)]
        again, _ = upgrade_to_quadratic(VolumeMesh(linear.points, *blocks, facet_names=dict(linear.facet_names),
                                                   cell_names=dict(linear.cell_names)), reference)
        assert np.array_equal(again.points, quad.points)
        for a, b in zip(again.cells + again.facets, quad.cells + quad.facets):
            assert a.type == b.type and a.data.dtype == dtype and np.array_equal(a.data, b.data)


def test_curved_points_after_a_repair_step_have_the_bits_of_a_full_evaluation(cylinder_meshes):
    from vascfem.highorder.columns import propagate_columns
    from vascfem.highorder.quadratic import curved_points, quadratic_topology, straight_nodes
    from vascfem.highorder.wall_nodes import wall_edges

    linear, reference = cylinder_meshes[:2]
    topo = quadratic_topology(linear)
    nv = len(linear.points)
    wall, rim, _ = wall_edges(topo, nv)
    targets = np.concatenate([wall, rim])
    source = np.full(len(topo.edges), -1)
    source[targets] = np.arange(len(targets))
    source = propagate_columns(topo, source)
    rng = np.random.default_rng(2)
    displacement = rng.normal(scale=0.01, size=(len(targets), 3))
    weight = rng.uniform(0.5, 1.0, len(topo.edges))
    alpha = np.ones(len(targets))
    straight = topo.points.copy()
    before = curved_points(topo, source, weight, displacement, alpha).copy()
    assert np.array_equal(straight_nodes(topo, np.arange(len(straight))), straight)  # the corners never move
    changed = rng.random(len(targets)) < 0.1
    alpha[changed] = rng.uniform(0, 1, changed.sum())
    full = curved_points(topo, source, weight, displacement, alpha).copy()
    assert not np.array_equal(full, before)
    topo.points[:] = before
    assert np.array_equal(curved_points(topo, source, weight, displacement, alpha, changed), full)


def test_numbering_corners_first_then_edges_then_faces(cylinder_meshes):
    linear, reference, _, _ = cylinder_meshes
    straight, report = upgrade_to_quadratic(linear, reference, project=False)
    nv = len(linear.points)
    assert straight.order == 2 and straight.n_vertices == nv
    assert np.array_equal(straight.points[:nv], linear.points)
    assert report["points"] == nv + report["edge_nodes"] + report["face_nodes"] == len(straight.points)
    all_edges = np.unique(np.sort(np.concatenate([b.data[:, EDGES[b.type]].reshape(-1, 2) for b in linear.cells]), axis=1), axis=0)
    assert report["edge_nodes"] == len(all_edges)
    edge_of = {tuple(e): nv + i for i, e in enumerate(all_edges.tolist())}  # np.unique's order: edge i is node nv + i
    quad_faces = np.unique(np.sort(np.concatenate([b.data[:, FACES[b.type]].reshape(-1, 4) for b in linear.cells
                                                    if b.type in FACES]), axis=1), axis=0)
    face_of = {tuple(f): nv + len(all_edges) + i for i, f in enumerate(quad_faces.tolist())}
    for lin, quad in zip(linear.cells + linear.facets, straight.cells + straight.facets):
        assert quad.type == {"tetra": "tetra10", "wedge": "wedge18", "triangle": "triangle6", "quad": "quad9"}[lin.type]
        assert np.array_equal(quad.data[:, :lin.data.shape[1]], lin.data) and np.array_equal(quad.tags, lin.tags)
        nodes, pairs = edge_nodes(quad)
        assert ((nv <= nodes) & (nodes < nv + report["edge_nodes"])).all()
        assert np.allclose(straight.points[nodes], straight.points[pairs].mean(axis=2), atol=1e-14)
        assert (nodes == [[edge_of[tuple(sorted(p))] for p in cell] for cell in pairs.tolist()]).all()
        if lin.type in FACES:
            face = quad.data[:, -len(FACES[lin.type]):]
            assert (face >= nv + report["edge_nodes"]).all()
            corners = np.sort(lin.data[:, FACES[lin.type]], axis=2).tolist()
            assert (face == [[face_of[tuple(f)] for f in cell] for cell in corners]).all()
            assert np.allclose(straight.points[face], straight.points[lin.data[:, FACES[lin.type]]].mean(axis=2))
    cell_nodes = np.unique(np.concatenate([b.data.ravel() for b in straight.cells]))
    assert np.isin(np.concatenate([b.data.ravel() for b in straight.facets]), cell_nodes).all()
    assert len(cell_nodes) == len(straight.points)


def test_wall_edge_nodes_lie_on_T0(cylinder_meshes):
    linear, reference, quad, report = cylinder_meshes
    tri = quad.block("triangle6")
    nodes = np.unique(edge_nodes(tri)[0][tri.tags == WALL_ID])
    assert report["wall_edges"] == len(nodes) and report["max_wall_displacement"] > 0.01
    diag = np.linalg.norm(np.ptp(reference.points, axis=0))
    distance = Locator(reference).closest(quad.points[nodes], ids=np.full(len(nodes), WALL_ID)).distance
    assert (distance <= 1e-9 * diag).sum() >= len(nodes) - report["relaxed_wall_edges"]
    assert report["relaxed_wall_edges"] < 0.005 * report["wall_edges"]
    radius = np.linalg.norm(quad.points[nodes, :2], axis=1)
    assert np.abs(radius - R).max() < 1e-5


def test_rim_nodes_on_the_rim_polyline_and_cap_nodes_in_the_cap_plane(cylinder_meshes):
    linear, reference, quad, report = cylinder_meshes
    tri = quad.block("triangle6")
    wall = np.unique(edge_nodes(tri)[0][tri.tags == WALL_ID])
    projector = Projector(reference)
    n_rim = 0
    for block in quad.facets:
        nodes, pairs = edge_nodes(block)
        for cap in np.unique(block.tags[block.tags != WALL_ID]):
            cap_nodes = np.unique(nodes[block.tags == cap])
            plane = quad.points[cap_nodes, 2]
            assert np.allclose(plane, plane[0], atol=1e-12) and np.isclose(plane[0], 0.0) | np.isclose(plane[0], LENGTH)
            rim = cap_nodes[np.isin(cap_nodes, wall)]
            n_rim += len(rim)
            on_rim = projector.onto_rims(quad.points[rim], WALL_ID, int(cap)).points
            assert np.allclose(on_rim, quad.points[rim], atol=1e-12)
    assert n_rim == report["rim_edges"] > 0


def test_gmsh_certifies_every_element_and_agrees_with_our_bounds(cylinder_meshes):
    _, _, quad, report = cylinder_meshes
    theirs = gmsh_min_det_jacobian(quad.points, [(b.type, b.data) for b in quad.cells])
    for block, gmsh_min in zip(quad.cells, theirs):
        lower, upper = jacobian_bounds(quad.points, block.data, block.type, rtol=0.01)
        assert (gmsh_min > 0).all() and (lower > 0).all()
        assert np.allclose(lower, gmsh_min, rtol=0.03)
        assert np.isclose(report[f"min_det_jacobian_{block.type}"], lower.min(), rtol=0.5)


def test_quadratic_volume_is_ten_times_closer_to_the_cylinder(cylinder_meshes):
    linear, _, quad, _ = cylinder_meshes
    exact = np.pi * R**2 * LENGTH

    def volume(mesh):
        return sum(element_volumes(mesh.points, b.data, b.type).sum() for b in mesh.cells)

    linear_error, quad_error = abs(volume(linear) - exact), abs(volume(quad) - exact)
    assert linear_error > 0.01 * exact
    assert quad_error * 10 < linear_error


def concave_layer(heights=(0.004, 0.008, 0.016), n_theta=4, n_z=2):
    """Return a prism-only mesh grown outward from a patch of the cylinder r = R (a concave wall
    seen from the domain r > R), with wall facets (id 1), and its reference T0 (the outward
    cylinder seen from outside: the wall is the whole true cylinder)."""
    theta = np.linspace(0, np.pi / 2, n_theta + 1)
    z = np.linspace(0, 0.8, n_z + 1)
    t, zz = np.meshgrid(theta, z, indexing="ij")
    levels = []
    for r in R + np.concatenate([[0.0], np.cumsum(heights)]):
        levels.append(np.stack([r * np.cos(t), r * np.sin(t), zz], -1).reshape(-1, 3))
    points = np.vstack(levels)
    k = (np.arange(n_theta)[:, None] * (n_z + 1) + np.arange(n_z)[None]).ravel()
    tris = np.vstack([np.stack([k, k + n_z + 1, k + 1], 1), np.stack([k + 1, k + n_z + 1, k + n_z + 2], 1)])
    n = len(levels[0])
    wedges = np.vstack([np.hstack([tris + i * n, tris + (i + 1) * n]) for i in range(len(heights))])
    linear = VolumeMesh(points, [CellBlock("wedge", wedges, np.full(len(wedges), 2))],
                        [CellBlock("triangle", tris[:, ::-1], np.full(len(tris), WALL_ID))])
    return linear, true_cylinder(R, 1.0, outward=False)


def test_layer_curving_keeps_thin_prisms_valid_without_relaxation():
    """The wall sagitta (~0.019) exceeds the first sublayer (0.004): curving the wall alone inverts
    those prisms (and the repair has to relax them); carrying the displacement up the columns
    keeps every prism valid with every wall node on T0."""
    linear, reference = concave_layer()
    assert (jacobian_bounds(linear.points, linear.cells[0].data, "wedge")[0] > 0).all()
    curved, report = upgrade_to_quadratic(linear, reference)
    assert report["relaxed_wall_edges"] == 0 and report["repair_rounds"] == 0
    assert report["max_wall_displacement"] > 4 * 0.004
    assert report["curved_edges"] == 4 * report["wall_edges"]
    assert (gmsh_min_det_jacobian(curved.points, [("wedge18", curved.cells[0].data)])[0] > 0).all()

    wall_only, report = upgrade_to_quadratic(linear, reference, curve_layer=False)
    assert report["repair_rounds"] > 0 and report["relaxed_wall_edges"] > 0
    block = wall_only.cells[0]
    assert (gmsh_min_det_jacobian(wall_only.points, [("wedge18", block.data)])[0] > 0).all()
    assert (jacobian_bounds(wall_only.points, block.data, "wedge18")[0] > 0).all()
    tri = wall_only.block("triangle6")
    nodes = np.unique(edge_nodes(tri)[0])
    off = Locator(reference).closest(wall_only.points[nodes], ids=np.full(len(nodes), WALL_ID)).distance > 1e-9
    assert off.sum() == report["relaxed_wall_edges"]


def test_invalid_linear_mesh_is_a_verification_error():
    tet = np.array([[0.0, 0, 0], [0, 1, 0], [1, 0, 0], [0, 0, 1]])
    mesh = VolumeMesh(tet, [CellBlock("tetra", [[0, 1, 2, 3]], [1])], [])
    with pytest.raises(VerificationError, match="linear mesh is invalid"):
        upgrade_to_quadratic(mesh, true_cylinder(1.0, 1.0))


def test_unsupported_cell_type_is_refused():
    mesh = VolumeMesh(np.zeros((5, 3)), [CellBlock("pyramid", [[0, 1, 2, 3, 4]], [1])], [])
    with pytest.raises(BadInputError, match="pyramid"):
        upgrade_to_quadratic(mesh, true_cylinder(1.0, 1.0))
