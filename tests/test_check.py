"""Surface checking and repair: the real vessels, the raw aneurysm, and hand-made defects."""

import json

import numpy as np
import pymeshlab
import pytest

from vascfem.app.info import describe_surface, format_description
from vascfem.surface.check import check_surface, guess_units, repair_surface
from vascfem.surface.loops import closed_volume
from vascfem.errors import BadInputError
from vascfem.geometry.intersections import self_intersections
from vascfem.model import Surface
from vascfem.pipeline import MeshOptions
from vascfem.surface.openings import find_openings
from vascfem.surface.io import read_surface, write_surface
from vascfem.geometry.topology import boundary_loops, edge_valence, signed_volume, triangle_components

INWARD = {"carotid_bifurcation.stl", "abdominal_aorta.stl", "abdominal_aorta_capped.stl"}


def icosphere(level=2, radius=1.0, centre=(0.0, 0.0, 0.0)) -> Surface:
    """Return an outward unit icosphere (20·4^level triangles), scaled and moved."""
    g = (1 + 5 ** 0.5) / 2
    p = np.array([[-1, g, 0], [1, g, 0], [-1, -g, 0], [1, -g, 0], [0, -1, g], [0, 1, g], [0, -1, -g], [0, 1, -g],
                  [g, 0, -1], [g, 0, 1], [-g, 0, -1], [-g, 0, 1]], float)
    t = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4], [11, 10, 2],
                  [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5],
                  [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]])
    for _ in range(level):
        e = np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1)
        edges, inv = np.unique(e, axis=0, return_inverse=True)
        mid = len(p) + inv.ravel().reshape(3, -1).T
        p = np.vstack([p, p[edges].mean(axis=1)])
        a, b, c = t.T
        ab, bc, ca = mid.T
        t = np.concatenate([np.stack(x, 1) for x in ((a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca))])
    p = p / np.linalg.norm(p, axis=1, keepdims=True)
    return Surface(p * radius + np.asarray(centre), t)


def tube(radius=1.0, length=6.0, n_around=24, n_along=20) -> Surface:
    """Return an open, outward cylinder along z with two open ends."""
    a = 2 * np.pi * np.arange(n_around) / n_around
    z = np.linspace(0, length, n_along + 1)
    p = np.stack([np.tile(radius * np.cos(a), len(z)), np.tile(radius * np.sin(a), len(z)),
                  np.repeat(z, n_around)], axis=1)
    i, j = np.meshgrid(np.arange(n_around), np.arange(n_along), indexing="ij")
    v00 = j * n_around + i
    v10 = j * n_around + (i + 1) % n_around
    v01, v11 = v00 + n_around, v10 + n_around
    t = np.concatenate([np.stack([v00, v10, v11], -1).reshape(-1, 3), np.stack([v00, v11, v01], -1).reshape(-1, 3)])
    return Surface(p, t)


def assert_clean_topology(s: Surface):
    _, _, count = edge_valence(s.triangles)
    assert count.max() <= 2
    assert triangle_components(s.triangles)[0] == 1
    assert closed_volume(s) > 0


# ---------------------------------------------------------------- the real vessels

def _real_surfaces():
    from conftest import MANIFEST
    return [(m["id"], srf["file"]) for m in MANIFEST["models"] for srf in m["surfaces"]
            if srf["file"] != "cerebral_aneurysm_raw.stl"]


@pytest.mark.slow
@pytest.mark.parametrize("model_id,name", _real_surfaces())
def test_real_surface_checks_clean(data_dir, manifest, model_id, name):
    model = manifest[model_id]
    stats = next(s["stats"] for s in model["surfaces"] if s["file"] == name)
    raw = read_surface(data_dir / name, scale=model["scale_to_mm"])
    surface, report = repair_surface(raw, source=name)
    if name in INWARD:
        assert len(report.repairs) == 1 and "inward" in report.repairs[0]
        assert closed_volume(raw) < 0
        np.testing.assert_array_equal(surface.triangles, raw.triangles[:, ::-1])
    else:
        assert report.repairs == []
        np.testing.assert_array_equal(surface.triangles, raw.triangles)
    assert closed_volume(surface) > 0
    assert report.units is None
    assert triangle_components(surface.triangles)[0] == stats["connected_components"]
    assert len(boundary_loops(surface.triangles)) == stats["boundary_loops"]
    if stats["boundary_loops"] == 0:
        assert signed_volume(surface.points, surface.triangles) == pytest.approx(-stats["signed_volume_mm3"], rel=1e-4)
    assert report.counts["near_degenerate"] == stats["tris_min_angle_below_1deg"]
    assert report.counts["holes_filled"] == 0 and len(report.loops) == stats["boundary_loops"]
    assert all(l.action == "opening" and not l.unsure for l in report.loops)


@pytest.mark.slow
def test_metres_file_gets_a_scale_hint(data_dir):
    _, warnings = check_surface(read_surface(data_dir / "carotid_bifurcation.stl"), source="carotid")
    assert any("--scale 1000" in w for w in warnings)


@pytest.mark.slow
def test_raw_aneurysm_is_repaired_to_the_five_ends(data_dir, manifest):
    raw = read_surface(data_dir / "cerebral_aneurysm_raw.stl", scale=1000)
    surface, report = repair_surface(raw, source="raw")
    assert sum("double-sided fin" in r for r in report.repairs) == 1
    trims = [r for r in report.repairs if "ragged" in r]
    assert len(trims) == 5 and all("(" in r for r in trims)
    assert len(report.repairs) == 6
    assert report.counts["holes_filled"] == 0  # its small holes lie in the ragged ends, cut off with them
    assert [l.action for l in report.loops] == ["opening"] * 5 and not any(l.unsure for l in report.loops)
    assert_clean_topology(surface)
    assert len(self_intersections(surface)) == 0
    stats = manifest["cerebral_aneurysm"]["surfaces"][0]["stats"]
    found = find_openings(surface)
    assert len(found) == 5 == stats["boundary_loops"]
    centres = np.array([o.center for o in found])
    for loop in stats["loops"]:
        centre, radius = np.array(loop["center"]) * 1000, loop["mean_radius_mm"]
        k = np.argmin(np.linalg.norm(centres - centre, axis=1))
        assert np.linalg.norm(centres[k] - centre) < 0.25 * radius
        assert found[k].radius == pytest.approx(radius, rel=0.1)
        assert found[k].normal @ np.array(loop["normal_outward"]) > 0.95


@pytest.mark.slow
def test_describe_real_surface_is_json(data_dir):
    summary = describe_surface(data_dir / "carotid_bifurcation.stl", scale=1000)
    json.dumps(summary)
    assert summary["components"] == 1 and summary["genus"] == 0 and summary["euler_characteristic"] == -1
    assert [o["role"] for o in summary["openings"]] == ["inlet", "outlet", "outlet"]
    assert summary["openings"][0]["radius"] == pytest.approx(2.5, rel=0.01)
    text = format_description(summary)
    assert "inward" in text and "outward normal" in text and "[2] outlet" in text


@pytest.mark.slow
def test_describe_closed_surface_says_no_openings(data_dir):
    summary = describe_surface(data_dir / "abdominal_aorta_capped.stl", options=MeshOptions(clip_ends="off"))
    assert summary["openings"] == [] and summary["closed"] and summary["genus"] == 0
    assert "no openings" in format_description(summary)


# ---------------------------------------------------------------- hand-made defects

def test_clean_sphere_needs_nothing():
    s = icosphere(2)
    out, warnings = check_surface(s)
    assert warnings == []
    np.testing.assert_array_equal(out.triangles, s.triangles)


def test_flipped_triangle_is_reoriented():
    s = icosphere(2)
    t = s.triangles.copy()
    t[7] = t[7, ::-1]
    out, report = repair_surface(Surface(s.points, t))
    assert report.counts["inconsistent_edges"] == 3
    assert len(report.repairs) == 1 and "reoriented 1 triangle" in report.repairs[0]
    np.testing.assert_array_equal(out.triangles, s.triangles)


def test_inward_sphere_is_turned_outward():
    s = icosphere(2)
    out, report = repair_surface(Surface(s.points, s.triangles[:, ::-1]))
    assert "inward" in report.repairs[0]
    assert signed_volume(out.points, out.triangles) == pytest.approx(signed_volume(s.points, s.triangles))
    assert signed_volume(out.points, out.triangles) > 4.0


def test_inward_open_tube_is_turned_outward_and_keeps_its_ends():
    s = tube()
    out, report = repair_surface(Surface(s.points, s.triangles[:, ::-1]))
    assert len(report.repairs) == 1 and "closed by fans" in report.repairs[0]
    np.testing.assert_array_equal(out.triangles, s.triangles)
    assert report.counts["holes_filled"] == 0 and len(boundary_loops(out.triangles)) == 2
    assert closed_volume(out) == pytest.approx(np.pi * 6.0, rel=0.02)


def test_two_components_keep_the_largest():
    big, small = icosphere(2), icosphere(1, radius=0.2, centre=(5, 0, 0))  # 4% of the area: debris
    both = Surface(np.vstack([big.points, small.points]), np.vstack([big.triangles, small.triangles + big.n_points]))
    out, report = repair_surface(both)
    assert report.counts["components_removed"] == 1
    assert "2 separate pieces" in report.repairs[0] and "(5, " in report.repairs[0] and "1 small one" in report.repairs[0]
    np.testing.assert_allclose(out.points, big.points)
    assert out.n_triangles == big.n_triangles


def test_repeated_vertex_triangle_is_removed():
    s = icosphere(1)
    t = np.vstack([s.triangles, [[3, 3, 5]]])
    out, report = repair_surface(Surface(s.points, t))
    assert "repeated vertex" in report.repairs[0]
    np.testing.assert_array_equal(out.triangles, s.triangles)


def test_zero_area_triangle_is_collapsed():
    s = icosphere(2)
    t = s.triangles
    _, _, count = edge_valence(t)
    a, b, c = t[0]
    other = np.where((np.isin(t, [a, b]).sum(axis=1) == 2) & (np.arange(len(t)) != 0))[0][0]
    m = s.n_points
    points = np.vstack([s.points, 0.5 * (s.points[a] + s.points[b])])
    tris = np.vstack([np.delete(t, 0, axis=0), [[a, m, c], [m, b, c], [a, b, m]]])
    assert other >= 0
    out, report = repair_surface(Surface(points, tris))
    assert report.counts["degenerate_triangles"] == 1
    assert "zero-area" in report.repairs[0]
    assert_clean_topology(out)
    assert len(boundary_loops(out.triangles)) == 0 and out.n_triangles == s.n_triangles


def test_double_sided_fin_is_removed():
    s = icosphere(2)
    a, b, _ = s.triangles[0]
    apex = len(s.points)
    points = np.vstack([s.points, s.points[[a, b]].mean(axis=0) * 1.3])
    tris = np.vstack([s.triangles, [[a, b, apex], [b, a, apex]]])
    out, report = repair_surface(Surface(points, tris))
    assert report.counts["nonmanifold_edges"] == 1
    assert len(report.repairs) == 1 and "double-sided fin" in report.repairs[0]
    np.testing.assert_array_equal(out.triangles, s.triangles)


def test_flap_on_an_edge_is_removed():
    s = icosphere(2)
    a, b, _ = s.triangles[0]
    points = np.vstack([s.points, s.points[[a, b]].mean(axis=0) * 1.3])
    out, report = repair_surface(Surface(points, np.vstack([s.triangles, [[a, b, s.n_points]]])))
    assert len(report.repairs) == 1 and "removed 1 flap" in report.repairs[0]
    np.testing.assert_array_equal(out.triangles, s.triangles)


def closed_tube() -> Surface:
    """Return the tube with both ends closed by fans (a closed, outward surface)."""
    t = tube(radius=2.0, length=20.0)
    rims = [np.arange(24), np.arange(24) + 20 * 24]
    n = t.n_points
    fans = [np.stack([np.roll(rims[0], -1), rims[0], np.full(24, n)], axis=1),
            np.stack([rims[1], np.roll(rims[1], -1), np.full(24, n + 1)], axis=1)]
    return Surface(np.vstack([t.points, t.points[rims[0]].mean(axis=0), t.points[rims[1]].mean(axis=0)]),
                   np.vstack([t.triangles] + fans))


@pytest.mark.parametrize("surface", ["closed", "open"])
@pytest.mark.parametrize("height", [0.5, 8.0])
def test_fin_on_a_tube_wall_is_removed_and_nothing_is_cut(surface, height):
    # a tall fin left a two-point "ragged end" (IndexError); a short one a three-point, always flat one that
    # cut the wall with a plane
    s = closed_tube() if surface == "closed" else tube(radius=2.0, length=20.0)
    for triangle in (305, 517, 890):  # away from the open ends
        a, b = s.triangles[triangle, :2]
        middle = s.points[[a, b]].mean(axis=0)
        apex = middle + height * np.r_[middle[:2] / np.linalg.norm(middle[:2]), 0.1]
        out, report = repair_surface(Surface(np.vstack([s.points, apex]), np.vstack([s.triangles, [[a, b, s.n_points]]])))
        assert len(report.repairs) == 1 and "removed 1 flap" in report.repairs[0]
        np.testing.assert_array_equal(out.triangles, s.triangles)


def test_all_degenerate_surface_is_refused_at_the_check():
    points = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]], float)
    with pytest.raises(BadInputError, match="no usable triangles: all 3 are degenerate"):
        check_surface(Surface(points, [[0, 1, 2], [1, 2, 3], [0, 2, 3]]), source="flat.stl")
    with pytest.raises(BadInputError, match="no triangles"):
        check_surface(Surface(np.zeros((0, 3)), np.zeros((0, 3), int)))


def _pieces(first: Surface, second: Surface) -> Surface:
    return Surface(np.vstack([first.points, second.points]), np.vstack([first.triangles, second.triangles + first.n_points]))


@pytest.mark.parametrize("case, words", [
    ("apart", r"2 separate pieces.*largest \(1280 triangles, area .*another \(1280 triangles.*own file"),
    ("crossing", r"cross each other at \d+ triangle pair\(s\), first near \("),
    ("double export", r"cross each other at \d+ triangle pair"),
    ("small but crossing", r"another \(80 triangles.*cross each other"),
])
def test_a_piece_that_is_not_small_debris_is_refused(case, words):
    big = icosphere(3)
    other = {"apart": icosphere(3, centre=(5, 0, 0)), "crossing": icosphere(3, centre=(1.2, 0, 0)),
             "double export": icosphere(3, centre=(1e-3, 2e-3, 0)),
             "small but crossing": icosphere(1, radius=0.3, centre=(1.0, 0, 0))}[case]
    with pytest.raises(BadInputError, match=words):
        check_surface(_pieces(big, other), source="two.stl")


def test_membrane_on_an_edge_is_refused_with_a_place():
    s = icosphere(2)
    a, b, _ = s.triangles[0]
    n = s.n_points
    points = np.vstack([s.points, 0.5 * s.points[b], 0.5 * s.points[a]])
    membrane = [[a, b, n], [a, n, n + 1]]
    with pytest.raises(BadInputError, match=r"1 non-manifold edge.*between points \("):
        check_surface(Surface(points, np.vstack([s.triangles, membrane])), source="m.stl")


@pytest.mark.parametrize("radius", [0.2, 0.5])
def test_spheres_touching_at_a_vertex_are_split_then_the_smaller_dropped_if_debris(radius):
    big = icosphere(2)
    small = icosphere(1, radius=radius, centre=(1 + radius, 0, 0))
    top = int(np.argmax(big.points[:, 0]))
    touch = int(np.argmin(small.points[:, 0]))
    small.points[touch] = big.points[top]
    t_small = small.triangles + big.n_points
    t_small[small.triangles == touch] = top
    s = Surface(np.vstack([big.points, small.points]), np.vstack([big.triangles, t_small]))
    if radius > 0.22:  # 25% of the big sphere's area: not debris
        with pytest.raises(BadInputError, match="not small debris"):
            repair_surface(s)
        return
    out, report = repair_surface(s)
    assert report.counts["nonmanifold_vertices"] == 1
    assert any("non-manifold vertex" in r for r in report.repairs)
    assert any("separate pieces" in r for r in report.repairs)
    assert out.n_triangles == big.n_triangles
    assert_clean_topology(out)


def test_small_hole_in_the_wall_is_filled_but_ends_are_kept():
    s = tube()
    centre = s.n_points // 2
    keep = ~np.isin(s.triangles, [centre]).any(axis=1)
    out, report = repair_surface(Surface(s.points, s.triangles[keep]))
    assert report.counts["holes_filled"] == 1 and "filled 1 hole" in report.repairs[0]
    assert len(boundary_loops(out.triangles)) == 2
    assert out.n_triangles == s.n_triangles


def test_self_intersection_is_refused_with_a_place():
    s = icosphere(2)
    top = int(np.argmax(s.points[:, 2]))
    s.points[top] = [0.07, 0.04, -1.5]  # generic: through the far side
    with pytest.raises(BadInputError, match=r"intersects itself.*triangles \d+ and \d+ near \("):
        check_surface(s, source="bent.stl")


def test_metres_vessel_gets_a_scale_warning():
    s = tube(radius=0.002, length=0.03)
    _, warnings = check_surface(s, source="m.stl")
    assert warnings == [f"m.stl: {guess_units(s)}"]
    assert "--scale 1000" in warnings[0]
    assert guess_units(tube()) is None


def test_self_intersections_of_two_crossing_triangles():
    points = np.array([[0, 0, 0], [2, 0, 0], [0, 2, 0], [0.5, 0.5, -1], [0.5, 0.5, 1], [1.5, 1.5, 1]], float)
    crossing = Surface(points, [[0, 1, 2], [3, 4, 5]])
    np.testing.assert_array_equal(self_intersections(crossing), [[0, 1]])
    touching = Surface(points, [[0, 1, 2], [0, 4, 5]])
    assert len(self_intersections(touching)) == 0
    assert len(self_intersections(icosphere(3))) == 0


def test_written_and_read_back_sphere_checks_the_same(tmp_path):
    s = icosphere(2, radius=3.0)
    write_surface(tmp_path / "s.stl", s)
    out, warnings = check_surface(read_surface(tmp_path / "s.stl"))
    assert warnings == [] and out.n_triangles == s.n_triangles


def test_file_with_many_coincident_unused_points_reads_to_its_surface(tmp_path):
    """VMTK's remeshing output keeps ~115k unused points, many coincident: pairing those for the merge
    ran out of memory. Here 60 000 unused copies of one point, and every used point duplicated."""
    import meshio

    s = icosphere(3, radius=2.0)
    n = s.n_points
    points = np.vstack([s.points, s.points, np.zeros((60_000, 3))])
    triangles = s.triangles.copy()
    triangles[::2] += n  # half the triangles use the copies
    meshio.write(tmp_path / "s.vtu", meshio.Mesh(points, [("triangle", triangles)]))
    out = read_surface(tmp_path / "s.vtu")
    assert out.n_points == n and out.n_triangles == s.n_triangles
    _, warnings = check_surface(out)
    assert warnings == []


@pytest.mark.parametrize("case", ["bent", "two_spheres"])
def test_self_intersections_agree_with_pymeshlab(case):
    if case == "bent":
        s = icosphere(2)
        s.points[int(np.argmax(s.points[:, 2]))] = [0.07, 0.04, -1.5]
    else:
        a, b = icosphere(2), icosphere(2, radius=0.8, centre=(1.1, 0.23, 0.17))
        s = Surface(np.vstack([a.points, b.points]), np.vstack([a.triangles, b.triangles + a.n_points]))
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(s.points, s.triangles))
    ms.compute_selection_by_self_intersections_per_face()
    expected = np.where(ms.current_mesh().face_selection_array())[0]
    ours = np.unique(self_intersections(s))
    assert len(ours) > 0
    np.testing.assert_array_equal(ours, expected)


@pytest.mark.slow
def test_real_wall_hole_and_flipped_patch_are_repaired(data_dir):
    s = read_surface(data_dir / "carotid_bifurcation.stl", scale=1000)
    v = np.argmin(np.linalg.norm(s.points - s.points.mean(axis=0), axis=1))
    star = np.unique(s.triangles[np.isin(s.triangles, [v]).any(axis=1)])
    t = s.triangles[~np.isin(s.triangles, star).any(axis=1)].copy()  # a two-ring hole in the wall
    patch = np.argsort(np.linalg.norm(s.points[t].mean(axis=1) - s.points[0], axis=1))[:30]
    t[patch] = t[patch, ::-1]
    kept, report = repair_surface(Surface(s.points, t))  # 12 edges, 0.6 × the vessel radius, the wall across it
    assert report.counts["holes_filled"] == 0 and len(find_openings(kept)) == 4
    assert [l.unsure for l in report.loops] == [False, False, False, True]
    assert any("kept as an opening; `--fill-hole 3` to close it" in n for n in report.notes)
    out, report = repair_surface(Surface(s.points, t), fill_hole=(3,))
    assert report.counts["flipped_triangles"] == 30 and report.counts["holes_filled"] == 1
    assert len(report.repairs) == 3 and "inward" in report.repairs[2] and "--fill-hole 3" in report.repairs[1]
    assert len(find_openings(out)) == 3
    assert_clean_topology(out)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_rotated_inward_tube_with_ids_comes_out_outward_with_its_ids(seed):
    rng = np.random.default_rng(seed)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    s = tube(radius=1.5, length=9.0)
    ids = np.where(np.arange(s.n_triangles) % 2 == 0, 1, 7)
    inward = Surface(s.points @ q.T * 3.0 + rng.normal(size=3) * 10, s.triangles[:, ::-1], ids)
    out, report = repair_surface(inward)
    assert len(report.repairs) == 1 and report.counts["flipped_inward"]
    np.testing.assert_array_equal(out.ids, ids)
    assert closed_volume(out) == pytest.approx(np.pi * 4.5 ** 2 * 27.0, rel=0.02)


def test_flat_and_capped_surfaces_have_no_self_intersections():
    from vascfem.surface.capping import cap_openings
    from vascfem.surface.openings import assign_caps

    rng = np.random.default_rng(5)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    x, y = np.meshgrid(np.linspace(0, 7, 15), np.linspace(0, 5, 11))
    i, j = np.meshgrid(np.arange(14), np.arange(10))
    v = j * 15 + i
    grid = np.concatenate([np.stack([v, v + 1, v + 16], -1).reshape(-1, 3), np.stack([v, v + 16, v + 15], -1).reshape(-1, 3)])
    flat = Surface(np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], 1) @ q.T + 40.0, grid)
    assert len(self_intersections(flat)) == 0
    s = tube(radius=1.5, length=9.0)
    s = Surface(s.points @ q.T * 3.0 + 17.0, s.triangles)
    capped = cap_openings(s, assign_caps(find_openings(s)))
    assert len(self_intersections(capped)) == 0
