"""Queries split over threads (`vascfem.geometry.parallel`) answer exactly as in one range: the locator's
closest points (with and without hints and ids) and the rays' first hits, on a real surface, split into
many small ranges against one range."""

import numpy as np
import pytest

from vascfem.geometry import parallel
from vascfem.geometry.intersections import first_hits
from vascfem.geometry.locator import Locator
from vascfem.model import Surface
from vascfem.surface.io import read_surface
from conftest import DATA
from test_locator import random_closed_surface


@pytest.fixture(scope="module")
def surface():
    """The carotid bifurcation (a blob when the shared data is absent), ids 1 and 2 by height."""
    path = DATA / "carotid_bifurcation.stl"
    s = read_surface(path) if path.is_file() else random_closed_surface(2000, seed=3)
    z = s.points[s.triangles].mean(axis=1)[:, 2]
    return Surface(s.points, s.triangles, np.where(z > np.median(z), 2, 1).astype(np.int32))


def test_ranges_cover_and_respect_the_minimum():
    assert parallel.ranges(10, min_items=4, threads=2) == [(0, 5), (5, 10)]
    assert parallel.ranges(7, min_items=4, threads=2) == [(0, 7)]
    assert parallel.ranges(0, min_items=4, threads=2) == [(0, 0)]
    parts = parallel.ranges(1001, min_items=1, threads=3)
    assert parts[0][0] == 0 and parts[-1][1] == 1001 and all(a[1] == b[0] for a, b in zip(parts, parts[1:]))


def test_run_ranges_returns_in_range_order(monkeypatch):
    monkeypatch.setattr(parallel, "usable_cores", lambda: 4)
    monkeypatch.setattr(parallel, "MIN_ITEMS", 1)
    assert parallel.run_ranges(lambda lo, hi: (lo, hi), 8) == [(0, 2), (2, 4), (4, 6), (6, 8)]


def _both(monkeypatch, run):
    """Return run() with one range, then with ranges of 7 items over 3 threads."""
    monkeypatch.setattr(parallel, "MIN_ITEMS", 10**12)
    one = run()
    monkeypatch.setattr(parallel, "MIN_ITEMS", 7)
    monkeypatch.setattr(parallel, "usable_cores", lambda: 3)
    return one, run()


def test_closest_points_split_equal_one_range(surface, monkeypatch):
    rng = np.random.default_rng(0)
    scale = np.ptp(surface.points, axis=0).max()
    q = surface.points[rng.integers(0, surface.n_points, 500)] + rng.normal(scale=0.01 * scale, size=(500, 3))
    ids = rng.integers(1, 3, len(q))
    hint = rng.integers(-1, surface.n_triangles, len(q))

    def run():
        loc = Locator(surface)
        return [loc.closest(q), loc.closest(q, hint=hint), loc.closest(q, ids=ids, hint=hint)]

    one, split = _both(monkeypatch, run)
    for a, b in zip(one, split):
        assert np.array_equal(a.triangle, b.triangle)
        assert np.array_equal(a.bary, b.bary) and np.array_equal(a.distance, b.distance)


def test_first_hits_split_equal_one_range(surface, monkeypatch):
    rng = np.random.default_rng(1)
    k = 400
    start = rng.integers(0, surface.n_points, k)
    d = rng.normal(size=(k, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    length = np.full(k, np.ptp(surface.points, axis=0).max())

    one, split = _both(monkeypatch, lambda: first_hits(surface.points, surface.triangles, surface.points[start], d,
                                                       start, length))
    assert np.isfinite(one).sum() > k // 4
    assert np.array_equal(one, split)


def test_self_intersections_split_at_cells_equal_one_range(monkeypatch):
    from vascfem.geometry.intersections import self_intersections

    a, b = random_closed_surface(600, seed=4), random_closed_surface(600, seed=5)
    both = Surface(np.vstack([a.points, b.points + 0.3]), np.vstack([a.triangles, b.triangles + a.n_points]))
    one, split = _both(monkeypatch, lambda: self_intersections(both))
    assert len(one) > 50 and np.array_equal(one, split)


def test_in_background_gives_the_result_on_one_core_and_on_two(monkeypatch):
    import threading

    assert parallel.in_background(lambda a, b: a + b, 2, 3).result() == 5
    monkeypatch.setattr(parallel, "usable_cores", lambda: 1)
    done = parallel.in_background(threading.current_thread)
    assert done.done() and done.result() is threading.current_thread()


def test_a_forked_child_makes_its_own_pool(monkeypatch):
    import os

    monkeypatch.setattr(parallel, "MIN_ITEMS", 1)
    monkeypatch.setattr(parallel, "usable_cores", lambda: 2)
    assert parallel.run_ranges(lambda lo, hi: hi - lo, 4) == [2, 2]  # the parent's pool exists now
    pid = os.fork()
    if pid == 0:  # the child: a split run must not wait for the parent's threads (killed after 20 s if it does)
        import signal

        signal.alarm(20)
        os._exit(0 if parallel.run_ranges(lambda lo, hi: hi - lo, 4) == [2, 2] else 1)
    _, status = os.waitpid(pid, 0)
    assert os.WIFEXITED(status) and os.WEXITSTATUS(status) == 0



def test_box_grid_kernels_equal_the_numpy_construction(surface):
    """The compiled grid (boxes, cell spans, entries, radix order) is the numpy construction it replaced:
    p.min/max over the corners, the cell doubled while too many entries, entries by np.repeat in x-, y-,
    z-order, a stable argsort by key."""
    from vascfem.geometry.intersections import MAX_ENTRIES_PER_TRIANGLE, box_grid
    from vascfem.geometry.topology import stable_order

    p = surface.points[surface.triangles]
    lo, hi = p.min(axis=1), p.max(axis=1)
    origin = lo.min(axis=0)
    cell = max(float(np.quantile((hi - lo).max(axis=1), 0.9)), 1e-300)
    while True:
        first = np.floor((lo - origin) / cell).astype(np.int64)
        span = np.floor((hi - origin) / cell).astype(np.int64) - first + 1
        per = span.prod(axis=1)
        if per.sum() <= MAX_ENTRIES_PER_TRIANGLE * len(lo):
            break
        cell *= 2.0
    shape = (first + span).max(axis=0)
    owner = np.repeat(np.arange(len(lo)), per)
    rank = np.arange(len(owner)) - np.repeat(np.cumsum(per) - per, per)
    sy, sz = span[owner, 1], span[owner, 2]
    keys = ((first[owner, 0] + rank // (sy * sz)) * shape[1] + first[owner, 1] + (rank // sz) % sy) * shape[2] \
        + first[owner, 2] + rank % sz
    order = np.argsort(keys, kind="stable")
    assert per.max() > 1  # boxes across several cells are covered
    grid = box_grid(surface.points, surface.triangles)
    assert grid.cell == cell
    for got, want in zip(grid, (lo, hi, keys[order], owner[order], shape, origin)):
        np.testing.assert_array_equal(got, want)
    rng = np.random.default_rng(3)
    for top in (1, 7, 2 ** 20, 2 ** 20 + 1, 2 ** 35):  # one pass up to 2^20, two above
        k = rng.integers(0, top, 50_000)
        np.testing.assert_array_equal(stable_order(k, top), np.argsort(k, kind="stable"))
