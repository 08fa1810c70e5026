from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vascfem.centerlines import tube
from vascfem.centerlines.compute import Centerlines
from vascfem.centerlines.tube import tube_function


def line(points, radius):
    points = np.asarray(points, dtype=float)
    return Centerlines(points, np.asarray(radius, dtype=float), [np.arange(len(points))])


def test_reference_check_value_to_1e9():
    # REFERENCE.md §2: (0,0,0) r=1 to (10,0,0) r=4, x=(5,3,0) -> τ 0.5824, c 5.824, r 2.747, F 2.1319
    result = tube_function([[5.0, 3.0, 0.0]], line([[0, 0, 0], [10, 0, 0]], [1, 4]))
    tau = Fraction(10 * 5 + 1 * 3, 10**2 - 3**2)
    c, r = 10 * tau, 1 + 3 * tau
    f = (5 - c) ** 2 + 9 - r**2
    assert result.tau[0] == pytest.approx(float(tau), abs=1e-9)
    assert result.closest[0] == pytest.approx([float(c), 0, 0], abs=1e-9)
    assert result.radius[0] == pytest.approx(float(r), abs=1e-9)
    assert result.value[0] == pytest.approx(float(f), abs=1e-9)
    assert (round(result.tau[0], 4), round(result.radius[0], 3), round(result.value[0], 4)) == (0.5824, 2.747, 2.1319)
    assert result.distance[0] == pytest.approx(np.hypot(5 - float(c), 3), abs=1e-9)


def test_cylinder_distance_and_radius_equal_the_radius():
    rng = np.random.default_rng(1)
    z = np.linspace(0, 10, 41)
    cl = line(np.column_stack([0 * z, 0 * z, z]), np.full(41, 1.5))
    theta, height = rng.uniform(0, 2 * np.pi, 500), rng.uniform(0.5, 9.5, 500)
    x = np.column_stack([1.5 * np.cos(theta), 1.5 * np.sin(theta), height])
    result = tube_function(x, cl)
    np.testing.assert_allclose(result.distance, 1.5, atol=1e-9)
    np.testing.assert_allclose(result.radius, 1.5, atol=1e-9)
    np.testing.assert_allclose(result.value, 0.0, atol=1e-9)
    np.testing.assert_allclose(result.closest[:, 2], height, atol=1e-9)


def test_cone_distance_and_radius_equal_the_tangent_sphere_radius():
    # cone with apex at 0, half-angle a; inscribed spheres on the axis at z have r = z·sin a and touch
    # the cone at height z·cos²a: the known radius at a wall point of height h is h·sin a / cos²a
    a = np.radians(20)
    z = np.linspace(2, 20, 37)
    cl = line(np.column_stack([0 * z, 0 * z, z]), z * np.sin(a))
    rng = np.random.default_rng(2)
    h, theta = rng.uniform(3, 17, 300), rng.uniform(0, 2 * np.pi, 300)
    rho = h * np.tan(a)
    x = np.column_stack([rho * np.cos(theta), rho * np.sin(theta), h])
    known = h * np.sin(a) / np.cos(a) ** 2
    result = tube_function(x, cl)
    np.testing.assert_allclose(result.radius, known, rtol=1e-9)
    np.testing.assert_allclose(result.distance, known, rtol=1e-9)
    np.testing.assert_allclose(result.value, 0.0, atol=1e-9)


def test_nested_spheres_take_the_better_endpoint():
    # |Δp|² = 1 ≤ Δr² = 16: one sphere inside the other; F is concave in τ, the minimum is an endpoint
    cl = line([[0, 0, 0], [1, 0, 0]], [5, 1])
    result = tube_function([[10, 0, 0], [-3, 0, 0], [0.5, 7, 0]], cl)
    np.testing.assert_array_equal(result.tau, [0.0, 0.0, 0.0])
    np.testing.assert_allclose(result.value, [100 - 25, 9 - 25, 49.25 - 25])
    reverse = tube_function([[10, 0, 0]], line([[1, 0, 0], [0, 0, 0]], [1, 5]))
    assert reverse.tau[0] == 1.0 and reverse.value[0] == pytest.approx(75.0)


coordinate = st.floats(-10, 10, allow_nan=False)
radius = st.floats(0.01, 6, allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(st.tuples(*[coordinate] * 3), radius, st.tuples(*[coordinate] * 3), radius, st.tuples(*[coordinate] * 3))
def test_tau_in_unit_interval_and_value_is_the_true_minimum(p0, r0, p1, r1, x):
    p0, p1, x = np.array(p0), np.array(p1), np.array(x)
    result = tube_function([x], line([p0, p1], [r0, r1]))
    tau = np.linspace(0, 1, 2001)
    sampled = (((x - (p0 + tau[:, None] * (p1 - p0))) ** 2).sum(1) - (r0 + tau * (r1 - r0)) ** 2)
    curvature = abs((p1 - p0) @ (p1 - p0) - (r1 - r0) ** 2)
    assert 0.0 <= result.tau[0] <= 1.0
    assert result.value[0] <= sampled.min() + 1e-9 * (1 + abs(sampled.min()))
    assert result.value[0] >= sampled.min() - curvature * (1 / 2000) ** 2 - 1e-9 * (1 + abs(sampled.min()))
    c = p0 + result.tau[0] * (p1 - p0)
    r = r0 + result.tau[0] * (r1 - r0)
    assert result.value[0] == pytest.approx(((x - c) ** 2).sum() - r**2, abs=1e-9)


@pytest.mark.parametrize("parallel_from", [1, 10**9])
def test_pruned_minimum_equals_exhaustive_minimum_over_many_lines(monkeypatch, parallel_from):
    monkeypatch.setattr(tube, "PARALLEL_MIN_POINTS", parallel_from)
    rng = np.random.default_rng(3)
    polylines, radii = [], []
    for _ in range(5):
        steps = rng.normal(size=(120, 3)) * 0.3 + [0.4, 0, 0]
        polylines.append(rng.uniform(-5, 5, 3) + np.cumsum(steps, axis=0))
        radii.append(rng.uniform(0.2, 2.0, 120))
    cl = Centerlines.from_polylines(polylines, radii)
    x = rng.uniform(-10, 60, (400, 3)) * [1, 0.3, 0.3]
    result = tube_function(x, cl)
    seg = np.concatenate([np.stack([line[:-1], line[1:]], 1) for line in cl.lines])
    p0, p1, r0, r1 = cl.points[seg[:, 0]], cl.points[seg[:, 1]], cl.radius[seg[:, 0]], cl.radius[seg[:, 1]]
    dp, dr = p1 - p0, r1 - r0
    denom = (dp**2).sum(1) - dr**2
    tau = np.clip((np.einsum("sj,nsj->ns", dp, x[:, None] - p0) + r0 * dr) / denom, 0, 1)
    tau = np.where(denom > 0, tau, np.nan)
    f = lambda t: ((x[:, None] - (p0 + t[..., None] * dp)) ** 2).sum(-1) - (r0 + t * dr) ** 2  # noqa: E731
    candidates = np.fmin(np.fmin(f(np.nan_to_num(tau, nan=0.0)), f(np.zeros_like(tau))), f(np.ones_like(tau)))
    np.testing.assert_allclose(result.value, candidates.min(axis=1), atol=1e-9)
    assert (result.value <= candidates[np.arange(len(x)), result.segment] + 1e-9).all()


def test_no_segment_is_an_error():
    with pytest.raises(ValueError, match="at least one segment"):
        tube_function([[0, 0, 0]], Centerlines(np.zeros((1, 3)), np.ones(1), [np.array([0])]))
