"""The prism boundary layer and the conforming prism split, on exact small cases and gmsh tubes."""

import itertools
import re

import numpy as np
import pytest

from vascfem.volume.boundary_layer import (
    check_closed,
    describe_thinning,
    grow_boundary_layer,
    layer_fractions,
    rim_caps,
    unfold,
)
from vascfem.volume.layer_directions import visible_directions
from vascfem.errors import BadInputError, MeshingError, VerificationError
from vascfem.geometry.intersections import first_hits
from vascfem.geometry.topology import triangle_normals
from vascfem.model import CellBlock, Surface
from vascfem.volume.prism_split import split_quads, split_wedges
from vascfem.volume.measures import boundary_faces, tet_volumes, wedge_jacobian_lower_bound, wedge_volumes

from volume_fixtures import bent_tube, bifurcation, cylinder

PRISM = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [0, 1, 1]], dtype=float)


@pytest.fixture(scope="module")
def tube():
    return cylinder(radius=1.0, length=3.0, size=0.25)


def test_layer_fractions_are_the_geometric_series_thinnest_at_the_wall():
    assert np.allclose(layer_fractions(2, 0.5), [1 / 3, 1])  # VMTK: T/3 at the wall, then 2T/3
    t = 0.75 ** np.array([2, 1, 0])
    assert np.allclose(layer_fractions(3, 0.75), np.cumsum(t) / t.sum())


def test_wedge_volume_is_exact_on_a_frustum_and_bound_is_positive():
    top = PRISM[:3] * 0.5 + [0.1, 0.2, 2.0]
    points = np.concatenate([PRISM[:3], top])
    a1, a2 = 0.5, 0.125
    exact = 2.0 / 3.0 * (a1 + a2 + np.sqrt(a1 * a2))
    assert wedge_volumes(points, np.arange(6)[None])[0] == pytest.approx(exact, rel=1e-12)
    assert wedge_jacobian_lower_bound(points, np.arange(6)[None])[0] > 0
    mirrored = np.array([[0, 2, 1, 3, 5, 4]])
    assert wedge_jacobian_lower_bound(points, mirrored)[0] < 0


def test_prism_split_is_positive_for_every_labelling_and_conforming():
    # Relabel the unit prism with every assignment of global ids: the three tets stay positive.
    for ids in itertools.permutations(range(6)):
        ids = np.array(ids)
        points = np.empty((6, 3))
        points[ids] = PRISM
        tets = split_wedges(ids[None])
        assert tets.shape == (3, 4)
        assert (tet_volumes(points, tets) > 0).all()
        assert np.isclose(tet_volumes(points, tets).sum(), 0.5)
    # Two prisms sharing the quad (1, 2, 5, 4) in every labelling: their split shares a diagonal.
    points = np.concatenate([PRISM, [[1, 1, 0], [1, 1, 1]]])
    wedges = np.array([[0, 1, 2, 3, 4, 5], [1, 6, 2, 4, 7, 5]])
    rng = np.random.default_rng(0)
    for _ in range(50):
        perm = rng.permutation(8)
        tets = split_wedges(perm[wedges])
        p = np.empty_like(points)
        p[perm] = points
        assert (tet_volumes(p, tets) > 0).all()
        bnd, over = boundary_faces([CellBlock("tetra", tets, np.ones(len(tets)))])
        assert over == 0 and len(bnd["triangle"]) == 4 + 2 * 4  # 4 end triangles + 4 outer quads split


def test_quad_split_keeps_winding_and_uses_the_smallest_vertex():
    tris = split_quads(np.array([[7, 3, 9, 5]]))
    assert tris.tolist() == [[3, 9, 5], [3, 5, 7]]


def test_cylinder_layer_columns_radial_and_caps_in_plane(tube):
    layer = grow_boundary_layer(tube, boundary_layer=3, bl_thickness=0.25, bl_ratio=0.75)
    n_wall = int((tube.ids == 1).sum())
    assert layer.wedges.shape == (3 * n_wall, 6)
    assert (wedge_jacobian_lower_bound(layer.points, layer.wedges) > 0).all()
    assert layer.report["bl_vertices_reduced"] == 0 and layer.report["bl_min_factor"] == 1.0
    # The wall points never move; the layer points stay inside the tube.
    assert np.array_equal(layer.points[:tube.n_points][np.unique(tube.triangles[tube.ids == 1])],
                          tube.points[np.unique(tube.triangles[tube.ids == 1])])
    r = np.hypot(layer.points[:, 0], layer.points[:, 1])
    assert r.max() <= 1.0 + 1e-12
    # Sidewall quads lie exactly in the cap planes z = 0 and z = 3 and carry the cap ids.
    z = layer.points[layer.quads][:, :, 2]
    assert np.allclose(z, z[:, :1], atol=1e-12)
    assert set(np.unique(layer.quad_ids)) == {2, 3}
    assert np.allclose(np.where(layer.quad_ids[:, None] == 2, z, 3.0 - z), 0, atol=1e-12) or \
        np.allclose(np.where(layer.quad_ids[:, None] == 3, z, 3.0 - z), 0, atol=1e-12)
    # The first layer of an interior wall vertex is s_1 × total, along the radius.
    top = layer.wedges[:len(layer.wedges) // 3, 3:]
    first = np.linalg.norm(layer.points[top] - layer.points[layer.wedges[:len(layer.wedges) // 3, :3]], axis=2)
    total = layer.report["bl_mean_thickness"]
    assert np.median(first) == pytest.approx(layer_fractions(3, 0.75)[0] * total, rel=0.1)


def test_first_hits_of_rays_agree_with_testing_every_triangle(tube):
    """Rays from the tube's wall vertices (inward, and in random directions) hit the first triangle
    not at their own vertex that testing all triangles finds; in the tube of radius 1 a ray along
    the inward radius meets the opposite wall at t ≈ 2."""
    wall = tube.triangles[tube.ids == 1]
    verts = np.unique(wall)
    verts = verts[np.abs(tube.points[verts, 2] - 1.5) < 1.4]  # not on the rims: no rays grazing a cap edge
    start = tube.points[verts]
    inward = -start * [1, 1, 0]
    inward /= np.linalg.norm(inward, axis=1, keepdims=True)
    rng = np.random.default_rng(3)
    anywhere = rng.normal(size=start.shape)
    anywhere /= np.linalg.norm(anywhere, axis=1, keepdims=True)
    p = tube.points[wall]
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    for direction, length in ((inward, 2.5), (inward, 1.5), (anywhere, 1.0), (anywhere, 5.0)):
        got = first_hits(tube.points, wall, start, direction, verts, np.full(len(verts), length))
        want = np.full(len(verts), np.inf)
        for r in range(len(verts)):  # Möller–Trumbore against every triangle
            pv = np.cross(direction[r], e2)
            det = np.einsum("ij,ij->i", e1, pv)
            tv = start[r] - p[:, 0]
            qv = np.cross(tv, e1)
            with np.errstate(divide="ignore", invalid="ignore"):
                inv = 1.0 / det
                u, v, t = np.einsum("ij,ij->i", tv, pv) * inv, qv @ direction[r] * inv, np.einsum("ij,ij->i", e2, qv) * inv
            ok = ((np.abs(det) > 1e-9 * np.linalg.norm(e1, axis=1) * np.linalg.norm(e2, axis=1)) & (u >= 0)
                  & (v >= 0) & (u + v <= 1) & (t > 0) & (t <= length) & (wall != verts[r]).all(axis=1))
            want[r] = t[ok].min() if ok.any() else np.inf
        np.testing.assert_allclose(got, want, rtol=1e-12)
        if direction is inward:
            assert np.isfinite(got).all() if length > 2 else np.isinf(got).all()
            if length > 2:
                assert np.allclose(got[np.abs(start[:, 2] - 1.5) < 1.0], 2.0, atol=0.02)


def test_thin_tube_reduces_the_layer_locally_and_reports_it():
    thin = bent_tube(radius=0.25, bend=1.0, size=0.2)
    layer = grow_boundary_layer(thin, boundary_layer=3, bl_thickness=1.0)
    report = layer.report
    assert report["bl_vertices_reduced"] > 0
    assert 0.1 <= report["bl_min_factor"] < 1.0
    assert (wedge_jacobian_lower_bound(layer.points, layer.wedges) > 0).all()
    assert 0 < report["bl_area_share_thinned"] <= 1 and report["bl_area_share_none"] == 0
    assert report["bl_area_share_full"] + report["bl_area_share_thinned"] + report["bl_area_share_none"] == pytest.approx(1)
    below_half = report["bl_area_below_half"]
    regions = report["bl_thinned_regions"]
    assert (below_half > 0) == bool(regions)
    assert sum(r["area_share"] for r in regions) == pytest.approx(below_half) or len(regions) == 5
    assert all(r["min_factor"] < 0.5 and r["why"] in ("opposite wall close", "layer tangled") or
               r["why"].startswith("rim of cap") for r in regions)


def test_a_thickness_that_cannot_fit_is_grown_as_a_film_and_reported(tube):
    """Everywhere the opposite wall keeps a layer of 40 edge lengths under 10%: the layer is still
    grown (every prism there and valid, only thin) and the whole wall is reported as without a
    usable layer, and why."""
    layer = grow_boundary_layer(tube, boundary_layer=3, bl_thickness=40.0)
    n_wall = int((tube.ids == 1).sum())
    assert layer.wedges.shape == (3 * n_wall, 6)
    assert (wedge_jacobian_lower_bound(layer.points, layer.wedges) > 0).all()
    report = layer.report
    assert report["bl_area_share_none"] > 0.99 and report["bl_min_factor"] < 0.1
    assert report["bl_area_share_full"] == 0
    assert report["bl_thinned_regions"][0]["area_share"] > 0.99
    assert report["bl_vertices_reduced_by_opposite_wall"] > 0.9 * len(np.unique(tube.triangles[tube.ids == 1]))


def test_a_direction_tangent_to_its_star_is_replaced_by_the_one_that_sees_it_best():
    """The apex of a hexagonal pyramid (ring of radius 1, √3 below it): a smoothed direction tangent
    to two of its triangles becomes the axis, whose margin is the sine of the faces' half-angle,
    apothem / slant height = cos 30° / √(cos² 30° + 3); a direction already seeing every triangle
    well is kept."""
    ring = np.array([[np.cos(a), np.sin(a), -np.sqrt(3.0)] for a in np.arange(6) * np.pi / 3])
    x = np.concatenate([[[0.0, 0.0, 0.0]], ring])
    tri = np.array([[0, k % 6 + 1, (k + 1) % 6 + 1] for k in range(6)])  # outward normals point up and out
    pos = np.arange(7)
    inward = -triangle_normals(x, tri)
    inward /= np.linalg.norm(inward, axis=1, keepdims=True)
    d = np.tile([0.0, 0.0, -1.0], (7, 1))
    d[0] = np.cross(inward[0], inward[3]) / np.linalg.norm(np.cross(inward[0], inward[3]))
    out, changed = visible_directions(x, tri, pos, d, np.zeros(0, dtype=np.int64), np.zeros((0, 3)))
    assert 0 in changed
    np.testing.assert_allclose(out[0], [0.0, 0.0, -1.0], atol=1e-6)
    apothem = np.cos(np.pi / 6)
    assert (inward @ out[0]).min() == pytest.approx(apothem / np.sqrt(apothem**2 + 3), abs=1e-6)
    kept, changed = visible_directions(x, tri, pos, out, np.zeros(0, dtype=np.int64), np.zeros((0, 3)))
    assert 0 not in changed and np.array_equal(kept[0], out[0])


def test_where_thinning_is_not_enough_the_wall_is_unfolded_and_the_move_reported(monkeypatch):
    """With a single halving allowed, a layer of one edge length in a thin bent tube stays tangled:
    the wall vertices there are moved towards their neighbours (only those, off the rims) until it
    grows; the prisms are valid, the move is reported, and the volume mesh is built on the moved wall."""
    import functools

    from vascfem.volume import build

    thin = bent_tube(radius=0.25, bend=1.0, size=0.2)
    layer = grow_boundary_layer(thin, boundary_layer=3, bl_thickness=1.0, max_iterations=1)
    report = layer.report
    moved = np.flatnonzero(np.linalg.norm(layer.points[:thin.n_points] - thin.points, axis=1) > 0)
    on_wall = np.unique(thin.triangles[thin.ids == 1])
    cap_interior = np.setdiff1d(np.unique(thin.triangles[thin.ids != 1]), on_wall)
    wall_moved = np.setdiff1d(moved, cap_interior)
    assert report["bl_wall_vertices_moved"] == len(wall_moved) > 0
    assert (rim_caps(thin)[wall_moved] == 0).all()
    assert 0 < report["bl_wall_max_move"] < 0.2  # under one edge
    assert (wedge_jacobian_lower_bound(layer.points, layer.wedges) > 0).all()
    assert "the wall was folded at" in describe_thinning(report)
    assert grow_boundary_layer(thin, boundary_layer=3, bl_thickness=1.0).report["bl_wall_vertices_moved"] == 0
    with pytest.raises(MeshingError, match="only at cap rims"):
        unfold(thin, np.flatnonzero(rim_caps(thin) == 2))
    monkeypatch.setattr(build, "grow_boundary_layer", functools.partial(grow_boundary_layer, max_iterations=1))
    mesh, built = build.build_volume(thin, boundary_layer=3, bl_thickness=1.0)
    assert built["bl_wall_vertices_moved"] == len(wall_moved) and built["volume_rel_error"] < 1e-9


def test_the_coverage_gate_refuses_a_layer_below_it_naming_the_alternatives(tube):
    with pytest.raises(VerificationError, match="less than --layer-coverage-min 0.5") as refused:
        grow_boundary_layer(tube, boundary_layer=3, bl_thickness=40.0, layer_coverage_min=0.5)
    message = str(refused.value)
    for alternative in ("--smooth taubin", "--bl-thickness", "--boundary-layer"):
        assert alternative in message
    assert re.search(r"covers \d\.\d\d% of the wall area with a usable layer", message)
    assert grow_boundary_layer(tube, boundary_layer=3, layer_coverage_min=1.0).report["bl_area_share_full"] == 1.0


def test_open_inward_and_inconsistent_surfaces_are_refused(tube):
    with pytest.raises(BadInputError, match="not closed"):
        check_closed(Surface(tube.points, tube.triangles[tube.ids != 2], tube.ids[tube.ids != 2]))
    with pytest.raises(BadInputError, match="inward"):
        check_closed(Surface(tube.points, tube.triangles[:, ::-1], tube.ids))
    flipped = tube.triangles.copy()
    flipped[0] = flipped[0, ::-1]
    with pytest.raises(BadInputError, match="inconsistent"):
        check_closed(Surface(tube.points, flipped, tube.ids))
    with pytest.raises(BadInputError):
        grow_boundary_layer(tube, boundary_layer=0)


def test_the_compiled_wedge_bound_is_numpys_on_a_grown_layer():
    """wedge_jacobian_lower_bound (one compiled pass, in threads) gives the Bézier bound of numpy's det J
    values, wedge by wedge: the same to rounding (numpy's order of the sums, the same bits here), the same signs."""
    from vascfem.geometry import parallel
    from vascfem.volume import measures

    layer = grow_boundary_layer(bifurcation(size=0.25), 3)
    expected = measures.bezier_lower_bound(measures.wedge_edge_jacobians(layer.points, layer.wedges))
    bound = wedge_jacobian_lower_bound(layer.points, layer.wedges)
    scale = np.abs(expected).max()
    np.testing.assert_allclose(bound, expected, rtol=0, atol=1e-13 * scale)
    assert (np.sign(bound) == np.sign(expected)).all()
    split = measures._wedge_lower_bounds
    pieces = parallel.ranges(len(layer.wedges), min_items=1, threads=4)
    out = np.empty(len(layer.wedges))
    for lo, hi in pieces:
        split(np.ascontiguousarray(layer.points), np.ascontiguousarray(layer.wedges[lo:hi]), out[lo:hi])
    np.testing.assert_array_equal(out, bound)
    flipped = layer.wedges[:, [0, 2, 1, 3, 5, 4]]  # every wedge inverted
    assert (wedge_jacobian_lower_bound(layer.points, flipped) < 0).all()
