"""The faster paths of the stages before the volume give what the plain ones give: the flip pass's cached
largest angles, the remesher's edge list and vertex kinds, the relaxation split over threads, the cap
search's compiled flood and plane heights, and the check stage's remembered topology."""

import numpy as np
import pytest

from test_remesh import capped_cylinder, sphere
from vascfem.geometry import parallel
from vascfem.geometry.topology import flood, triangle_adjacency, unique_edges
from vascfem.model import Surface
from vascfem.remesh import levels
from vascfem.remesh.flip import _angles_after, _angles_before_after, _max_angle_cos, flip_pass
from vascfem.remesh.mesh import WorkingMesh, vertex_kinds
from vascfem.remesh.relax import relaxed_points
from vascfem.surface import manifold
from vascfem.surface.closed_ends import _heights


def noisy_sphere(seed=0):
    s = sphere(1200, seed=seed)
    rng = np.random.default_rng(seed)
    return Surface(s.points * (1 + 0.05 * rng.normal(size=(s.n_points, 1))), s.triangles,
                   np.where(s.points[s.triangles].mean(axis=1)[:, 2] > 0.3, 2, 1).astype(np.int32))


def working(surface):
    return WorkingMesh.from_surface(surface, np.full(surface.n_points, 0.1))


def test_cached_largest_angles_equal_the_computed_ones():
    mesh = working(noisy_sphere())
    P, T, O = mesh.P, mesh.T, mesh.O
    worst = np.array([_max_angle_cos(P, *T[t]) for t in range(mesh.nt)])
    for h in range(3 * mesh.nt):
        assert _angles_after(h, P, T, O, worst) == _angles_before_after(h, P, T, O)


def _plain_flip_pass(P, VF, VAL, VH, T, TID, TA, O, n, cos_turn, max_dihedral_change, use_angles, valence_slack):
    """flip_pass as it was before the angle cache, in Python over the same compiled helpers."""
    from vascfem.remesh.flip import OBTUSE_COS, _flip, _flippable, _valence_change
    ring = np.empty(64, np.int64)
    flips = 0
    for h in range(3 * n[1]):
        if not TA[h // 3] or h > O[h] or TID[h // 3] != TID[O[h] // 3]:
            continue
        change = _valence_change(h, VF, VAL, VH, O, T, TID, ring)
        if not use_angles and change >= 0:
            continue
        old, new = _angles_before_after(h, P, T, O)
        if use_angles:
            if new <= old + 1e-6 or (change > valence_slack and old > OBTUSE_COS):
                continue
        elif new < OBTUSE_COS and new < old:
            continue
        if not _flippable(h, P, VAL, VH, T, TID, TA, O, cos_turn, max_dihedral_change, ring):
            continue
        _flip(h, VAL, VH, T, O)
        flips += 1
    return flips


@pytest.mark.parametrize("use_angles, slack", [(True, 1000), (True, 0), (False, 0)])
def test_flip_pass_flips_as_the_plain_pass(use_angles, slack):
    mine, plain = working(noisy_sphere(1)), working(noisy_sphere(1))
    flips = flip_pass(*mine.flip_args(), 0.5, 0.3, use_angles, slack)
    assert flips > 0 and flips == _plain_flip_pass(*plain.flip_args(), 0.5, 0.3, use_angles, slack)
    assert all(np.array_equal(a, b) for a, b in zip(mine.flip_args(), plain.flip_args()))


def test_edges_from_half_edges_equal_unique_edges():
    mesh = working(noisy_sphere())
    assert np.array_equal(levels._edges(mesh), unique_edges(mesh.T[: mesh.nt])[0])
    mesh.TA[3] = False  # not compact: the plain path
    assert np.array_equal(levels._edges(mesh), unique_edges(mesh.T[: mesh.nt])[0])


def _kinds_by_unique(surface):
    """The distinct ids per point counted over every corner (the plain way)."""
    ids = surface.ids.astype(np.int64)
    span = int(ids.max() - ids.min()) + 1
    pairs = np.unique(surface.triangles.astype(np.int64).ravel() * span + np.repeat(ids - ids.min(), 3))
    count = np.bincount(pairs // span, minlength=surface.n_points)
    return np.select([count <= 1, count == 2], [0, 1], 2).astype(np.int8)


@pytest.mark.parametrize("ids", ["one", "halves", "many"])
def test_vertex_kinds_count_the_distinct_ids(ids):
    s = sphere(800, seed=2)
    z = s.points[s.triangles].mean(axis=1)[:, 2]
    value = {"one": np.ones(s.n_triangles), "halves": np.where(z > 0, 3, 1),
             "many": np.arange(s.n_triangles) % 4 + 1}[ids].astype(np.int32)
    surface = Surface(s.points, s.triangles, value)
    kinds = vertex_kinds(surface)
    assert np.array_equal(kinds, _kinds_by_unique(surface))
    assert ids == "one" or (kinds > 0).any()


def test_cylinder_kinds_have_rims_and_no_corners():
    surface = capped_cylinder(size=0.3)
    kinds = vertex_kinds(surface)
    assert np.array_equal(kinds, _kinds_by_unique(surface)) and (kinds == 1).sum() > 20 and not (kinds == 2).any()


def test_relaxation_split_over_threads_equals_one_range(monkeypatch):
    mesh = working(noisy_sphere(3))
    monkeypatch.setattr(parallel, "MIN_ITEMS", 10**12)
    one = relaxed_points(*mesh.relax_args(), 0.5)
    monkeypatch.setattr(parallel, "MIN_ITEMS", 11)
    monkeypatch.setattr(parallel, "usable_cores", lambda: 3)
    split = relaxed_points(*mesh.relax_args(), 0.5)
    assert np.array_equal(one, split) and not np.array_equal(one, mesh.P[: mesh.nv])


def _breadth_first(adjacency, seeds, allowed):
    """The flood as it was: breadth first over numpy fronts."""
    from vascfem.geometry.topology import neighbours

    reached = np.zeros(adjacency.shape[0], dtype=bool)
    front = np.unique(np.asarray(seeds, dtype=np.int64))
    front = front[allowed[front]]
    reached[front] = True
    while len(front):
        near = np.unique(neighbours(adjacency, front))
        front = near[allowed[near] & ~reached[near]]
        reached[front] = True
    return reached


def test_compiled_flood_and_heights_equal_the_plain_ones():
    s = noisy_sphere(4)
    adjacency = triangle_adjacency(s.triangles)
    rng = np.random.default_rng(0)
    for _ in range(5):
        allowed = rng.random(s.n_triangles) < 0.6
        seeds = rng.integers(0, s.n_triangles, 3)
        reached = flood(adjacency, seeds, allowed)
        assert np.array_equal(reached, _breadth_first(adjacency, seeds, allowed)) and reached.sum() > 3
    x = s.points[s.triangles] - s.points.mean(axis=0)
    normal = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    assert np.array_equal(_heights(x, normal), x @ normal)


def test_remembered_topology_is_the_fresh_one_and_only_inside_the_block():
    s = noisy_sphere(5)
    fresh = manifold.vertex_fans(s.triangles, s.n_points)
    with manifold.remembering():
        first = manifold.vertex_fans(s.triangles, s.n_points)
        again = manifold.vertex_fans(s.triangles.copy(), s.n_points)  # an equal array: the same answer
        assert again is first and not first[0].flags.writeable
        changed = s.triangles.copy()
        changed[0] = changed[0, ::-1]
        assert manifold.vertex_fans(changed, s.n_points) is not first
        assert len(manifold.inconsistent_edges(changed)) == 3
    assert all(np.array_equal(a, b) for a, b in zip(fresh, first))
    assert not manifold._LAST and manifold.vertex_fans(s.triangles, s.n_points)[0].flags.writeable


def test_flattening_flips_measures_only_the_rims_and_finds_what_the_whole_surface_does():
    from test_check import tube
    from vascfem.surface.capping import _flipped, flattening_flips
    from vascfem.surface.openings import find_openings

    s = tube()
    rng = np.random.default_rng(0)
    s = Surface(s.points + rng.normal(scale=0.05, size=s.points.shape), s.triangles)
    for o in find_openings(s):
        o.normal = np.array([0.8, 0.0, 0.6])  # a plane tilted to the rim: flattening turns triangles over
        moved = s.points.copy()
        moved[o.rim] -= np.outer((moved[o.rim] - o.center) @ o.normal, o.normal)
        whole = _flipped(s.points, moved, s.triangles)
        assert whole.any() and np.array_equal(flattening_flips(s, [o]), whole)


def test_inscribed_radii_of_some_vertices_are_those_of_all():
    from vascfem.geometry.inscribed import inscribed_radii

    s = noisy_sphere(6)
    every = inscribed_radii(s.points, s.triangles, np.arange(s.n_points), -1.0)
    some = np.arange(3, s.n_points, 17)
    assert np.array_equal(inscribed_radii(s.points, s.triangles, some, -1.0), every[some])
    assert 0.2 < np.median(every) < 1.5


def test_twins_from_sorted_half_edges_are_twins():
    mesh = working(noisy_sphere(7))
    h = np.arange(3 * mesh.nt)
    T, O = mesh.T, mesh.O
    assert np.array_equal(O[O], h) and not (O == h).any()
    assert np.array_equal(T[O // 3, O % 3], T[h // 3, (h % 3 + 1) % 3])  # the twin starts where h ends
    assert np.array_equal(mesh.VAL, np.bincount(unique_edges(T)[0].ravel(), minlength=mesh.nv))
    assert np.array_equal(T[mesh.VH // 3, mesh.VH % 3], np.arange(mesh.nv))


def test_an_open_or_misoriented_surface_is_still_refused():
    from vascfem.errors import BadInputError

    s = noisy_sphere(8)
    with pytest.raises(BadInputError, match="closed and manifold"):
        working(Surface(s.points, s.triangles[1:], s.ids[1:]))
    flipped = s.triangles.copy()
    flipped[0] = flipped[0, ::-1]
    with pytest.raises(BadInputError, match="consistently oriented"):
        working(Surface(s.points, flipped, s.ids))


def test_remembered_boundary_is_topologys_in_new_arrays():
    from test_check import tube

    from vascfem.geometry.topology import boundary_edges, boundary_loops

    s = tube()
    fresh = boundary_loops(s.triangles)
    with manifold.remembering():
        first = manifold.loops(s.triangles)
        assert len(first) == 2 and all(np.array_equal(a, b) for a, b in zip(first, fresh))
        assert np.array_equal(manifold.boundary_half_edges(s.triangles), boundary_edges(s.triangles))
        first[0][:] = -1  # the caller's copy: the next answer is untouched
        again = manifold.loops(s.triangles.copy())
        assert all(np.array_equal(a, b) for a, b in zip(again, fresh)) and again[0].flags.writeable
        other = manifold.loops(s.triangles[:-2])  # another array: its own answer
        assert [len(a) for a in other] == [len(a) for a in boundary_loops(s.triangles[:-2])] != [len(a) for a in fresh]


@pytest.mark.parametrize("closed", [False, True])
def test_the_ends_stage_inside_its_remembering_block_equals_the_plain_one(data_dir, closed):
    """On the carotid, and on it closed by flat caps (the cap search, cut and holing paths)."""
    from vascfem.centerlines.compute import compute_centerlines
    from vascfem.surface import ends
    from vascfem.surface import io as surface_io
    from vascfem.surface.capping import cap_openings
    from vascfem.surface.check import repair_surface
    from vascfem.surface.openings import assign_caps, find_openings

    s, _ = repair_surface(surface_io.read_surface(data_dir / "carotid_bifurcation.stl", scale=1000))
    if closed:
        s = cap_openings(s, assign_caps(find_openings(s)), warn=lambda m: None)
    opened, cuts = ends.open_ends(s, centerlines=compute_centerlines)
    plain, plain_cuts = ends._open_ends(s, None, ends.PARAMS["max_clip"].default, None, compute_centerlines,
                                        np.zeros((0, 3)))
    assert not manifold._LAST  # the block is over: nothing kept
    assert np.array_equal(opened.points, plain.points) and np.array_equal(opened.triangles, plain.triangles)
    assert [c.describe() for c in cuts] == [c.describe() for c in plain_cuts] and len(cuts) == 3 * closed


def test_centerline_radii_are_the_wall_distances_of_their_own_points(data_dir):
    """One k-d tree query for every line at once gives each point the distance of its own nearest wall sample."""
    from scipy.spatial import cKDTree

    from vascfem.centerlines.compute import _wall_samples
    from vascfem.pipeline import run_pipeline

    model = run_pipeline(data_dir / "carotid_bifurcation.stl", until="centerlines", scale=1000)
    cl, tree = model.centerlines, cKDTree(_wall_samples(model.capped))
    assert cl.n_lines == 2
    for line in cl.lines:
        assert np.array_equal(cl.radius[line], tree.query(cl.points[line], k=1)[0])


def test_wall_points_are_the_sorted_unique_corners_of_the_wall_triangles():
    from vascfem.surface.capping import wall_points

    s = noisy_sphere(3)  # wall (id 1) below z = 0.3, a cap (id 2) above
    points = wall_points(s)
    assert np.array_equal(points, np.unique(s.triangles[s.ids == 1]))
    only_cap = np.setdiff1d(np.unique(s.triangles[s.ids == 2]), points)
    assert len(only_cap) and not np.isin(only_cap, points).any()
