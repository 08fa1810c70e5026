"""The locator: exact closest points (checked against brute force), id restriction, interpolation."""

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from vascfem.geometry.locator import Locator
from vascfem.model import Surface


def random_closed_surface(n=400, seed=0):
    """A closed triangulated blob: the convex hull of points on a sphere, radially warped."""
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(n, 3))
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    tri = ConvexHull(x).simplices
    x *= (1.0 + 0.3 * np.sin(3 * x[:, :1]))  # not convex any more
    ids = np.where(x[tri].mean(axis=1)[:, 2] > 0.2, 2, 1)
    return Surface(x * [1.0, 2.0, 0.5], tri, ids)


def brute_force_distance(q, points, triangles):
    """Return the distance from each query to the nearest triangle: plane projection or nearest edge."""
    a, b, c = (points[triangles[:, k]][None] for k in range(3))
    p = q[:, None]
    n = np.cross(b - a, c - a)
    n /= np.linalg.norm(n, axis=2, keepdims=True)
    h = np.einsum("qtd,qtd->qt", p - a, n)
    f = p - h[..., None] * n
    inside = np.ones(h.shape, bool)
    for u, v in ((a, b), (b, c), (c, a)):
        inside &= np.einsum("qtd,qtd->qt", np.cross(v - u, f - u), n) >= 0

    def segment(u, v):
        t = np.clip(np.einsum("qtd,qtd->qt", p - u, v - u) / np.einsum("qtd,qtd->qt", v - u, v - u), 0, 1)
        return np.linalg.norm(p - (u + t[..., None] * (v - u)), axis=2)

    d = np.minimum(np.minimum(segment(a, b), segment(b, c)), segment(c, a))
    d = np.where(inside, np.abs(h), d)
    return d.min(axis=1), d.argmin(axis=1)


@pytest.fixture(scope="module")
def blob():
    return random_closed_surface()


def queries(surface, n, spread, seed=1):
    rng = np.random.default_rng(seed)
    t = rng.integers(0, surface.n_triangles, n)
    w = rng.dirichlet([1, 1, 1], n)
    x = np.einsum("kj,kjd->kd", w, surface.points[surface.triangles[t]])
    return x + rng.normal(scale=spread, size=(n, 3))


@pytest.mark.parametrize("spread", [0.0, 0.02, 0.3, 3.0])
def test_closest_matches_brute_force(blob, spread):
    q = queries(blob, 300, spread)
    c = Locator(blob).closest(q)
    d, _ = brute_force_distance(q, blob.points, blob.triangles)
    np.testing.assert_allclose(c.distance, d, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(c.points - q, axis=1), c.distance, atol=1e-12)
    assert (c.bary >= -1e-15).all() and np.allclose(c.bary.sum(axis=1), 1)
    on_triangle = np.einsum("kj,kjd->kd", c.bary, blob.points[blob.triangles[c.triangle]])
    np.testing.assert_allclose(on_triangle, c.points, atol=1e-14)


def test_points_on_the_surface_are_their_own_closest_points(blob):
    q = queries(blob, 200, 0.0)
    c = Locator(blob).closest(q)
    assert c.distance.max() < 1e-12
    np.testing.assert_allclose(c.points, q, atol=1e-12)


def test_id_restriction_searches_only_that_entity(blob):
    q = queries(blob, 300, 0.1, seed=3)
    want = np.where(np.arange(300) % 2 == 0, 1, 2)
    c = Locator(blob).closest(q, ids=want)
    assert (blob.ids[c.triangle] == want).all()
    for value in (1, 2):
        sel = want == value
        sub = blob.triangles[blob.ids == value]
        d, _ = brute_force_distance(q[sel], blob.points, sub)
        np.testing.assert_allclose(c.distance[sel], d, atol=1e-12)


def test_unknown_id_is_refused(blob):
    with pytest.raises(ValueError, match="entity id 7"):
        Locator(blob).closest(np.zeros((1, 3)), ids=[7])


def test_interpolation_reproduces_linear_fields(blob):
    q = queries(blob, 200, 0.05, seed=4)
    loc = Locator(blob)
    c = loc.closest(q)
    field = blob.points @ np.array([1.0, -2.0, 0.5]) + 3.0
    np.testing.assert_allclose(loc.interpolate(field, c), c.points @ np.array([1.0, -2.0, 0.5]) + 3.0, atol=1e-12)
    vectors = loc.interpolate(blob.points, c)
    np.testing.assert_allclose(vectors, c.points, atol=1e-12)


def test_mixed_triangle_sizes_and_degenerate_triangles():
    """A fan of a few huge triangles next to tiny ones, plus a zero-area triangle: still exact."""
    rng = np.random.default_rng(5)
    small = random_closed_surface(200, seed=6)
    big_pts = np.array([[0, 0, 3.0], [40, 0, 3], [0, 40, 3], [40, 40, 3], [1, 1, 3], [2, 2, 3]])
    pts = np.vstack([small.points, big_pts])
    o = len(small.points)
    tri = np.vstack([small.triangles, [[o, o + 1, o + 2], [o + 1, o + 3, o + 2], [o, o + 4, o + 5]]])
    s = Surface(pts, tri)
    q = np.vstack([queries(s, 200, 0.05, seed=7), rng.uniform(-5, 45, size=(100, 3))])
    c = Locator(s).closest(q)
    d, _ = brute_force_distance(q, pts, tri[:-1])
    np.testing.assert_allclose(c.distance, np.minimum(d, c.distance), atol=1e-12)
    np.testing.assert_allclose(c.distance, d, atol=1e-12)


def test_hints_change_nothing_but_speed(blob):
    q = queries(blob, 300, 0.05, seed=8)
    loc = Locator(blob)
    plain = loc.closest(q)
    hint = np.random.default_rng(9).integers(-1, blob.n_triangles, len(q))
    hinted = loc.closest(q, hint=hint)
    np.testing.assert_array_equal(hinted.triangle, plain.triangle)
    np.testing.assert_allclose(hinted.distance, plain.distance, atol=0)
    ids = np.where(np.arange(len(q)) % 2 == 0, 1, 2)
    np.testing.assert_array_equal(loc.closest(q, ids=ids, hint=hint).triangle, loc.closest(q, ids=ids).triangle)
