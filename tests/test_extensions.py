"""Flow extensions: a tube grown out of each end, its section turning into a circle, the caps moved to its end.

The carotid (scale 1000) is extended by 5 R at every end; a hooked tube whose outlet faces its own
inlet segment 3.5 R away is the extension that would run into the vessel.
"""

import json
from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial import cKDTree

from test_pipeline import gmsh_check
from vascfem.app.cli import main
from vascfem.centerlines.compute import points_inside, voronoi_graph
from vascfem.centerlines.io import read_centerlines
from vascfem.errors import BadInputError
from vascfem.geometry.intersections import self_intersections
from vascfem.geometry.topology import boundary_loops, edge_valence
from vascfem.model import Surface
from vascfem.pipeline import run_pipeline
from vascfem.surface import extensions
from vascfem.surface import io as surface_io
from vascfem.surface.openings import assign_caps, carry_caps, find_openings
from verification.centerline_fit import arc_median, distance_to_polyline

F = 5.0
FAST = dict(rel=0.5, boundary_layer=1, order=1)


@pytest.fixture(scope="module")
def carotid_path(data_dir):
    return data_dir / "carotid_bifurcation.stl"


@pytest.fixture(scope="module")
def plain(carotid_path):
    return run_pipeline(carotid_path, until="openings", scale=1000)


@pytest.fixture(scope="module")
def extended(carotid_path):
    return run_pipeline(carotid_path, until="volume", scale=1000, flow_extension_inlet=F, flow_extension_outlet=F,
                        **FAST)


def test_new_caps_lie_F_radii_out_along_the_old_normals_with_the_old_ids_and_names(plain, extended):
    assert [(o.cap_id, o.name) for o in extended.openings] == [(o.cap_id, o.name) for o in plain.openings]
    assert extended.facet_names == plain.facet_names
    for old, new in zip(plain.openings, extended.openings):
        offset = new.center - old.center
        axial = offset @ old.normal
        assert axial == pytest.approx(F * old.radius, rel=0.05), old.name
        assert np.linalg.norm(offset - axial * old.normal) < 0.05 * F * old.radius, old.name
        assert new.normal @ old.normal > 0.999
    assert len(extended.warnings) - len(plain.warnings) == len(plain.openings)
    for o in plain.openings:  # each extension named in a warning: end, length, radius
        assert any(f"flow extension at the {o.name} " in w and f"radius {o.radius:.4g} mm" in w
                   and f"{F * o.radius:.4g} mm" in w for w in extended.warnings)


def test_new_caps_of_the_remeshed_surface_are_circles_F_radii_out(plain, extended):
    """The remeshed rims lie on the chords of the last ring, 1 − cos(π/n) inside its circle at most: 0.24-0.40%
    apart on the carotid's 32- and 36-point rings of MIN_RING = 24, 0.05-0.09% on the 64- and 72-point ones."""
    surface = extended.surface
    for old, new in zip(plain.openings, extended.openings):
        cap = surface.triangles[surface.ids == new.cap_id]
        loops = boundary_loops(cap)
        assert len(loops) == 1
        centre = cap_centroid(surface.points, cap)
        r = np.linalg.norm(surface.points[loops[0]] - centre, axis=1)
        assert np.ptp(r) / r.mean() <= 0.005, new.name
        assert r.mean() == pytest.approx(old.radius, rel=0.005)
        assert np.linalg.norm(centre - (old.center + F * old.radius * old.normal)) < 0.05 * F * old.radius, new.name


def cap_centroid(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Return the area-weighted centroid of the triangles (a flat disc's centre, however its rim is sampled)."""
    p = points[triangles]
    area = np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    return (area[:, None] * p.mean(axis=1)).sum(axis=0) / area.sum()


def test_no_self_intersection(extended):
    assert len(self_intersections(extended.reference)) == 0
    assert len(self_intersections(extended.capped)) == 0
    assert len(self_intersections(extended.surface)) == 0


def test_centerlines_reach_the_new_caps(plain, extended):
    cl = extended.centerlines
    ends = np.array([cl.points[line[i]] for line in cl.lines for i in (0, -1)])
    for old, new in zip(plain.openings, extended.openings):
        assert np.linalg.norm(ends - new.center, axis=1).min() < 0.05 * old.radius, new.name
        beyond = (cl.points - old.center) @ old.normal
        near_axis = np.linalg.norm(cl.points - old.center - np.outer(beyond, old.normal), axis=1) < old.radius
        assert np.count_nonzero(near_axis & (beyond > 0.5 * old.radius)) >= 10  # sampled along the extension
    inner = np.ones(len(cl.points), dtype=bool)
    inner[[line[i] for line in cl.lines for i in (0, -1)]] = False  # the ends lie on the caps
    assert points_inside(extended.capped, cl.points[inner]).all()


def test_every_voronoi_sphere_of_the_extended_carotid_is_empty(extended):
    """The exact rings make 4% of the tetrahedra flat: 468 of their floating-point circumspheres had surface points up
    to 0.21 of their radius inside, and the emptiness test that dropped those kept 19 less than its 1e-6 deep."""
    centres, radii, _ = voronoi_graph(extended.capped)
    depth = 1 - cKDTree(extended.capped.points).query(centres)[0] / radii
    assert depth.max() < 1e-9
    assert points_inside(extended.capped, centres).all()


def test_centerlines_of_the_extended_carotid_follow_the_extensions_axes_and_vmtks_lines(data_dir, extended):
    """Along each extension past its transition the line is the axis, its radius the circle's (less the chords'
    1 − cos(π/n)); in the vessel it is the plain surface's line, as close to VMTK's as
    `test_computed_centerlines_follow_vmtks` asks."""
    cl = extended.centerlines
    for e in extended.extensions:
        new = next(o for o in extended.openings if o.cap_id == e.cap_id)
        line = min(cl.lines, key=lambda k: np.linalg.norm(cl.points[k[-1]] - new.center))
        x = cl.points[line] - e.center
        s = x @ e.direction
        lateral = np.linalg.norm(x - np.outer(s, e.direction), axis=1)
        on = (s > 0.5 * e.length) & (s < e.length - e.radius) & (lateral < 2 * e.radius)
        assert on.sum() >= 5, e.name
        assert lateral[on].max() < 1e-3 * e.radius, e.name
        np.testing.assert_allclose(cl.radius[line][on], e.radius, rtol=0.01)
    vmtk = read_centerlines(data_dir / "carotid_bifurcation_centerlines.vtp", scale=1000)
    inlet = next(e for e in extended.extensions if e.name == "inlet")
    for line in cl.lines:
        x, r = cl.points[line], cl.radius[line]
        outlet = min(extended.extensions, key=lambda e: np.linalg.norm(e.center + e.length * e.direction - x[-1]))
        arc = np.r_[0, np.cumsum(np.linalg.norm(np.diff(x, axis=0), axis=1))]
        inside = (arc > inlet.length + inlet.radius) & (arc < arc[-1] - outlet.length - outlet.radius)  # the old vessel
        end = x[inside][-1]
        match = min(vmtk.lines, key=lambda v: np.linalg.norm(vmtk.points[v[-1]] - end))
        v, vr = vmtk.points[match], vmtk.radius[match]
        local = vr[cKDTree(v).query(x[inside])[1]]
        assert np.mean(distance_to_polyline(x[inside], v) / local) < 0.15
        assert arc_median(x[inside], r[inside]) / arc_median(v, vr) == pytest.approx(1, abs=0.10)


def test_the_rings_beyond_the_transition_are_exact_circles(plain):
    o = plain.openings[1]
    points, _, _ = extensions.extension_tube(plain.reference, o, o.normal, F * o.radius)
    rings = points.reshape(-1, extensions.ring_size(len(o.rim)), 3)
    x = rings - o.center
    axial = x @ o.normal
    far = axial.mean(axis=1) > (extensions.TRANSITION * F + 0.1) * o.radius
    assert far.sum() > 10
    radial = np.linalg.norm(x[far] - axial[far][..., None] * o.normal, axis=2)
    np.testing.assert_allclose(radial, o.radius, rtol=1e-12)
    np.testing.assert_allclose(np.ptp(axial[far], axis=1), 0, atol=1e-12 * o.radius)


def test_sizing_on_the_extension_equals_the_ends(plain, extended):
    capped, rel = extended.capped, FAST["rel"]
    wall = np.unique(capped.triangles[capped.ids == 1])
    for o in plain.openings:
        x = capped.points[wall] - o.center
        s = x @ o.normal
        near = np.linalg.norm(x - np.outer(s, o.normal), axis=1) < 1.5 * o.radius
        on_extension = np.median(extended.sizing[wall][near & (s > 2 * o.radius) & (s < (F - 0.5) * o.radius)])
        at_end = np.median(extended.sizing[wall][near & (s > -o.radius) & (s < 0)])
        assert on_extension == pytest.approx(at_end, rel=0.05), o.name
        assert on_extension == pytest.approx(rel * o.radius, rel=0.05), o.name


def test_the_extension_leaves_the_rim_along_the_wall(plain):
    surface, o = plain.reference, plain.openings[0]
    points, triangles, _ = extensions.extension_tube(surface, o, o.normal, F * o.radius)
    n = extensions.ring_size(len(o.rim))
    first = points[:n:n // len(o.rim)] - surface.points[o.rim]  # the first ring's points off the rim's
    wall = surface.points[o.rim] - extensions._inward_neighbours(surface, o.rim)
    u = np.cross(o.normal, np.cross(surface.points[o.rim] - o.center, o.normal))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    wall = (wall @ o.normal)[:, None] * o.normal + (wall * u).sum(axis=1)[:, None] * u  # in the plane (n, u)
    cos = (first * wall).sum(axis=1) / np.linalg.norm(first, axis=1) / np.linalg.norm(wall, axis=1)
    assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 15
    last = points[-n:] - (o.center + F * o.radius * o.normal)
    assert np.abs(last @ o.normal).max() < 1e-9 * o.radius
    assert np.linalg.norm(last, axis=1) == pytest.approx(o.radius, rel=1e-9)
    grown = Surface(np.vstack([surface.points, points]), np.vstack([surface.triangles, triangles]))
    assert len(boundary_loops(grown.triangles)) == len(plain.openings)


def test_preserve_shape_keeps_the_ends_section(plain):
    surface, o = plain.reference, plain.openings[1]
    points, _, _ = extensions.extension_tube(surface, o, o.normal, F * o.radius, shape="preserve")
    rim = surface.points[o.rim] - o.center
    section = rim - np.outer(rim @ o.normal, o.normal)
    n = extensions.ring_size(len(o.rim))
    last = points[-n:] - o.center
    np.testing.assert_allclose(last[::n // len(o.rim)] - np.outer(last[::n // len(o.rim)] @ o.normal, o.normal), section,
                               atol=1e-9 * o.radius)
    assert np.abs(np.linalg.norm(section, axis=1) - o.radius).max() > 1e-3 * o.radius  # not the circle


def test_a_coarse_rim_gets_rings_fine_enough_for_a_round_cap():
    """The remeshed cap's rim lies on the last ring's chords: on a rim of 12 points 1 − cos(π/12) = 3.4% inside the
    circle, the spread the arteries' smallest outlets had; each rim edge is split on the rings to MIN_RING points,
    whose chords stay within 0.15% of the circle."""
    tube = tube_along(np.c_[np.linspace(0, 10, 51), np.zeros(51)], n_theta=10)
    o = next(q for q in find_openings(tube) if q.center[0] > 5)
    points, triangles, ring_s = extensions.extension_tube(tube, o, o.normal, 3 * o.radius)
    n = extensions.ring_size(10)
    assert n == 70 and len(points) % n == 0 and len(ring_s) == len(triangles)
    last = points[-n:] - (o.center + 3 * o.radius * o.normal)
    assert np.linalg.norm(last, axis=1) == pytest.approx(o.radius, rel=1e-12)
    assert 1 - np.cos(np.pi / n) < 0.0015  # the chords' midpoints stay within 0.15% of the circle
    grown = Surface(np.vstack([tube.points, points]), np.vstack([tube.triangles, triangles]))
    assert len(boundary_loops(grown.triangles)) == 2 and len(self_intersections(grown)) == 0
    _, _, count = edge_valence(grown.triangles)
    assert count.max() == 2  # manifold: the fans join each rim edge to its three ring edges
    half = np.vstack([grown.triangles[:, [0, 1]], grown.triangles[:, [1, 2]], grown.triangles[:, [2, 0]]])
    assert len(np.unique(half, axis=0)) == len(half)  # oriented like the wall: no edge twice the same way


def test_centerline_direction_is_followed(tmp_path):
    path = tmp_path / "oblique.stl"
    tube = tube_along(np.c_[np.linspace(0, 10, 51), np.zeros(51)])
    x, y = tube.points[:, 0], tube.points[:, 1]
    tube.points[:, 0] += 0.3 * y * np.clip((x - 8) / 2, 0, 1)  # the end at x = 10 cut 17° oblique
    surface_io.write_surface(path, tube)
    model = run_pipeline(path, until="extensions", flow_extension_inlet=2.0, flow_extension_outlet=2.0,
                         flow_extension_direction="centerline")
    e = next(e for e in model.extensions if e.center[0] > 5)
    old_normal = next(o.normal for o in run_pipeline(path, until="openings").openings if o.center[0] > 5)
    assert np.degrees(np.arccos(old_normal[0])) > 10
    assert np.degrees(np.arccos(e.direction[0])) < 3  # along the vessel, not along the end's normal
    new = next(o for o in model.openings if o.cap_id == e.cap_id)
    np.testing.assert_allclose(new.center, e.center + 2.0 * e.radius * e.direction, atol=1e-3 * e.radius)
    assert new.normal @ e.direction > 0.9999
    r = np.linalg.norm(model.reference.points[new.rim] - new.center, axis=1)
    assert np.ptp(r) / r.mean() < 0.02
    assert len(self_intersections(model.reference)) == 0


def test_no_extension_by_default_leaves_the_surface_alone(carotid_path, plain):
    model = run_pipeline(carotid_path, until="cap", scale=1000)
    assert "extensions" not in [r.name for r in model.log]
    surface, openings, made = extensions.extend_ends(plain.reference, plain.openings)
    assert surface is plain.reference and openings is plain.openings and made == []


def tube_along(path, radius=1.0, n_theta=24) -> Surface:
    """Return the open tube of `radius` along a planar path (points (k, 2) in the xy plane)."""
    path = np.asarray(path, dtype=float)
    tangent = np.gradient(path, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    normal = np.c_[-tangent[:, 1], tangent[:, 0]]
    phi = 2 * np.pi * np.arange(n_theta) / n_theta
    xy = path[:, None, :] + radius * np.cos(phi)[None, :, None] * normal[:, None, :]
    points = np.concatenate([xy, radius * np.broadcast_to(np.sin(phi), xy.shape[:2])[..., None]], axis=2).reshape(-1, 3)
    ids = np.arange(len(points)).reshape(len(path), n_theta)
    a, b = ids[:-1], ids[1:]
    an, bn = np.roll(a, -1, axis=1), np.roll(b, -1, axis=1)
    triangles = np.concatenate([np.stack([a, an, b], -1), np.stack([an, bn, b], -1)], axis=1).reshape(-1, 3)
    return Surface(points, triangles)


def hooked_tube(step=0.2) -> Surface:
    """Return an open tube of radius 1 along a planar hook: +x from (0, 0), a half turn up to y = 8, back
    along −x, a quarter turn down; its end at (3, 4.5) faces the first segment's wall (y = 1) 3.5 R away."""
    def arc(center, r, a0, a1):
        a = np.linspace(np.radians(a0), np.radians(a1), max(int(abs(np.radians(a1 - a0)) * r / step), 2))
        return np.c_[center[0] + r * np.cos(a), center[1] + r * np.sin(a)]

    def line(p, q):
        t = np.linspace(0, 1, max(int(np.linalg.norm(np.subtract(q, p)) / step), 2))[:, None]
        return (1 - t) * np.asarray(p, float) + t * np.asarray(q, float)

    parts = [line((0, 0), (12, 0)), arc((12, 4), 4, -90, 90), line((12, 8), (6, 8)), arc((6, 5), 3, 90, 180),
             line((3, 5), (3, 4.5))]
    return tube_along(np.vstack([parts[0]] + [p[1:] for p in parts[1:]]))


@pytest.fixture(scope="module")
def hook(tmp_path_factory):
    path = tmp_path_factory.mktemp("hook") / "hook.stl"
    surface_io.write_surface(path, hooked_tube())
    return path


def test_an_extension_that_runs_into_the_vessel_is_shortened_with_a_warning(hook):
    model = run_pipeline(hook, until="extensions", flow_extension_inlet=4.0, flow_extension_outlet=4.0)
    short = [e for e in model.extensions if e.length < e.asked]
    assert len(short) == 1 and len(model.extensions) == 2
    e = short[0]
    assert e.center[1] == pytest.approx(4.5, abs=0.05)  # the end that faces the vessel
    assert 2.0 * e.radius <= e.length <= 3.0 * e.radius  # about 1 R before the wall 3.5 R out
    assert any("shortened" in w and "flow extension" in w for w in model.warnings)
    assert len(self_intersections(model.reference)) == 0


def test_an_extension_that_would_hit_the_vessel_early_is_refused_naming_the_end(hook, tmp_path, capsys):
    out = tmp_path / "hook.msh"
    code = main(["mesh", str(hook), "-o", str(out), "--flow-extension-outlet", "8", "--flow-extension-inlet", "8",
                 "--boundary-layer", "1", "--order", "1"])
    err = capsys.readouterr().err
    assert code == 2
    assert not out.exists() and list(tmp_path.iterdir()) == []
    assert "flow extension" in err and "runs into the vessel" in err and "Traceback" not in err
    assert "(3, 4.5" in err or "centre (3" in err
    with pytest.raises(BadInputError, match="runs into the vessel"):
        run_pipeline(hook, until="extensions", flow_extension_outlet=8.0, flow_extension_inlet=8.0)


@pytest.mark.slow
def test_extended_carotid_with_defaults_is_a_valid_msh_with_round_caps_F_radii_out(carotid_path, plain, tmp_path,
                                                                                   capsys):
    """The caps' rims in the file, corner and midside nodes, are circles to 0.5% (0.08-0.13%; 0.35-0.47% with
    MIN_RING = 24), centred F R out along the ends' normals; Gmsh finds every element's Jacobian positive."""
    import meshio

    msh = tmp_path / "extended.msh"
    code = main(["mesh", str(carotid_path), "--scale", "1000", "--flow-extension-inlet", str(F),
                 "--flow-extension-outlet", str(F), "-o", str(msh), "--json"])
    summary = json.loads(capsys.readouterr().out)
    assert code == 0 and summary["verification"]["passed"]
    stats, names = gmsh_check(msh)
    assert set(stats) == {"Tetrahedron 10", "Prism 18"}
    assert all(min_det > 0 for _, min_det in stats.values()), stats
    assert names == {"wall", "inlet", "outlet_1", "outlet_2", "core", "boundary_layer"}
    mesh = meshio.read(msh)
    facets = [(block.data, tags) for block, tags in zip(mesh.cells, mesh.cell_data["gmsh:physical"])
              if block.dim == 2]
    nodes = {k: np.unique(np.concatenate([data[tags == k].ravel() for data, tags in facets])) for k in (1, 2, 3, 4)}
    caps = {b["id"]: b for b in summary["boundaries"]["boundaries"] if b["role"] != "wall"}
    for o in plain.openings:
        rim = mesh.points[np.intersect1d(nodes[o.cap_id], nodes[1])]  # the cap's nodes on the wall
        centre = np.array(caps[o.cap_id]["centroid"])
        r = np.linalg.norm(rim - centre, axis=1)
        assert len(rim) >= 12 and np.ptp(r) / r.mean() <= 0.005, o.name
        assert np.linalg.norm(centre - (o.center + F * o.radius * o.normal)) < 0.05 * F * o.radius, o.name


def test_carry_caps_keeps_ids_and_roles_whatever_the_order(plain):
    openings = plain.openings
    moved = [replace(o, center=o.center + 3 * o.radius * o.normal, cap_id=0, role="outlet") for o in openings[::-1]]
    kept = carry_caps(moved, [o.center + 3 * o.radius * o.normal for o in openings], openings)
    assert [(o.cap_id, o.role) for o in kept] == [(o.cap_id, o.role) for o in openings]
    np.testing.assert_allclose([o.center for o in kept], [m.center for m in moved[::-1]])
    with pytest.raises(BadInputError, match="openings"):
        carry_caps(moved[:2], [o.center for o in openings], openings)


def test_info_shows_the_extensions_a_run_would_add(carotid_path, plain, capsys):
    assert main(["info", str(carotid_path), "--scale", "1000", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["extensions"] == []
    args = ["info", str(carotid_path), "--scale", "1000", "--flow-extension-inlet", "5", "--flow-extension-outlet", "2"]
    assert main(args + ["--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert [e["name"] for e in summary["extensions"]] == [o.name for o in plain.openings]
    for e, o in zip(summary["extensions"], plain.openings):
        assert e["length"] == pytest.approx((5 if o.role == "inlet" else 2) * o.radius)
        np.testing.assert_allclose(e["direction"], o.normal)
        np.testing.assert_allclose(e["center"], o.center)
    inlet = next(q for q in summary["openings"] if q["role"] == "inlet")
    assert np.subtract(inlet["center"], plain.openings[0].center) @ plain.openings[0].normal == pytest.approx(
        5 * plain.openings[0].radius, rel=0.05)  # the openings listed are the new ends
    assert main(args) == 0
    text = capsys.readouterr().out
    assert "flow extensions: 3" in text and f"flow extension at the inlet (cap id {plain.openings[0].cap_id}" in text


def eared_tube() -> tuple[Surface, int]:
    """Return (a straight open tube along x with an ear at its end x = 10, the ear's vertex): one triangle over a
    rim edge whose third vertex has no other triangle, as two rim points of the ICA's inlet."""
    tube = tube_along(np.c_[np.linspace(0, 10, 51), np.zeros(51)])
    last = np.arange(len(tube.points) - 24, len(tube.points))
    b, bn = last[0], last[1]
    ear = len(tube.points)
    points = np.vstack([tube.points, 0.5 * (tube.points[b] + tube.points[bn]) + [0.05, 0, 0]])
    return Surface(points, np.vstack([tube.triangles, [b, bn, ear]])), ear


def test_a_rim_point_on_an_ear_gets_the_slope_of_its_rim_neighbours():
    """Its wall direction t = p − q is 0 (no neighbour off the rim): 0/0 put NaN points into the ICA's inlet tube."""
    surface, ear = eared_tube()
    o = next(q for q in find_openings(surface) if ear in q.rim)
    points, _, _ = extensions.extension_tube(surface, o, o.normal, 2 * o.radius)
    assert np.isfinite(points).all()
    grown, moved, made = extensions.extend_ends(surface, assign_caps(find_openings(surface)), 2.0, 2.0)
    assert len(made) == 2 and all(e.length == e.asked for e in made) and len(self_intersections(grown)) == 0
    new = next(q for q in moved if np.linalg.norm(q.center - o.center) < 3 * o.radius)
    np.testing.assert_allclose(new.center, o.center + 2 * o.radius * o.normal, atol=1e-9)


def test_the_new_rim_of_an_unevenly_sampled_end_is_centred_on_the_axis():
    """Angles spread by the old rim's arc length put the mean of the new rim (the opening's centre) off the circle's
    centre where the old rim's points crowd on one side (the aneurysm's outlets: 0.2 R)."""
    tube = tube_along(np.c_[np.linspace(0, 10, 51), np.zeros(51)], n_theta=32)
    y, z = tube.points[:, 1], tube.points[:, 2]
    phi = np.arctan2(z, y)
    phi = phi + 0.6 * np.sin(phi)  # the points crowd towards φ = π on every ring
    tube.points[:, 1], tube.points[:, 2] = np.cos(phi), np.sin(phi)
    openings = assign_caps(find_openings(tube))
    o = openings[0]
    assert np.linalg.norm(o.center[1:]) > 0.1  # the old rim's mean lies off the axis
    grown, moved, _ = extensions.extend_ends(tube, openings, 3.0, 3.0)
    new = next(q for q in moved if q.cap_id == o.cap_id)
    np.testing.assert_allclose(new.center, o.center + 3 * o.radius * o.normal, atol=1e-9)
    r = np.linalg.norm(grown.points[new.rim] - new.center, axis=1)
    assert np.ptp(r) < 1e-9 * r.mean()


def test_a_short_extension_of_an_oblique_end_does_not_fold_back():
    """Along a direction oblique to the end, the rim's points ahead (a_i > 0) fall back to the plane ⟂ d over the
    transition; over 0.25 R of a one-radius extension they ran backwards (dz/ds < 0) and the tube crossed itself."""
    tube = tube_along(np.c_[np.linspace(0, 10, 51), np.zeros(51)])
    o = next(q for q in find_openings(tube) if q.center[0] > 5)
    tilt = np.radians(20)
    d = np.cos(tilt) * o.normal + np.sin(tilt) * np.array([0, 1.0, 0])
    points, triangles, ring_s = extensions.extension_tube(tube, o, d, 1.0 * o.radius)
    n = extensions.ring_size(len(o.rim))
    rings = points.reshape(-1, n, 3)[:, ::n // len(o.rim)]
    z = np.vstack([(tube.points[o.rim] - o.center) @ d, (rings - o.center) @ d])
    assert (np.diff(z, axis=0) > 0).all()  # every curve runs out along d
    grown = Surface(np.vstack([tube.points, points]), np.vstack([tube.triangles, triangles]))
    assert len(self_intersections(grown)) == 0
    np.testing.assert_allclose(np.ptp(z[-1]), 0, atol=1e-12)  # the last ring is still planar ⟂ d
