"""Capping: closed, manifold, outward, planar caps of good quality sharing the rim, with stable ids."""

import warnings

import gmsh
import numpy as np
import pytest

from test_openings import frustum, match_openings, outward, polygon_area, real_surfaces
from vascfem.surface.capping import cap_openings, mesh_disc
from vascfem.errors import BadInputError, MeshingError
from vascfem.model import WALL_ID, Surface
from vascfem.surface.openings import assign_caps, find_openings
from vascfem.surface.io import read_surface
from vascfem.geometry.topology import edge_valence, signed_volume, triangle_normals


def min_angles(points, triangles):
    """Return the smallest interior angle (degrees) of each triangle."""
    p = points[triangles]
    u, v = np.roll(p, -1, axis=1) - p, np.roll(p, 1, axis=1) - p
    cos = np.einsum("ijk,ijk->ij", u, v) / (np.linalg.norm(u, axis=2) * np.linalg.norm(v, axis=2))
    return np.degrees(np.arccos(np.clip(cos, -1, 1))).min(axis=1)


def max_adjacent_rim_ratio(points, rim):
    """Return the largest length ratio of two consecutive rim edges."""
    e = np.linalg.norm(np.roll(points[rim], -1, axis=0) - points[rim], axis=1)
    return float(np.max(np.maximum(e / np.roll(e, 1), np.roll(e, 1) / e)))


def assert_capped(surface: Surface, capped: Surface, caps) -> dict:
    """Assert everything a capped surface must be; return the min cap angle per cap id."""
    _, _, count = edge_valence(capped.triangles)
    assert np.all(count == 2), "closed and manifold: every edge in exactly two triangles"
    assert signed_volume(capped.points, capped.triangles) > 0, "outward"
    m = surface.n_triangles
    assert np.array_equal(capped.triangles[:m], surface.triangles)
    assert np.all(capped.ids[:m] == WALL_ID)
    assert sorted(set(capped.ids[m:].tolist())) == [o.cap_id for o in sorted(caps, key=lambda o: o.cap_id)]
    angles = {}
    for o in caps:
        tri = capped.triangles[capped.ids == o.cap_id]
        used = np.unique(tri)
        dist = np.abs((capped.points[used] - o.center) @ o.normal)
        assert dist.max() < 1e-9 * o.radius, "planar"
        n = triangle_normals(capped.points, tri)
        assert np.all(n @ o.normal > 0), "cap faces out of the vessel"
        on_wall = used[used < surface.n_points]
        assert sorted(on_wall.tolist()) == sorted(o.rim.tolist()), "the cap shares exactly the rim vertices"
        angles[o.cap_id] = float(min_angles(capped.points, tri).min())
    return angles


def test_frustum_caps_exact_volume():
    s = frustum(n=24, r0=2.0, r1=1.0, height=3.0)
    caps = assign_caps(find_openings(s))
    capped = cap_openings(s, caps)
    angles = assert_capped(s, capped, caps)
    a0, a1 = polygon_area(24, 2.0), polygon_area(24, 1.0)
    assert np.isclose(signed_volume(capped.points, capped.triangles), 3.0 / 3 * (a0 + a1 + np.sqrt(a0 * a1)))
    assert min(angles.values()) > 30
    assert not gmsh.isInitialized()


def test_non_planar_rim_is_flattened_with_warning_and_input_untouched():
    s = frustum(n=20, r0=1.0, r1=1.0, height=3.0)
    top = np.flatnonzero(np.isclose(s.points[:, 2], 3.0))
    s.points[top, 2] += 0.05 * np.cos(2 * np.pi * np.arange(20) / 20 * 3)
    before = s.points.copy()
    caps = assign_caps(find_openings(s))
    messages = []
    capped = cap_openings(s, caps, warn=messages.append)
    assert np.array_equal(s.points, before)
    assert len(messages) == 1 and "moved by up to 0.05 mm (5.0% of the radius)" in messages[0]
    assert_capped(s, capped, caps)
    with pytest.warns(UserWarning, match="not planar"):
        cap_openings(s, caps)


def test_point_data_of_cap_points_is_the_rim_mean():
    s = frustum(n=12, r0=1.0, r1=1.0)
    s.point_data["h"] = s.points[:, 2].copy()
    capped = cap_openings(s, assign_caps(find_openings(s)))
    new = capped.point_data["h"][s.n_points:]
    assert len(capped.point_data["h"]) == capped.n_points
    assert set(np.round(new, 12).tolist()) == {0.0, 3.0}


def test_uncapped_ids_refused():
    s = frustum()
    with pytest.raises(BadInputError, match="assign_caps"):
        cap_openings(s, find_openings(s))


def test_gmsh_failure_is_a_meshing_error_and_gmsh_is_finalized(monkeypatch):
    def fail(dim):
        raise Exception("boom")

    monkeypatch.setattr(gmsh.model.mesh, "generate", fail)
    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1.0]])
    with pytest.raises(MeshingError, match="boom"):
        mesh_disc(square)
    assert not gmsh.isInitialized()


def test_mesh_disc_keeps_every_polygon_edge():
    n = 30
    theta = 2 * np.pi * np.arange(n) / n
    radius = 1.0 + 0.3 * np.cos(3 * theta)
    uv = np.stack([radius * np.cos(theta), radius * np.sin(theta)], 1)
    interior, tri = mesh_disc(uv)
    pts = np.concatenate([uv, interior])
    edges, _, count = edge_valence(tri)
    boundary = {tuple(e) for e in edges[count == 1].tolist()}
    assert boundary == {tuple(sorted((i, (i + 1) % n))) for i in range(n)}
    d1, d2 = pts[tri[:, 1]] - pts[tri[:, 0]], pts[tri[:, 2]] - pts[tri[:, 0]]
    assert np.all(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0] > 0)
    assert min_angles(np.c_[pts, np.zeros(len(pts))], tri).min() > 25


@pytest.mark.slow
def test_real_surfaces_capped(data_dir, manifest):
    report = []
    for model, entry in real_surfaces(manifest):
        scale = model["scale_to_mm"]
        surface = outward(read_surface(data_dir / entry["file"], scale=scale))
        ops = find_openings(surface)
        if not ops:
            assert entry["stats"]["closed"], entry["file"]
            continue
        loops = entry["stats"]["loops"]
        match = match_openings(ops, loops, scale)
        caps = assign_caps(ops, inlet=match[[l.get("role") for l in loops].index("inlet")])
        with warnings.catch_warnings(record=True):
            warnings.simplefilter("always")
            capped = cap_openings(surface, caps)
        angles = assert_capped(surface, capped, caps)
        for o in caps:
            ratio = max_adjacent_rim_ratio(surface.points, o.rim)
            tri = capped.triangles[capped.ids == o.cap_id]
            small = float(np.mean(min_angles(capped.points, tri) < 20))
            report.append(f"{entry['file']} cap {o.cap_id}: min angle {angles[o.cap_id]:.1f}°, "
                          f"{100 * small:.2f}% under 20°, rim edge ratio {ratio:.1f}")
            assert small < 0.02, report[-1]
            if ratio < 8:  # a rim with abrupt edge-length jumps bounds the angles any cap can have
                assert angles[o.cap_id] > 20, report[-1]
    print("\n".join(report))


def test_inside_a_callers_gmsh_session_only_our_model_goes():
    gmsh.initialize(readConfigFiles=False, interruptible=False)
    try:
        gmsh.model.add("callers")
        s = frustum(n=12)
        capped = cap_openings(s, assign_caps(find_openings(s)))
        assert gmsh.isInitialized() and gmsh.model.getCurrent() == "callers"
        assert "vascfem_cap" not in gmsh.model.list()
    finally:
        gmsh.finalize()
    assert np.all(edge_valence(capped.triangles)[2] == 2)


def test_rim_that_cannot_be_flattened_is_refused():
    s = frustum(n=20, r0=1.0, r1=1.0, height=3.0, rings=7)
    top = np.flatnonzero(np.isclose(s.points[:, 2], 3.0))
    s.points[top, 2] += 1.2 * np.cos(2 * np.pi * np.arange(20) / 20 * 2)
    caps = assign_caps(find_openings(s))
    with pytest.raises(BadInputError, match="turns .* wall triangle"):
        cap_openings(s, caps, warn=lambda message: None)


def test_a_rim_crossing_itself_in_its_plane_is_refused_before_gmsh():
    # found by the long fuzz run: gmsh looped forever on such a rim (a notch from missing triangles)
    from vascfem.surface.capping import mesh_disc, polygon_crossings

    angle = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    circle = np.stack([np.cos(angle), np.sin(angle)], axis=1)
    assert len(polygon_crossings(circle)) == 0
    bow = circle.copy()
    bow[[5, 25]] = bow[[25, 5]]
    pairs = polygon_crossings(bow)
    assert len(pairs) > 0 and all(5 in (i, j, i + 1, j + 1) or 25 in (i, j, i + 1, j + 1) for i, j in pairs)
    with pytest.raises(BadInputError, match="crosses itself in its cap plane"):
        mesh_disc(bow, label="cap 2")
    interior, triangles = mesh_disc(circle)
    assert len(triangles) > 38
