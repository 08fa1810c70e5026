"""Openings: rims, centres, outward normals, radii, areas and cap ids, on exact shapes and real vessels."""

import numpy as np
import pytest

from vascfem.errors import BadInputError
from vascfem.model import Surface
from vascfem.surface.openings import assign_caps, find_openings
from vascfem.surface.io import read_surface
from vascfem.geometry.topology import boundary_loops, signed_volume


def frustum(n=16, r0=2.0, r1=1.0, height=3.0, rings=4, center=(0.0, 0.0, 0.0)):
    """Return an open, outward polygonal frustum along +z: radius r0 at z=0 to r1 at z=height."""
    theta = 2 * np.pi * np.arange(n) / n
    z = np.linspace(0.0, height, rings)
    r = np.linspace(r0, r1, rings)
    pts = np.stack([np.outer(r, np.cos(theta)), np.outer(r, np.sin(theta)), np.repeat(z[:, None], n, 1)], -1)
    i = np.arange(n)
    j = np.arange(rings - 1)[:, None] * n
    a, b = j + i, j + (i + 1) % n
    tris = np.concatenate([np.stack([a, b, b + n], -1), np.stack([a, b + n, a + n], -1)], 1).reshape(-1, 3)
    return Surface(pts.reshape(-1, 3) + np.asarray(center), tris)


def polygon_area(n, r):
    return 0.5 * n * r * r * np.sin(2 * np.pi / n)


def fans_closed_volume(surface: Surface) -> float:
    """Return the signed volume of the surface with each boundary loop closed by a fan to its mean."""
    loops = boundary_loops(surface.triangles)
    centres = np.array([surface.points[l].mean(axis=0) for l in loops]).reshape(-1, 3)
    fans = [np.stack([np.roll(l, -1), l, np.full(len(l), surface.n_points + k)], 1) for k, l in enumerate(loops)]
    return signed_volume(np.concatenate([surface.points, centres]), np.concatenate([surface.triangles] + fans))


def outward(surface: Surface) -> Surface:
    """Return the surface with every triangle flipped when it encloses a negative volume (inward file)."""
    if fans_closed_volume(surface) < 0:
        return Surface(surface.points, surface.triangles[:, ::-1], surface.ids)
    return surface


def test_frustum_openings_exact():
    s = frustum(n=16, r0=2.0, r1=1.0, height=3.0)
    ops = find_openings(s)
    assert len(ops) == 2
    big, small = ops
    assert np.allclose(big.center, [0, 0, 0]) and np.allclose(small.center, [0, 0, 3])
    assert np.isclose(big.radius, 2.0) and np.isclose(small.radius, 1.0)
    assert np.allclose(big.normal, [0, 0, -1]) and np.allclose(small.normal, [0, 0, 1])
    assert np.isclose(big.area, polygon_area(16, 2.0)) and np.isclose(small.area, polygon_area(16, 1.0))
    assert sorted(big.rim.tolist()) == list(range(16))
    # the rim follows the wall winding: consecutive rim vertices are a boundary half-edge of a triangle
    half = {tuple(e) for t in s.triangles for e in zip(t, np.roll(t, -1))}
    assert all((a, b) in half for a, b in zip(big.rim, np.roll(big.rim, -1)))


def test_order_is_by_area_then_centre_coordinates():
    a = frustum(r0=1.0, r1=1.0, center=(5.0, 0.0, 0.0))
    b = frustum(r0=1.0, r1=1.0, center=(-5.0, 0.0, 0.0))
    c = frustum(r0=1.5, r1=1.5, center=(0.0, 9.0, 0.0))
    parts = [a, b, c]
    offsets = np.cumsum([0] + [p.n_points for p in parts[:-1]])
    s = Surface(np.concatenate([p.points for p in parts]),
                np.concatenate([p.triangles + o for p, o in zip(parts, offsets)]))
    centres = [o.center.round(6).tolist() for o in find_openings(s)]
    assert centres == [[0, 9, 0], [0, 9, 3], [-5, 0, 0], [-5, 0, 3], [5, 0, 0], [5, 0, 3]]


def test_closed_surface_has_no_openings():
    tetrahedron = Surface(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]]),
                          np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]]))
    assert find_openings(tetrahedron) == []


def test_assign_caps_default_inlet_is_largest():
    ops = find_openings(frustum(r0=1.0, r1=2.0))
    caps = assign_caps(ops)
    assert [o.cap_id for o in caps] == [2, 3] and [o.role for o in caps] == ["inlet", "outlet"]
    assert caps[0].area == max(o.area for o in ops)
    assert [o.cap_id for o in ops] == [0, 0]  # the input list is not modified
    assert [o.name for o in caps] == ["inlet", "outlet_1"]


def test_assign_caps_named_inlet_and_bad_index():
    s = frustum(r0=1.0, r1=1.0)
    parts = [s, frustum(r0=2.0, r1=2.0, center=(9.0, 0, 0))]
    two = Surface(np.concatenate([p.points for p in parts]),
                  np.concatenate([parts[0].triangles, parts[1].triangles + s.n_points]))
    ops = find_openings(two)
    caps = assign_caps(ops, inlet=2)
    assert [o.cap_id for o in caps] == [3, 4, 2, 5]
    assert [o.role for o in caps] == ["outlet", "outlet", "inlet", "outlet"]
    for bad in (4, -1):
        with pytest.raises(BadInputError, match="names no opening"):
            assign_caps(ops, inlet=bad)
    assert assign_caps([]) == []


def real_surfaces(manifest):
    """Yield (model, surface entry) for every open/closed clean surface (the raw file is check's job)."""
    for model in manifest.values():
        for entry in model["surfaces"]:
            if not entry["file"].endswith("_raw.stl"):
                yield model, entry


def match_openings(ops, loops, scale):
    """Return, for each manifest loop, the index of the found opening with the nearest centre."""
    centres = np.array([o.center for o in ops])
    return [int(np.argmin(np.linalg.norm(centres - np.asarray(l["center"]) * scale, axis=1))) for l in loops]


@pytest.mark.slow
def test_real_openings_match_manifest(data_dir, manifest):
    for model, entry in real_surfaces(manifest):
        scale = model["scale_to_mm"]
        surface = outward(read_surface(data_dir / entry["file"], scale=scale))
        ops = find_openings(surface)
        loops = entry["stats"]["loops"]
        assert len(ops) == len(loops), entry["file"]
        if not loops:
            continue
        match = match_openings(ops, loops, scale)
        assert sorted(match) == list(range(len(ops))), entry["file"]
        for k, loop in zip(match, loops):
            o, r = ops[k], loop["mean_radius"] * scale
            assert np.linalg.norm(o.center - np.asarray(loop["center"]) * scale) < 0.05 * r, entry["file"]
            assert abs(o.radius - r) < 0.10 * r, entry["file"]
            assert o.normal @ np.asarray(loop["normal_outward"]) > 0.99, entry["file"]
            assert len(o.rim) == loop["n_points"]
        inlet = match[[l.get("role") for l in loops].index("inlet")]
        largest = int(np.argmax([o.area for o in ops]))
        caps = assign_caps(ops) if inlet == largest else assign_caps(ops, inlet=inlet)
        assert caps[inlet].role == "inlet" and caps[inlet].cap_id == 2
        assert sorted(o.cap_id for o in caps) == list(range(2, len(ops) + 2))
        if entry["file"] == "ica_tube.stl":  # its manifest inlet is the smaller end: named explicitly
            assert inlet != largest


def test_touching_loops_refused():
    bowtie = Surface(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0.0]]),
                     np.array([[0, 1, 2], [0, 3, 4]]))
    with pytest.raises(BadInputError, match="vertex 0"):
        find_openings(bowtie)
