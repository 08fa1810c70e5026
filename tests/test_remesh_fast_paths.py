"""The remesher's faster paths give what the plain ones give: flip passes judged on all cores first and
then only where a flip touched, twins from origin buckets, the local density without a sparse matrix (its
averagings on all cores), the compaction by `take`, and closest points searched in the order of their
entities and hints with planes pruning the candidates."""

import numpy as np
import pytest
import scipy.sparse as sp

from test_front_fast_paths import noisy_sphere, working
from test_locator import brute_force_distance, queries, random_closed_surface
from vascfem.geometry import parallel
from vascfem.geometry.locator import MIN_SORTED, Locator
from vascfem.model import Surface
from vascfem.remesh import flip, levels
from vascfem.remesh.collapse import collapse_pass
from vascfem.remesh.flip import _flip_pass, _largest_angles, flip_pass
from vascfem.remesh.halfedge import twins


def _one_sweep(mesh, use_angles, slack, cos_turn=0.5, dihedral=0.3):
    """The flip pass as one ordered sweep that judges every edge (no candidates, no todo)."""
    n = mesh.nt
    worst = np.empty(n if use_angles else 0)
    if use_angles:
        _largest_angles(mesh.P, mesh.T, mesh.TA, 0, n, worst)
    return _flip_pass(*mesh.flip_args(), cos_turn, dihedral, use_angles, slack, worst, np.ones(3 * n, np.bool_),
                      np.zeros(3 * n, np.bool_))


@pytest.mark.parametrize("parallel", [True, False])
@pytest.mark.parametrize("use_angles, slack", [(True, 1000), (True, 0), (False, 0)])
def test_candidates_then_sweep_flip_as_one_sweep_over_every_edge(use_angles, slack, parallel, monkeypatch):
    if parallel:  # the candidates judged on all cores first, as on a large mesh
        monkeypatch.setattr(flip, "PARALLEL_HALF_EDGES", 0)
    mine, plain = working(noisy_sphere(3)), working(noisy_sphere(3))
    flips = flip_pass(*mine.flip_args(), 0.5, 0.3, use_angles, slack)
    assert flips > 0 and flips == _one_sweep(plain, use_angles, slack)
    assert all(np.array_equal(a, b) for a, b in zip(mine.flip_args(), plain.flip_args()))


@pytest.mark.parametrize("parallel", [True, False])
def test_sweeps_over_the_touched_edges_flip_as_sweeps_over_all(parallel, monkeypatch):
    if parallel:
        monkeypatch.setattr(flip, "PARALLEL_HALF_EDGES", 0)
    mine, plain = working(noisy_sphere(4)), working(noisy_sphere(4))
    counts_mine, counts_plain, todo = [], [], None
    for _ in range(6):
        touched = np.zeros(3 * mine.nt, np.bool_)
        counts_mine.append(flip_pass(*mine.flip_args(), 0.5, 0.3, False, 0, todo, touched))
        todo = touched
        counts_plain.append(flip_pass(*plain.flip_args(), 0.5, 0.3, False, 0))
    assert counts_mine == counts_plain and counts_mine[0] > counts_mine[1] > 0
    assert all(np.array_equal(a, b) for a, b in zip(mine.flip_args(), plain.flip_args()))
    expected = 0
    for count in counts_plain:  # _flip_until_settled stops after the first pass that flips nothing
        expected += count
        if count == 0:
            break
    assert levels._flip_until_settled(working(noisy_sphere(4)), 0.5, 0.3, 6) == expected


def test_twins_from_buckets_equal_those_from_sorted_keys():
    mesh = working(noisy_sphere(5))
    T = mesh.T[: mesh.nt]
    half = np.stack([T, np.roll(T, -1, axis=1)], axis=2).reshape(-1, 2)
    n = mesh.nv
    key = half[:, 0] * n + half[:, 1]
    order = np.argsort(key)
    O = order[np.searchsorted(key[order], half[:, 1] * n + half[:, 0])]
    VH = np.empty(n, np.int64)
    VH[half[:, 0]] = np.arange(len(half))
    O2, VH2, VAL2, ok = twins(T, n)
    assert ok and np.array_equal(O2, O) and np.array_equal(VH2, VH)
    assert np.array_equal(VAL2, np.bincount(half[:, 0], minlength=n))
    assert not twins(T[1:], n)[3]  # open: a half-edge without a twin
    assert not twins(np.vstack([T, T[:1]]), n)[3]  # a copy


@pytest.mark.parametrize("split", [False, True])
def test_local_density_equals_the_sparse_averaging(split, monkeypatch):
    if split:  # the averagings over many ranges in threads, as on a large mesh
        monkeypatch.setattr(parallel, "MIN_ITEMS", 7)
        monkeypatch.setattr(parallel, "usable_cores", lambda: 3)
    mesh = working(noisy_sphere(6))
    mesh.L[: mesh.nv] *= np.linspace(0.7, 1.4, mesh.nv)
    edges = levels._edges(mesh)
    P, L, nv = mesh.P, mesh.L, mesh.nv
    r = np.linalg.norm(P[edges[:, 0]] - P[edges[:, 1]], axis=1) / L[edges].mean(axis=1)
    valence = np.bincount(edges.ravel(), minlength=nv).astype(np.float64)
    rho = np.bincount(edges.ravel(), weights=np.repeat(r, 2), minlength=nv) / np.maximum(valence, 1)
    ends = np.r_[edges[:, 0], edges[:, 1]], np.r_[edges[:, 1], edges[:, 0]]
    neighbours = sp.csr_matrix((np.ones(2 * len(edges)), ends), shape=(nv, nv))
    for _ in range(levels.DENSITY_STEPS):
        rho = (rho + neighbours @ rho) / (1 + valence)
    assert np.array_equal(levels._local_density(mesh), np.clip(rho, 0.7, 1.4))


def test_many_hinted_queries_sorted_by_hint_get_the_plain_answers():
    blob = random_closed_surface(1500, seed=11)
    q = queries(blob, 2 * MIN_SORTED, 0.01, seed=12)
    loc = Locator(blob)
    plain = loc.closest(q)
    hint = np.random.default_rng(13).integers(-1, blob.n_triangles, len(q))
    ids = np.where(np.arange(len(q)) % 3 == 0, 1, 2)
    for got, want in ((loc.closest(q, hint=hint), plain), (loc.closest(q, ids=ids, hint=hint), loc.closest(q, ids=ids))):
        for a, b in zip((got.points, got.triangle, got.bary, got.distance), (want.points, want.triangle, want.bary, want.distance)):
            np.testing.assert_array_equal(a, b)
    d, _ = brute_force_distance(q[:400], blob.points, blob.triangles)
    np.testing.assert_allclose(plain.distance[:400], d, atol=1e-12)


@pytest.mark.parametrize("offset", [0, 2**20])
def test_queries_sorted_by_entity_and_hint_get_the_plain_answers(offset):
    """Four entities (ids from `offset` up: beyond 2^20 they are ranked first), one without any hint, one
    with all; each answer equals that of the unsorted search (each query searched alone)."""
    blob = random_closed_surface(1500, seed=21)
    z = blob.points[blob.triangles].mean(axis=1)[:, 2]
    ids = (offset + np.digitize(z, np.quantile(z, [0.25, 0.5, 0.75]))).astype(np.int64)
    surface = Surface(blob.points, blob.triangles, ids)
    q = queries(blob, 3 * MIN_SORTED, 0.01, seed=22)
    rng = np.random.default_rng(23)
    qid = offset + rng.integers(0, 4, len(q))
    hint = rng.integers(-1, blob.n_triangles, len(q))
    hint[qid == offset] = -1
    hint[qid == offset + 1] = np.flatnonzero(ids == offset + 1)[0]
    loc = Locator(surface)
    got = loc.closest(q, ids=qid, hint=hint)
    assert len(q) >= MIN_SORTED  # the sorted path
    d2, tri, bary = loc._search(np.ascontiguousarray(q), qid, np.where(ids[np.maximum(hint, 0)] == qid, hint, -1))
    np.testing.assert_array_equal(got.triangle, tri)
    np.testing.assert_array_equal(got.bary, bary)
    np.testing.assert_array_equal(got.distance, np.sqrt(d2))
    np.testing.assert_array_equal(got.points, loc.closest(q, ids=qid).points)
    assert (ids[got.triangle] == qid).all()


@pytest.mark.parametrize("n", [500, 3 * MIN_SORTED])
def test_search_entity_by_entity_equals_one_grid_of_all(n):
    """The whole surface searched in the entities' grids (a query between two entities, ties, no hints)
    answers as the grid of all triangles, down to the triangle and its coordinates."""
    blob = random_closed_surface(1500, seed=24)
    z = blob.points[blob.triangles].mean(axis=1)[:, 2]
    surface = Surface(blob.points, blob.triangles, (1 + np.digitize(z, np.quantile(z, [0.3, 0.6]))).astype(np.int32))
    q = np.vstack([queries(blob, n, 0.05, seed=25), blob.points[blob.triangles[:20]].mean(axis=1), blob.points[:20]])
    hint = np.random.default_rng(26).integers(-1, blob.n_triangles, len(q))
    loc = Locator(surface)
    for h in (None, hint):
        got, want = loc.closest(q, hint=h, by_entity=True), loc.closest(q, hint=h)
        for a, b in zip((got.points, got.triangle, got.bary, got.distance), (want.points, want.triangle, want.bary, want.distance)):
            np.testing.assert_array_equal(a, b)
    assert None in loc._groups and len(loc._groups) == 4


def test_grids_prepared_in_the_background_equal_those_built_on_demand():
    blob = random_closed_surface(1500, seed=27)
    z = blob.points[blob.triangles].mean(axis=1)[:, 2]
    surface = Surface(blob.points, blob.triangles, (1 + (z > np.median(z))).astype(np.int32))
    q, ids = queries(blob, 300, 0.05, seed=28), 1 + np.arange(300) % 2
    prepared, plain = Locator(surface), Locator(surface)
    prepared.prepare()
    got, want = prepared.closest(q, ids=ids), plain.closest(q, ids=ids)
    assert prepared._building is None and sorted(prepared._groups) == [1, 2] == sorted(plain._groups)
    for e in (1, 2):
        for a, b in zip(prepared._groups[e], plain._groups[e]):
            for name in ("index", "entry_index", "entry_centroid", "entry_radii", "start", "origin", "dims"):
                assert np.array_equal(getattr(a, name), getattr(b, name)), name
            assert a.h == b.h and a.radius == b.radius
    np.testing.assert_array_equal(got.points, want.points)
    np.testing.assert_array_equal(got.triangle, want.triangle)
    with pytest.raises(ValueError, match="no triangle with entity id 3"):
        prepared.closest(q, ids=np.full(len(q), 3))


def test_compact_equals_the_indexed_renumbering():
    mesh = working(noisy_sphere(7))
    collapse_pass(*mesh.collapse_args(), 1.2, 1e9, -1.0, 3, 12, 0.0)  # dead vertices and triangles to drop
    nv, nt = mesh.nv, mesh.nt
    assert not mesh.TA[:nt].all() and not mesh.VA[:nv].all()
    vkeep, tkeep = np.flatnonzero(mesh.VA[:nv]), np.flatnonzero(mesh.TA[:nt])
    vmap, tmap = np.full(nv, -1), np.full(nt, -1)
    vmap[vkeep], tmap[tkeep] = np.arange(len(vkeep)), np.arange(len(tkeep))
    O = mesh.O[(3 * tkeep[:, None] + np.arange(3)).ravel()]
    want = dict(O=3 * tmap[O // 3] + O % 3, VH=3 * tmap[mesh.VH[vkeep] // 3] + mesh.VH[vkeep] % 3,
                T=vmap[mesh.T[tkeep]], TID=mesh.TID[tkeep], P=mesh.P[vkeep], L=mesh.L[vkeep], VF=mesh.VF[vkeep],
                VAL=mesh.VAL[vkeep], RT=mesh.RT[vkeep])
    mesh.compact()
    assert mesh.nv == len(vkeep) and mesh.nt == len(tkeep) and mesh.TA.all() and mesh.VA.all()
    for name, value in want.items():
        got = getattr(mesh, name)
        assert got.dtype == value.dtype and np.array_equal(got, value), name


def test_planes_bound_the_distance_to_their_triangles():
    blob = random_closed_surface(300, seed=14)
    loc = Locator(blob)
    q = queries(blob, 200, 0.2, seed=15)
    plane = loc._plane
    for t in range(0, blob.n_triangles, 7):
        d, _ = brute_force_distance(q, blob.points, blob.triangles[t: t + 1])
        bound = np.abs(q @ plane[t, :3] - plane[t, 3]) - plane[t, 4]
        assert (bound <= d + 1e-12).all()


def test_counting_sort_of_hints_is_the_stable_argsort():
    from vascfem.geometry.topology import stable_order

    key = np.random.default_rng(16).integers(-1, 500, 5000)
    assert np.array_equal(stable_order(key + 1, 501), np.argsort(key, kind="stable"))
