"""The remesher: each operation on hand-made closed meshes, then whole remeshes (sphere, graded field,
capped cylinder with its ids and rims), determinism and the refusals of bad sizing fields (the shrink
and repair of a target too long for the geometry: test_remesh_repair.py)."""

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from vascfem.geometry.projection import Projector
from vascfem.errors import BadInputError, MeshingError
from vascfem.geometry.locator import Locator
from vascfem.model import Surface
from vascfem.remesh.collapse import collapse_pass
from vascfem.remesh.driver import remesh
from vascfem.remesh.flip import flip_pass
from vascfem.remesh.halfedge import FIXED, RIM
from vascfem.remesh.mesh import WorkingMesh, vertex_kinds
from vascfem.remesh.stats import quality
from vascfem.geometry.topology import signed_volume, triangle_normals, unique_edges

OCTAHEDRON = (np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1.0]]),
              np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]]))


def assert_closed_manifold(mesh: WorkingMesh):
    """Twins are mutual and reversed, every edge has two triangles, valences match the triangles."""
    nt, T, O = mesh.nt, mesh.T[: mesh.nt], mesh.O[: 3 * mesh.nt]
    alive = np.repeat(mesh.TA[:nt], 3)
    h = np.flatnonzero(alive)
    org, dst = T[h // 3, h % 3], T[h // 3, (h % 3 + 1) % 3]
    assert (O[O[h]] == h).all()
    assert (T[O[h] // 3, O[h] % 3] == dst).all()
    live = T[mesh.TA[:nt]]
    edges, _ = unique_edges(live)
    assert 2 * len(edges) == 3 * len(live)
    used = np.unique(live)
    np.testing.assert_array_equal(np.bincount(edges.ravel(), minlength=mesh.nv)[used], mesh.VAL[used])
    assert (org != dst).all()


def sphere(n=1500, radius=1.0, seed=0):
    """A closed triangulated sphere (convex hull of random points, outward)."""
    x = np.random.default_rng(seed).normal(size=(n, 3))
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    tri = ConvexHull(x).simplices
    inward = (triangle_normals(x, tri) * x[tri].mean(axis=1)).sum(axis=1) < 0
    tri[inward] = tri[inward][:, ::-1]
    return Surface(radius * x, tri)


def capped_cylinder(radius=1.0, height=4.0, size=0.15):
    """A closed cylinder from gmsh OCC: wall id 1, bottom disc 2, top disc 3, outward triangles."""
    gmsh = pytest.importorskip("gmsh")
    gmsh.initialize(["-noenv"])
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add("cylinder")
        gmsh.model.occ.addCylinder(0, 0, 0, 0, 0, height, radius)
        gmsh.model.occ.synchronize()
        gmsh.option.setNumber("Mesh.MeshSizeMin", size)
        gmsh.option.setNumber("Mesh.MeshSizeMax", size)
        gmsh.model.mesh.generate(2)
        tags, coords, _ = gmsh.model.mesh.getNodes()
        index = np.zeros(int(tags.max()) + 1, dtype=np.int64)
        index[tags.astype(np.int64)] = np.arange(len(tags))
        points = coords.reshape(-1, 3)
        triangles, ids = [], []
        for _, surf in gmsh.model.getEntities(2):
            _, _, nodes = gmsh.model.mesh.getElements(2, surf)
            tri = index[np.asarray(nodes[0], dtype=np.int64).reshape(-1, 3)]
            centre = points[tri].mean(axis=1)
            z = centre[:, 2].mean()
            kind = 1 if 1e-6 < z < height - 1e-6 else (2 if z < 1e-6 else 3)
            triangles.append(tri)
            ids.append(np.full(len(tri), kind))
    finally:
        gmsh.finalize()
    tri, ids = np.vstack(triangles), np.concatenate(ids)
    centre = points[tri].mean(axis=1)
    outward = np.where(ids[:, None] == 1, centre * [1, 1, 0], [[0, 0, 1]] * np.where(ids == 2, -1, 1)[:, None])
    inward = (triangle_normals(points, tri) * outward).sum(axis=1) < 0
    tri[inward] = tri[inward][:, ::-1]
    used, tri = np.unique(tri, return_inverse=True)
    return Surface(points[used], tri.reshape(-1, 3), ids)


def test_split_pass_splits_long_edges_at_their_midpoints():
    points, tri = OCTAHEDRON
    mesh = WorkingMesh.from_surface(Surface(points * [3, 1, 1], tri), np.full(6, 2.0))
    mesh.reserve(64, 128)
    splits = mesh.split(4.0 / 3.0)
    assert splits == 8  # the 8 edges from the two stretched tips (3.16 > 2.67); the 4 equator edges stay
    assert mesh.nv == 14 and mesh.nt == 24
    assert_closed_manifold(mesh)
    new = np.flatnonzero(mesh.VNEW[: mesh.nv])
    np.testing.assert_array_equal(new, np.arange(6, 14))
    assert (np.abs(mesh.P[new, 0]) == 1.5).all()  # midpoints between a tip (±3) and the equator (0)


def test_collapse_that_would_leave_a_valence_3_vertex_is_refused():
    points, tri = OCTAHEDRON  # every vertex has valence 4: any collapse leaves two with 3
    mesh = WorkingMesh.from_surface(Surface(points, tri), np.full(6, 10.0))
    before = mesh.T.copy()
    assert collapse_pass(*mesh.collapse_args(), 0.8, 1e9, -1.0, 4, 10, 0.0) == 0
    np.testing.assert_array_equal(mesh.T, before)
    assert collapse_pass(*mesh.collapse_args(), 0.8, 1e9, -1.0, 3, 10, 0.0) > 0  # allowed when 3 is allowed
    mesh.compact()
    assert_closed_manifold(mesh)


def test_collapses_never_fold_a_triangle():
    """A sphere with a spike: collapsing its edges towards the spike would turn triangles inside out."""
    s = sphere(400)
    p = s.points.copy()
    p[int(np.argmax(p[:, 2]))] *= 1.6
    mesh = WorkingMesh.from_surface(Surface(p, s.triangles), np.full(len(p), 1.0))
    assert collapse_pass(*mesh.collapse_args(), 0.0, 1e9, np.cos(0.5), 3, 99, 0.0) == 0  # nothing short
    n_before = triangle_normals(mesh.P, mesh.T)
    done = collapse_pass(*mesh.collapse_args(), 0.8, 1e9, np.cos(0.5), 3, 99, 0.0)
    assert done > 0
    mesh.compact()
    assert_closed_manifold(mesh)
    assert signed_volume(mesh.P, mesh.T) > 0
    n = triangle_normals(mesh.P, mesh.T)
    outward = (n * mesh.P[mesh.T].mean(axis=1)).sum(axis=1)
    assert (outward > 0).all() and len(n) < len(n_before)


def dart():
    """Two triangles (a b c), (b a d) in z = 0 whose quad is not convex, closed by an apex below."""
    p = np.array([[0, 0, 0], [1, 0, 0], [2, 1, 0], [2, -1, 0], [1, 0, -1.0]])
    a, b, c, d, e = range(5)
    tri = np.array([[a, b, c], [b, a, d], [c, b, e], [a, c, e], [d, a, e], [b, d, e]])
    return Surface(p, tri)


def test_flip_that_would_invert_a_normal_is_refused():
    mesh = WorkingMesh.from_surface(dart(), np.ones(5))
    flip_pass(*mesh.flip_args(), np.cos(1.0), 10.0, True, 1000)
    assert_closed_manifold(mesh)
    edges, _ = unique_edges(mesh.T)
    assert [0, 1] in edges.tolist() and [2, 3] not in edges.tolist()
    # the same flip with the normal test switched off happens (the largest angle drops 135° -> 90°)
    mesh = WorkingMesh.from_surface(dart(), np.ones(5))
    flip_pass(*mesh.flip_args(), -2.0, 10.0, True, 1000)
    edges, _ = unique_edges(mesh.T)
    assert [2, 3] in edges.tolist()


def test_flip_across_entities_never_happens():
    s = dart()
    s.ids = np.array([1, 2, 1, 1, 1, 1], dtype=np.int32)  # the pair now meets at a rim
    mesh = WorkingMesh.from_surface(s, np.ones(5))
    flip_pass(*mesh.flip_args(), -2.0, 10.0, True, 1000)
    edges, _ = unique_edges(mesh.T)
    assert [0, 1] in edges.tolist()


def test_sphere_to_constant_size_meets_the_quality_goals():
    s = sphere(1500, radius=5.0)
    out, stats = remesh(s, np.full(s.n_points, 0.5))
    assert stats.share_f_le_1_2 >= 0.995 and stats.max_f < 2
    assert 0.95 <= stats.edge_ratio_median <= 1.05
    assert stats.share_edge_ratio_0_7_1_3 >= 0.95
    assert stats.min_valence >= 4 and stats.max_valence <= 8 and stats.share_valence_6 >= 0.8
    assert np.abs(np.linalg.norm(out.points, axis=1) - 5.0).max() < 0.1  # on the faceted sphere
    assert Locator(s).closest(out.points).distance.max() < 1e-9
    assert stats.max_distance_to_reference == Locator(s).closest(out.points).distance.max()
    plain = quality(out, out.point_data["TargetEdgeLength"]).as_dict()  # the repair's aspect ratios are this mesh's
    assert all(getattr(stats, k) == v for k, v in plain.items()), plain
    mesh = WorkingMesh.from_surface(out, out.point_data["TargetEdgeLength"])
    assert_closed_manifold(mesh)
    assert signed_volume(out.points, out.triangles) > 0


def test_coarse_start_raises_the_share_of_valence_6():
    """Remeshing at 2·L, one Loop level and remeshing at L leaves ≥ 85% valence 6 where a start from the
    input leaves its dislocations frozen in (≈ 76% on this sphere)."""
    s = sphere(3000, radius=5.0, seed=1)
    target = 0.25 + 0.25 * (s.points[:, 2] + 5.0) / 10.0
    _, two_level = remesh(s, target)
    _, direct = remesh(s, target, coarse_factor=1.0)
    assert two_level.share_valence_6 >= 0.85
    assert two_level.share_valence_6 > direct.share_valence_6 + 0.08
    assert two_level.share_f_le_1_2 >= 0.995 and 0.95 <= two_level.edge_ratio_median <= 1.05


def test_coarse_level_too_long_for_the_vessel_falls_back_to_a_direct_start():
    """On a tube of radius 1, 2·L = 1.4 leaves ~4 edges around: that coarse mesh is poor, so the
    remesh starts from T0 instead; at L = 0.45 the coarse level is used (at 0.5, 6 edges around, its
    f ≤ 1.2 share is 97.3%, just under the 98% it needs)."""
    s = capped_cylinder()
    _, thin = remesh(s, np.full(s.n_points, 0.7))
    _, fine = remesh(s, np.full(s.n_points, 0.45))
    assert not thin.coarse_start and fine.coarse_start
    assert thin.max_f < 2 and thin.share_f_le_1_2 >= 0.95


def test_a_target_longer_than_the_vessel_is_wide_is_shrunk_to_it(data_dir, manifest):
    """R_el = 3 on the aneurysm asks for edges longer than the vessel is wide (needles, refused before):
    the target is shrunk to the lumen (D / 1.6, five edges around) on the whole wall, the few slivers
    left are repaired, and nothing is refused; with neither the shrink nor the repair it is refused by name."""
    from vascfem.centerlines.io import read_centerlines
    from vascfem.geometry.intersections import self_intersections
    from vascfem.pipeline import load_model
    from vascfem.sizing.fields import edge_length_field

    scale = manifest["cerebral_aneurysm"]["scale_to_mm"]
    model = load_model(data_dir / "cerebral_aneurysm.stl", scale=scale)
    cl = read_centerlines(data_dir / "cerebral_aneurysm_centerlines.vtp", scale=scale)
    sizing = edge_length_field(model.capped, model.openings, cl, sizing="radius", rel=3.0)
    out, stats = remesh(model.capped, sizing)
    assert stats.feature_size_area_share > 0.9 and stats.target_shrunk_min_factor < 0.5
    assert stats.max_f < 4 and len(self_intersections(out)) == 0
    with pytest.raises(MeshingError, match="degenerate triangles .* after 0 rounds of local repair"):
        remesh(model.capped, sizing, feature_size="off", repair_rounds=0)


def test_graded_field_is_followed():
    s = sphere(3000, radius=5.0, seed=1)
    target = 0.25 + 0.25 * (s.points[:, 2] + 5.0) / 10.0  # 0.25 at the south pole to 0.5 at the north
    out, stats = remesh(s, target)
    assert 0.93 <= stats.edge_ratio_median <= 1.07 and stats.share_edge_ratio_0_7_1_3 >= 0.95
    p = out.points[out.triangles]
    edge = np.linalg.norm(p - np.roll(p, -1, axis=1), axis=2).mean(axis=1)
    z = p[:, :, 2].mean(axis=1)
    south, north = edge[z < -3].mean(), edge[z > 3].mean()
    assert 1.5 < north / south < 2.2  # the field asks for ≈ 0.47 / 0.28 = 1.7


def test_capped_cylinder_keeps_ids_rims_and_planar_caps():
    s = capped_cylinder()
    out, stats = remesh(s, np.full(s.n_points, 0.25))
    assert set(np.unique(out.ids)) == {1, 2, 3}
    kinds = vertex_kinds(out)
    rim = out.points[kinds == RIM]
    assert len(rim) > 20
    np.testing.assert_allclose(np.sort(np.unique(np.round(rim[:, 2], 9))), [0.0, 4.0], atol=1e-9)
    # rim vertices lie on the original rim polyline (the edges of s between a wall and a cap triangle)
    cap = np.where(rim[:, 2] < 2.0, 2, 3)
    on_rim = Projector(s).onto_rims(rim, 1, cap).points
    assert np.linalg.norm(on_rim - rim, axis=1).max() < 1e-12
    for cap, z in ((2, 0.0), (3, 4.0)):
        v = np.unique(out.triangles[out.ids == cap])
        assert np.abs(out.points[v, 2] - z).max() < 1e-12  # caps stay in their plane
    wall = np.unique(out.triangles[out.ids == 1])
    wall_only = Surface(s.points, s.triangles[s.ids == 1])
    assert Locator(wall_only).closest(out.points[wall]).distance.max() < 1e-12
    # every rim edge separates exactly a wall and a cap triangle: the rim is a clean closed curve
    assert stats.share_f_le_1_2 >= 0.99
    assert signed_volume(out.points, out.triangles) > 0
    assert not (vertex_kinds(out) == FIXED).any()


def test_remesh_is_deterministic():
    s = sphere(800, radius=3.0, seed=2)
    target = 0.3 + 0.05 * s.points[:, 0]
    a, _ = remesh(s, target)
    b, _ = remesh(s, target)
    np.testing.assert_array_equal(a.points, b.points)
    np.testing.assert_array_equal(a.triangles, b.triangles)


@pytest.mark.parametrize("value", [0.0, -1.0, np.nan, np.inf])
def test_bad_sizing_values_are_refused(value):
    s = sphere(200)
    target = np.full(s.n_points, 0.3)
    target[17] = value
    with pytest.raises(BadInputError, match="point 17"):
        remesh(s, target)


def test_sizing_that_asks_for_too_many_triangles_is_refused():
    s = sphere(200)
    with pytest.raises(BadInputError, match="triangles"):
        remesh(s, np.full(s.n_points, 1e-4))  # area 4π / (√3/4·1e-8) ≈ 2.9e9 triangles
    with pytest.raises(BadInputError, match="values for"):
        remesh(s, np.ones(3))


def test_quality_figures_of_a_known_mesh():
    points, tri = OCTAHEDRON
    q = quality(Surface(points, tri), np.full(6, np.sqrt(2.0)))
    assert q.share_f_le_1_2 == 1.0 and q.max_f == pytest.approx(1.0)
    assert q.valence_histogram == {4: 6} and q.edge_ratio_median == pytest.approx(1.0)


def test_edge_ratios_are_the_rolled_mean_edges_over_the_mean_targets():
    s = sphere(800, seed=4)
    target = np.random.default_rng(5).uniform(0.05, 0.2, s.n_points)
    p = s.points[s.triangles]
    ratio = np.linalg.norm(p - np.roll(p, -1, axis=1), axis=2).mean(axis=1) / target[s.triangles].mean(axis=1)
    q = quality(s, target)
    assert q.edge_ratio_median == float(np.median(ratio))
    assert q.edge_ratio_p5_p95 == [float(np.percentile(ratio, 5)), float(np.percentile(ratio, 95))]
    assert q.share_edge_ratio_0_7_1_3 == float(((ratio >= 0.7) & (ratio <= 1.3)).mean())


def test_cli_remesh_writes_ids_and_target_length(data_dir, tmp_path):
    import vtk
    from vtk.util.numpy_support import vtk_to_numpy

    from vascfem.app.cli import main
    from vascfem.surface.io import read_surface

    out = tmp_path / "carotid.vtp"
    args = ["remesh", str(data_dir / "carotid_bifurcation.stl"), "--scale", "1000", "--sizing", "constant",
            "--edge-length", "1.0", "-o", str(out), "--json"]
    assert main(args) == 0
    surface = read_surface(out)
    assert set(np.unique(surface.ids)) == {1, 2, 3, 4}
    reader = vtk.vtkXMLPolyDataReader()
    reader.SetFileName(str(out))
    reader.Update()
    target = vtk_to_numpy(reader.GetOutput().GetPointData().GetArray("TargetEdgeLength"))
    np.testing.assert_allclose(target, 1.0)
    assert main(["remesh", str(data_dir / "carotid_bifurcation.stl"), "-o", str(tmp_path / "x.obj")]) == 2
