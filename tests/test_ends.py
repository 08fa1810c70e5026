"""The ends stage on real segmented surfaces: closed surfaces opened, ends that are not planar cut by a plane.

The damaged ends are made here from the shared models (never written to the repository): whole
triangles beyond a tilted plane, a wavy surface, or a random band near an end are removed, which
leaves a jagged rim that no flat cap closes.
"""

import json

import numpy as np
import pytest

from test_pipeline import gmsh_check
from vascfem.app.cli import main
from vascfem.centerlines.compute import compute_centerlines
from vascfem.errors import BadInputError
from vascfem.geometry.topology import boundary_loops
from vascfem.model import Surface
from vascfem.pipeline import run_pipeline
from vascfem.surface import closed_ends, domes, ends, tips
from vascfem.surface import io as surface_io
from vascfem.surface.capping import cap_openings, plane_frame
from vascfem.surface.check import repair_surface
from vascfem.surface.openings import assign_caps, find_openings
from vascfem.surface.trim import subset

KINDS = ("wavy", "oblique", "ragged")


def domed(surface, length=1.0, tilt_deg=0.0, which=None):
    """Return the surface with each opening (those numbered `which`, default all) closed by a blob: rim point
    p -> c + (p − c) cos φ + a m sin φ, 0 < φ ≤ π/2, a = length × R, m the opening's normal tilted by tilt_deg
    (a hemisphere for 1, 0)."""
    points, triangles, n = [surface.points], [surface.triangles], surface.n_points
    openings = find_openings(surface)
    for o in (openings if which is None else [openings[k] for k in which]):
        e1, _, _ = plane_frame(o.normal)
        m = np.cos(np.radians(tilt_deg)) * o.normal + np.sin(np.radians(tilt_deg)) * e1
        p = surface.points[o.rim]
        a, step = length * o.radius, np.linalg.norm(np.roll(p, -1, axis=0) - p, axis=1).mean()
        k = max(int(np.ceil(0.5 * np.pi * np.hypot(a, o.radius) / np.sqrt(2) / step)), 3)
        phi = np.linspace(0, np.pi / 2, k + 1)[1:-1]
        rings = o.center + (p - o.center) * np.cos(phi)[:, None, None] + (a * np.sin(phi))[:, None, None] * m
        ids = np.vstack([o.rim, n + np.arange((k - 1) * len(p)).reshape(k - 1, len(p))])
        apex = n + (k - 1) * len(p)
        points += [rings.reshape(-1, 3), (o.center + a * m)[None]]
        n = apex + 1
        near, far = ids[:-1], ids[1:]
        near_next, far_next = np.roll(near, -1, axis=1), np.roll(far, -1, axis=1)
        triangles += [np.concatenate([np.stack([near_next, near, far], -1), np.stack([near_next, far, far_next], -1)],
                                     axis=1).reshape(-1, 3),
                      np.stack([np.roll(ids[-1], -1), ids[-1], np.full(len(p), apex)], axis=1)]
    return Surface(np.vstack(points), np.vstack(triangles))


def opened_ends(cuts, clean):
    """Return the EndCuts that opened an end; assert that each end left closed (an aneurysm sac, a bulge) lies
    farther than 3 radii from every clean opening `clean` (no vessel end was left closed)."""
    for c in cuts:
        if c.kind == "left closed":
            assert not c.area and "left as wall" in c.reason
            assert min(np.linalg.norm(c.center - o.center) / o.radius for o in clean) > 3, c.describe()
    return [c for c in cuts if c.kind != "left closed"]


def area_centroid(points):
    """Return the area centroid of a closed polygon (the mean of its vertices moves with their spacing)."""
    c0 = points.mean(axis=0)
    cross = np.cross(points - c0, np.roll(points, -1, axis=0) - c0)
    w = cross @ (cross.sum(axis=0) / np.linalg.norm(cross.sum(axis=0)))
    return c0 + ((points + np.roll(points, -1, axis=0) - 2 * c0) / 3 * w[:, None]).sum(axis=0) / w.sum()


def section(surface, origin, normal, within):
    """Return (area-equivalent radius, area centroid) of the section of `surface` by the plane (origin, normal),
    from the segments within `within` of origin (its own slicer: the test's reference for `cuts.clean_cut`)."""
    x, t = surface.points, surface.triangles
    below = (x - origin) @ normal < 0
    t = t[below[t].any(axis=1) & ~below[t].all(axis=1)]
    a, b = t, np.roll(t, -1, axis=1)
    crossed = below[a] != below[b]
    d = (x - origin) @ normal
    w = d[a] / np.where(crossed, d[a] - d[b], 1.0)
    points = x[a] + w[..., None] * (x[b] - x[a])
    rows = np.arange(len(t))
    seg = np.stack([points[rows, np.argmax(crossed, axis=1)], points[rows, 2 - np.argmax(crossed[:, ::-1], axis=1)]], 1)
    m = np.cross(x[t[:, 1]] - x[t[:, 0]], x[t[:, 2]] - x[t[:, 0]])
    flip = np.einsum("ij,ij->i", seg[:, 1] - seg[:, 0], np.cross(normal, m)) < 0
    seg[flip] = seg[flip][:, ::-1]  # every segment runs the same way round the section
    seg = seg[np.linalg.norm(seg.mean(axis=1) - origin, axis=1) < within]
    c0 = seg.reshape(-1, 3).mean(axis=0)
    area = np.cross(seg[:, 0] - c0, seg[:, 1] - c0) @ normal / 2
    return np.sqrt(abs(area.sum()) / np.pi), ((seg[:, 0] + seg[:, 1] + c0) / 3 * area[:, None]).sum(axis=0) / area.sum()


def full_section(surface, opening):
    """Return (depth in R, area centroid) of the clean vessel's first full section behind `opening`: radius at least
    tips.FULL × the line fitted over tips.TUBE_FIT radii in, at most tips.SHOULDER radii in (`tips.past_shoulder`)."""
    n, R = opening.normal / np.linalg.norm(opening.normal), opening.radius
    rim = area_centroid(surface.points[opening.rim])
    depths = np.arange(0.01, tips.TUBE_FIT[1] + 1e-9, 0.01)
    sections = [section(surface, rim - t * R * n, n, 1.6 * R) for t in depths]
    rho = np.array([r for r, _ in sections])
    fit = depths >= tips.TUBE_FIT[0]
    full = (rho >= tips.FULL * np.polyval(np.polyfit(depths[fit], rho[fit], 1), depths)) | (depths >= tips.SHOULDER)
    k = int(np.argmax(full))
    return float(depths[k]), sections[k][1]


def off_the_vessel(surface, opening, point):
    """Return the distance, in R, of `point` from the stretch of the clean vessel an end may be cut on: the
    segment from the rim's area centroid to the centroid of its first full section (`full_section`)."""
    rim = area_centroid(surface.points[opening.rim])
    end = full_section(surface, opening)[1]
    u = np.clip((point - rim) @ (end - rim) / max((end - rim) @ (end - rim), 1e-300), 0.0, 1.0)
    return float(np.linalg.norm(point - rim - u * (end - rim)) / opening.radius)


def damaged(surface, opening, kind, rng):
    """Return the surface with the triangles near `opening` beyond a tilted plane / a wavy surface / a
    random band removed (whole triangles: the rim left is jagged)."""
    n = opening.normal
    e1, e2, _ = plane_frame(n)
    c = surface.points[surface.triangles].mean(axis=1) - opening.center
    axial, theta, R = c @ n, np.arctan2(c @ e2, c @ e1), opening.radius
    if kind == "oblique":
        cut = c @ (np.cos(np.radians(30)) * n + np.sin(np.radians(30)) * e1) > -0.8 * R
    elif kind == "wavy":
        cut = axial > -0.8 * R + 0.35 * R * np.sin(3 * theta)
    else:
        cut = axial > -0.8 * R + 0.5 * R * rng.random(len(axial))
    return subset(surface, ~(cut & (np.linalg.norm(c, axis=1) < 3 * R)))


@pytest.fixture(scope="module")
def carotid(data_dir):
    surface, _ = repair_surface(surface_io.read_surface(data_dir / "carotid_bifurcation.stl", scale=1000))
    return surface


def write_damaged(carotid, path, kinds):
    """Write the carotid with end KINDS.index(kind) damaged for each kind in `kinds`; return its clean openings
    (inlet R 2.5 wavy, outlets R 1.35 oblique and R 1.27 ragged)."""
    clean = find_openings(carotid)
    s, rng = carotid, np.random.default_rng(1)
    for kind in kinds:
        o = clean[KINDS.index(kind)]
        s = damaged(s, min(find_openings(s), key=lambda q: np.linalg.norm(q.center - o.center)), kind, rng)
    surface_io.write_surface(path, s)
    return clean


@pytest.mark.parametrize("kind", KINDS)
def test_a_damaged_end_is_cut_planar_near_where_it_was(carotid, tmp_path, kind):
    path = tmp_path / f"{kind}.stl"
    clean = write_damaged(carotid, path, (kind,))
    model = run_pipeline(path, until="cap")
    assert len(model.ends) == 1 and model.ends[0].kind == "clipped"
    cut = model.ends[0]
    end = clean[KINDS.index(kind)]
    R = end.radius
    assert 0 < cut.removed <= 2 * R
    assert any("clipped at" in w and "removed" in w for w in model.warnings)
    new = min(model.openings, key=lambda o: np.linalg.norm(o.center - end.center))
    rim = model.reference.points[new.rim]
    assert np.abs((rim - new.center) @ new.normal).max() < 1e-6 * R  # planar: the cap moves nothing
    assert new.area == pytest.approx(cut.area)
    assert abs(new.radius / R - 1) < 0.1
    assert np.linalg.norm(new.center - end.center) < 2.5 * R
    assert (model.capped.ids >= 1).all()


@pytest.mark.slow
def test_damaged_ends_mesh_with_defaults_and_are_gmsh_valid(carotid, tmp_path, capsys):
    path = tmp_path / "damaged.stl"
    clean = write_damaged(carotid, path, KINDS)
    msh = tmp_path / "mesh.msh"
    code = main(["mesh", str(path), "-o", str(msh), "--json"])
    summary = json.loads(capsys.readouterr().out)
    assert code == 0 and summary["verification"]["passed"]
    stats, names = gmsh_check(msh)
    assert all(min_det > 0 for _, min_det in stats.values()), stats
    assert names >= {"wall", "inlet", "outlet_1", "outlet_2"}
    model = run_pipeline(path, until="openings")
    removed = {round(c.removed / min(clean, key=lambda o: np.linalg.norm(o.center - c.center)).radius, 3)
               for c in model.ends}
    assert len(model.ends) == 3 and max(removed) <= 2


@pytest.mark.parametrize("model_id", ["ica_tube", "carotid_bifurcation", "cerebral_aneurysm", "abdominal_aorta",
                                      pytest.param("cerebral_arteries", marks=pytest.mark.slow)])
def test_clean_shared_ends_are_left_exactly_as_they_are(model_id, manifest, data_dir):
    model = manifest[model_id]
    surface = next(s for s in model["surfaces"] if s["stats"]["boundary_loops"] > 0 and "raw" not in s["file"])
    auto = run_pipeline(data_dir / surface["file"], until="ends", scale=model["scale_to_mm"])
    checked = auto.log[0]
    assert opened_ends(auto.ends, find_openings(auto.reference)) == []  # the aneurysm's sac is reported, left closed
    assert auto.log[-1].counts["ends_changed"] == len(auto.ends)
    assert (auto.reference.n_points, auto.reference.n_triangles) == (checked.counts["points"], checked.counts["triangles"])
    assert len(boundary_loops(auto.reference.triangles)) == surface["stats"]["boundary_loops"]


def test_clip_length_cuts_every_end_that_far_in(carotid, tmp_path):
    path = tmp_path / "carotid.stl"
    clean = write_damaged(carotid, path, ())
    model = run_pipeline(path, until="openings", clip_length=1.0)
    assert len(model.ends) == 3
    for o in clean:
        new = min(model.openings, key=lambda q: np.linalg.norm(q.center - o.center))
        inward = (o.center - new.center) @ o.normal
        assert 0.9 * o.radius < inward < 1.6 * o.radius  # one radius in along the (bent) axis


def test_an_explicit_clip_plane_cuts_its_end_there(carotid, tmp_path):
    path = tmp_path / "carotid.stl"
    clean = write_damaged(carotid, path, ())
    o = clean[0]
    point = o.center - 1.5 * o.radius * o.normal
    model = run_pipeline(path, until="openings", clip_planes=[{"point": point.tolist(), "normal": o.normal.tolist()}])
    assert len(model.ends) == 1
    new = min(model.openings, key=lambda q: np.linalg.norm(q.center - o.center))
    assert abs((new.center - point) @ o.normal) < 1e-6
    assert model.ends[0].removed == pytest.approx(1.5 * o.radius, rel=0.05)


def test_clip_planes_from_toml_and_flag(tmp_path):
    toml = tmp_path / "c.toml"
    toml.write_text('clip_planes = [{point = [1, 2, 3], normal = [0, 0, 1]}]\n')
    from vascfem.pipeline import MeshOptions
    assert MeshOptions.from_toml(toml).clip_planes == (((1.0, 2.0, 3.0), (0.0, 0.0, 1.0)),)
    assert ends.ClipPlanes("1 2 3 0 0 1; 4 5 6 1 0 0")[1] == ((4.0, 5.0, 6.0), (1.0, 0.0, 0.0))
    with pytest.raises(BadInputError, match="clip_planes"):
        ends.ClipPlanes([{"point": [1, 2], "normal": [0, 0, 1]}])


def test_a_cut_past_the_limit_is_refused_naming_the_end(carotid, tmp_path, capsys):
    path = tmp_path / "wavy.stl"
    write_damaged(carotid, path, ("wavy",))
    out = tmp_path / "mesh.msh"
    code = main(["mesh", str(path), "-o", str(out), "--max-clip", "0.2"])
    err = capsys.readouterr().err
    assert code == 2 and not out.exists()
    assert "no clean planar cut within 0.2 radii" in err and "the end at (" in err and "Traceback" not in err


def test_flat_caps_of_a_closed_surface_are_removed_where_they_were(carotid, tmp_path):
    openings = assign_caps(find_openings(carotid))
    closed = cap_openings(carotid, openings, warn=lambda m: None)
    path = tmp_path / "closed.stl"
    surface_io.write_surface(path, closed)
    model = run_pipeline(path, until="openings")
    assert [c.kind for c in model.ends] == ["cap removed"] * 3
    for o in openings:
        new = min(model.openings, key=lambda q: np.linalg.norm(q.center - o.center))
        assert np.linalg.norm(new.center - o.center) < 1e-6 * o.radius
        assert new.area == pytest.approx(o.area, rel=1e-6)
    assert model.reference.n_triangles == carotid.n_triangles


@pytest.mark.parametrize("capped", [0, 1, 2])
def test_a_flat_cap_on_an_open_surface_is_removed_where_it_was(carotid, tmp_path, capped):
    """One end closed by a capper (or the image border), the others cut open: the capped end is an end too."""
    openings = assign_caps(find_openings(carotid))
    path = tmp_path / "partly_capped.stl"
    surface_io.write_surface(path, cap_openings(carotid, openings[capped:capped + 1], warn=lambda m: None))
    model = run_pipeline(path, until="openings")
    assert [c.kind for c in model.ends] == ["cap removed"]
    assert np.linalg.norm(model.ends[0].center - openings[capped].center) < 1e-6 * openings[capped].radius
    assert model.reference.n_triangles == carotid.n_triangles
    for o in openings:  # the same openings, the inlet the same
        new = min(model.openings, key=lambda q: np.linalg.norm(q.center - o.center))
        assert np.linalg.norm(new.center - o.center) < 1e-6 * o.radius and new.role == o.role


@pytest.mark.parametrize("left_open", [0, 1])
def test_a_surface_open_at_one_end_only_is_opened_at_its_rounded_ends(carotid, left_open):
    """A segmentation exported closed and cut open by hand at one end: it cannot be meshed as it is, so its
    rounded ends are cut as on a closed surface; with two ends open, a rounded end is cut too (a vessel that ends
    inside the image: issue 28's corpus)."""
    clean = find_openings(carotid)
    blobs = [k for k in range(3) if k != left_open]
    opened, cuts = ends.open_ends(domed(carotid, which=blobs), centerlines=compute_centerlines)
    assert [c.kind for c in cuts] == ["tip cut", "tip cut"]
    openings = find_openings(opened)
    assert len(openings) == 3
    for o in clean:
        new = min(openings, key=lambda q: np.linalg.norm(q.center - o.center))
        assert off_the_vessel(carotid, o, area_centroid(opened.points[new.rim])) < 0.15
    stub = domed(carotid, which=blobs[:1])
    opened, cuts = ends.open_ends(stub, centerlines=compute_centerlines)
    assert [c.kind for c in cuts] == ["tip cut"] and len(find_openings(opened)) == 3
    new = min(find_openings(opened), key=lambda q: np.linalg.norm(q.center - clean[blobs[0]].center))
    assert off_the_vessel(carotid, clean[blobs[0]], area_centroid(opened.points[new.rim])) < 0.15


def test_a_lone_hole_in_a_closed_surface_is_filled_as_a_drop_out(carotid, tmp_path):
    """A closed segmentation with a small hole in its wall (0.6 mm in a 3 mm vessel, about one rim edge
    across): the hole is the only loop, and it is a drop-out (the wall lies across it, it is smaller
    than the vessel and spans under 1.6 rim edges), so the check fills it by itself, says so, and the
    closed surface opens at its three caps; naming it with --fill-hole gives the same."""
    from test_holes import punched

    openings = assign_caps(find_openings(carotid))
    path = tmp_path / "holed.stl"
    surface_io.write_surface(path, punched(cap_openings(carotid, openings, warn=lambda m: None),
                                           carotid.points.mean(axis=0), 0.6))
    for fill in ((), [0]):
        model = run_pipeline(path, until="openings", fill_hole=fill)
        (loop,) = model.check.loops
        assert loop.action == "hole" and any("filled 1 hole" in w for w in model.warnings)
        assert [c.kind for c in model.ends] == ["cap removed"] * 3 and len(model.openings) == 3


def test_a_closed_surface_with_flat_caps_and_rounded_tips_opens_at_every_end(carotid, tmp_path, capsys):
    """A segmentation can end a vessel at the image border (a flat cap) and let the others fade out (blobs)."""
    clean = assign_caps(find_openings(carotid))
    closed = domed(cap_openings(carotid, clean[:1], warn=lambda m: None))
    path, msh = tmp_path / "mixed.stl", tmp_path / "mixed.msh"
    surface_io.write_surface(path, closed)
    assert main(["mesh", str(path), "-o", str(msh), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["verification"]["passed"]
    stats, names = gmsh_check(msh)
    assert all(min_det > 0 for _, min_det in stats.values()) and names >= {"inlet", "outlet_1", "outlet_2"}
    opened, cuts = ends.open_ends(closed, centerlines=compute_centerlines)
    assert sorted(c.kind for c in cuts) == ["cap removed", "tip cut", "tip cut"]
    openings = find_openings(opened)
    assert len(openings) == 3
    for k, o in enumerate(clean):
        new = min(openings, key=lambda q: np.linalg.norm(q.center - o.center))
        if k == 0:  # the flat cap: removed where it was
            assert np.linalg.norm(area_centroid(opened.points[new.rim]) - area_centroid(carotid.points[o.rim])) < 1e-6
        else:
            assert off_the_vessel(carotid, o, area_centroid(opened.points[new.rim])) < 0.15, k


def test_a_closed_surface_without_ends_is_refused(tmp_path, capsys):
    import gmsh
    gmsh.initialize(["-noenv"])
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.occ.addSphere(0, 0, 0, 10)
        gmsh.model.occ.synchronize()
        gmsh.option.setNumber("Mesh.MeshSizeMax", 1.5)
        gmsh.model.mesh.generate(2)
        path = tmp_path / "sphere.stl"
        gmsh.write(str(path))
    finally:
        gmsh.finalize()
    out = tmp_path / "mesh.msh"
    code = main(["mesh", str(path), "-o", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and not out.exists()
    assert "closed" in err and "no vessel end" in err or "no identifiable vessel end" in err
    assert "Traceback" not in err


DOMES = [("carotid_bifurcation", 0.3, 0.0), ("carotid_bifurcation", 0.6, 15.0), ("carotid_bifurcation", 1.0, 0.0),
         ("carotid_bifurcation", 1.0, 25.0), ("carotid_bifurcation", 1.5, 0.0), ("cerebral_aneurysm", 0.3, 25.0),
         ("cerebral_aneurysm", 1.0, 0.0), ("cerebral_aneurysm", 1.5, 15.0),
         pytest.param("ica_tube", 0.3, 0.0, marks=pytest.mark.slow), pytest.param("ica_tube", 0.6, 15.0, marks=pytest.mark.slow),
         pytest.param("ica_tube", 1.0, 25.0, marks=pytest.mark.slow), pytest.param("ica_tube", 1.5, 0.0, marks=pytest.mark.slow)]
"""Blobs from short (0.3 R: a flat-topped end, whose geodesic tip lies on its rim) to long (1.5 R), tilted up to 25°;
the ICA's far end bends right behind it."""


@pytest.mark.parametrize("model_id, length, tilt", DOMES)
def test_domes_on_shared_models_are_cut_where_the_ends_were(model_id, length, tilt, manifest, data_dir):
    surface, _ = repair_surface(surface_io.read_surface(data_dir / f"{model_id}.stl",
                                                        scale=manifest[model_id]["scale_to_mm"]))
    clean = find_openings(surface)
    opened, cuts = ends.open_ends(domed(surface, length, tilt), centerlines=compute_centerlines)
    cuts = opened_ends(cuts, clean)
    assert len(cuts) == len(clean) and all(c.kind == "tip cut" for c in cuts)  # the aneurysm's sac is no tip
    assert all("dome's base" in c.reason for c in cuts)
    for o in clean:
        new = min(find_openings(opened), key=lambda q: np.linalg.norm(q.center - o.center))
        # the clean ends narrow 1-3% over their last 0.1-0.3 R: a cut lands at the rim or where the vessel is full
        offset = off_the_vessel(surface, o, area_centroid(opened.points[new.rim]))
        assert offset < 0.15, (o.radius, offset)  # measured: ≤ 0.07 R (0.32 R from the rim)
        assert abs(np.sqrt(new.area / o.area) - 1) < 0.06, (o.radius, np.sqrt(new.area / o.area))  # measured: ≤ 4.3%


def shouldered_tube(radius=2.0, length=6.0, shoulder=0.3, narrowing=0.025, dome=0.8, n=48):
    """Return a tube of `radius` open at z = 0 whose far end narrows by the fraction `narrowing` over a cosine
    shoulder, r = R (1 − narrowing (1 − cos πx) / 2), then closes by an ellipsoidal dome (lengths in R; rings
    about one edge apart, each turned half a step)."""
    h = 2 * np.pi * radius / n
    z = np.arange(0.0, (length + shoulder) * radius, h)
    r = radius * (1 - 0.5 * narrowing * (1 - np.cos(np.pi * np.clip((z - length * radius) / (shoulder * radius), 0, 1))))
    base, top = (length + shoulder) * radius, radius * (1 - narrowing)
    phi = np.linspace(0, np.pi / 2, int(np.ceil(0.5 * np.pi * np.hypot(dome * radius, top) / np.sqrt(2) / h)) + 1)[:-1]
    z, r = np.r_[z, base + dome * radius * np.sin(phi)], np.r_[r, top * np.cos(phi)]
    theta = 2 * np.pi * (np.arange(n)[None, :] + 0.5 * np.arange(len(z))[:, None]) / n
    points = np.c_[(r[:, None] * np.cos(theta)).ravel(), (r[:, None] * np.sin(theta)).ravel(), np.repeat(z, n)]
    a = np.arange(len(z) - 1)[:, None] * n + np.arange(n)[None, :]
    a1 = np.arange(len(z) - 1)[:, None] * n + (np.arange(n)[None, :] + 1) % n
    last = (len(z) - 1) * n + np.arange(n)
    triangles = np.vstack([np.c_[a.ravel(), a1.ravel(), (a + n).ravel()], np.c_[a1.ravel(), (a1 + n).ravel(), (a + n).ravel()],
                           np.c_[last, np.roll(last, -1), np.full(n, len(points))]])
    return Surface(np.vstack([points, [0.0, 0.0, base + dome * radius]]), triangles)


def test_section_radius_reads_the_loop_nearest_the_plane_point():
    """Two tubes (R 2 and 1) side by side: the plane's loop nearest its point, an ellipse when tilted."""
    n = 48
    polygon = np.sqrt(n * np.sin(2 * np.pi / n) / (2 * np.pi))  # a regular n-gon's area-equivalent radius / R
    big, small = shouldered_tube(2.0, narrowing=0.0, n=n), shouldered_tube(1.0, narrowing=0.0, n=n)
    both = Surface(np.vstack([big.points, small.points + [10.0, 0.0, 0.0]]),
                   np.vstack([big.triangles, small.triangles + big.n_points]))
    z = np.array([0.0, 0.0, 1.0])
    assert domes.section_radius(both, both.triangles, np.array([0.0, 0.0, 5.0]), z, 2.0) == pytest.approx(2 * polygon, rel=1e-3)
    assert domes.section_radius(both, both.triangles, np.array([10.0, 0.0, 3.0]), z, 1.0) == pytest.approx(polygon, rel=1e-3)
    tilted = np.array([np.sin(0.5), 0.0, np.cos(0.5)])
    assert domes.section_radius(both, both.triangles, np.array([0.0, 0.0, 5.0]), tilted, 2.0) == pytest.approx(
        2 * polygon / np.sqrt(np.cos(0.5)), rel=0.01)
    assert domes.section_radius(both, both.triangles, np.array([5.0, 0.0, 5.0]), z, 2.0) is None  # no loop near


@pytest.mark.parametrize("narrowing", [0.0, 0.025])
def test_a_dome_after_a_shoulder_is_cut_where_the_section_is_full(narrowing):
    """A segmentation's end narrows over a shoulder before its dome (the capped aorta's outlets 2-3% over 0.2-0.4 R),
    which the inclination contours do not see: the cut moves in from the dome's base to where the section's radius
    is tips.FULL × the tube's; without a shoulder it stays at the base."""
    R = 2.0
    opened, cuts = ends.open_ends(shouldered_tube(R, narrowing=narrowing), centerlines=compute_centerlines)
    (cut,) = cuts
    (new,) = [o for o in find_openings(opened) if o.center[2] > R]
    z = new.center[2] / R
    if narrowing:  # r(z) = FULL R at 6 + 0.3 arccos(1 − 2 (1 − FULL) / narrowing) / π
        full = 6.0 + 0.3 * np.arccos(1 - 2 * (1 - tips.FULL) / narrowing) / np.pi
        assert "behind its dome's base, where its section is full" in cut.reason
        assert abs(z - full) < 0.05, (z, full)  # measured: 0.02 R further in (the 48-gon's sections)
        assert np.sqrt(new.area / np.pi) > 0.99 * R  # at the dome's base: 0.975 R
    else:
        assert "at its dome's base" in cut.reason and abs(z - 6.3) < 0.05, z


def branch_with_a_rounded_end(path, radius=2.0, branch=1.2, reach=10.0, h=0.25):
    """Write to `path` a tube of `radius` along z, open at z = ±4 radius, with a side branch of radius `branch` along
    x that ends `reach` from the axis in a hemisphere (Gmsh's OCC union, edges about h): the dome's base is x = reach."""
    import gmsh
    gmsh.initialize(["-noenv"])
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        occ = gmsh.model.occ
        tube = occ.addCylinder(0, 0, -4 * radius, 0, 0, 8 * radius, radius)
        occ.fuse([(3, tube)], [(3, occ.addCylinder(0, 0, 0, reach, 0, 0, branch)), (3, occ.addSphere(reach, 0, 0, branch))])
        occ.synchronize()
        wall = [t for _, t in gmsh.model.getEntities(2) if abs(abs(occ.getCenterOfMass(2, t)[2]) - 4 * radius) > 1e-6]
        gmsh.model.addPhysicalGroup(2, wall)  # the tube's two end discs left out: its open ends
        gmsh.option.setNumber("Mesh.MeshSizeMax", h)
        gmsh.model.mesh.generate(2)
        gmsh.write(str(path))
    finally:
        gmsh.finalize()


def test_a_rounded_end_of_an_open_surface_is_cut_at_its_domes_base(tmp_path):
    """Issue 28: a vessel that ends inside the image (a blind end of the label) on a surface open at the image
    border elsewhere: its tip is found and cut at its dome's base, as on a closed surface, and warned about."""
    path = tmp_path / "branch.stl"
    branch_with_a_rounded_end(path)
    model = run_pipeline(path, until="openings")
    (cut,) = model.ends
    assert cut.kind == "tip cut" and "at its dome's base" in cut.reason
    assert any("tip cut at (" in w for w in model.warnings)
    assert len(model.openings) == 3
    new = max(model.openings, key=lambda o: o.center[0])
    assert abs(new.center[0] - 10.0) < 0.05 * 1.2 and np.linalg.norm(new.center[1:]) < 0.05 * 1.2  # measured: 0.003 R
    assert abs(new.normal[0]) > 0.999 and new.radius == pytest.approx(1.2, rel=0.02)
    assert {round(abs(o.center[2]), 6) for o in model.openings if o is not new} == {8.0}  # the open ends as they were


def test_an_aneurysm_sac_on_an_open_surface_is_wall_and_not_reported(manifest, data_dir):
    """The open aneurysm model's sac (and the bend beside it) are rounded tips away from every opening that open no
    tube: they stay wall, and since the surface is open at its five ends no end is reported left closed (it was: a
    false "left closed" warning on a surface whose ends the stage left as they were); the openings are its own."""
    path = data_dir / "cerebral_aneurysm.stl"
    model = run_pipeline(path, until="openings", scale=manifest["cerebral_aneurysm"]["scale_to_mm"])
    surface = repair_surface(surface_io.read_surface(path, scale=1000))[0]
    clean = find_openings(surface)
    assert model.ends == [] and len(model.openings) == len(clean) == 5
    for o in clean:
        assert min(np.linalg.norm(q.center - o.center) for q in model.openings) < 1e-9
    assert not any("left closed" in w for w in model.warnings)
    np.testing.assert_array_equal(model.reference.triangles, surface.triangles)


@pytest.mark.parametrize("length", [0.3, 1.0])
def test_rounded_tips_are_the_maxima_over_their_balls(carotid, length):
    """The tip search tests its ball only at edge-neighbour maxima: the same tips as testing every vertex."""
    from scipy.spatial import cKDTree

    s = domed(carotid, length)
    _, _, first, f = closed_ends.far_end_distance(s)
    near = cKDTree(s.points).query_ball_point(s.points, closed_ends.typical_radius(s))
    every = np.flatnonzero([f[i] >= f[n].max() for i, n in enumerate(near)])
    tips = closed_ends.rounded_tips(s)
    np.testing.assert_array_equal(tips, np.unique(np.r_[first, every]))
    assert len(tips) == 3


def test_an_aneurysm_sac_on_a_closed_surface_is_not_a_tip(manifest, data_dir, tmp_path):
    """The aneurysm with its five ends closed by domes: the domes are cut open, and the sac, a closed rounded end
    whose cut opens no tube, is left closed and reported in a warning (the surface's ends were not known; on the
    open model it is not: test_an_aneurysm_sac_on_an_open_surface_is_wall_and_not_reported)."""
    surface, _ = repair_surface(surface_io.read_surface(data_dir / "cerebral_aneurysm.stl", scale=1000))
    closed = domed(surface)
    tips = closed.points[closed_ends.rounded_tips(closed)]
    clean = find_openings(surface)
    sac = [t for t in tips if min(np.linalg.norm(t - o.center) / o.radius for o in clean) > 3]
    assert len(sac) == 1  # the geodesic tips are the 5 domes and the sac
    path = tmp_path / "closed.stl"
    surface_io.write_surface(path, closed)
    model = run_pipeline(path, until="openings")
    cuts = model.ends
    left = [c for c in cuts if c.kind == "left closed"]
    assert len(opened_ends(cuts, clean)) == 5 and len(find_openings(model.reference)) == 5
    assert len(left) == 1 and np.linalg.norm(left[0].center - sac[0]) < 1e-3  # the sac (radius 5.7) is reported...
    assert min(np.linalg.norm(c.center - sac[0]) for c in cuts if c.kind != "left closed") > 10  # ...and left closed
    assert "opens no tube" in left[0].reason or "no clean planar cut" in left[0].reason
    assert [w for w in model.warnings if "left closed at (" in w] == [f"{path}: {left[0].describe()}"]


def test_info_lists_the_sac_left_closed_apart_from_the_ends_it_opened(data_dir, tmp_path, capsys):
    surface, _ = repair_surface(surface_io.read_surface(data_dir / "cerebral_aneurysm.stl", scale=1000))
    path = tmp_path / "closed.stl"
    surface_io.write_surface(path, domed(surface))
    assert main(["info", str(path), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    left = [e for e in summary["ends"] if e["kind"] == "left closed"]
    assert len(left) == 1 and left[0]["cap_area"] == 0 and left[0]["length_removed"] == 0
    assert len(summary["ends"]) == 6 and len(summary["openings"]) == 5
    assert main(["info", str(path)]) == 0
    text = capsys.readouterr().out
    assert "ends opened or cut: 5" in text and text.count("left closed at") == 1 and "left as wall" in text


@pytest.mark.slow
def test_capped_aorta_opens_where_the_open_aorta_ends(data_dir, manifest, capsys):
    assert main(["info", str(data_dir / "abdominal_aorta_capped.stl"), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert len(summary["ends"]) == 3 and {e["kind"] for e in summary["ends"]} == {"tip cut"}
    for e in summary["ends"]:
        assert 0 < e["length_removed"] <= 2 * e["radius"]
    # Centres: the manifest's (the hand rims' vertex means) and the hand rims' area centroids, against our rims'
    # area centroids (ours have 39-83 points on this coarse wall, whose vertex mean moves up to 0.13 R).
    hand = surface_io.read_surface(data_dir / "abdominal_aorta.stl")
    model = run_pipeline(data_dir / "abdominal_aorta_capped.stl", until="openings")
    offsets, radii = [], []
    for loop in manifest["abdominal_aorta"]["surfaces"][0]["stats"]["loops"]:
        center, radius = np.array(loop["center"]), loop["mean_radius"]
        o = min(model.openings, key=lambda q: np.linalg.norm(q.center - center))
        h = min(find_openings(hand), key=lambda q: np.linalg.norm(q.center - center))
        ours = area_centroid(model.reference.points[o.rim])
        offsets += [np.linalg.norm(ours - center) / radius, np.linalg.norm(ours - area_centroid(hand.points[h.rim])) / radius]
        radii.append(np.sqrt(o.area / np.pi) / loop["equiv_radius_from_area"])
    assert max(abs(r - 1) for r in radii) < 0.05, radii  # measured: 1.6%, 1.3%, 1.2%
    # measured: 0.069 / 0.076 (inlet), 0.060 / 0.058 and 0.086 / 0.052 R (outlets); the outlets' cuts lie 0.15, 0.11 R
    # behind their domes' bases, where the sections are full (at the bases: 0.088 / 0.091 and 0.150 / 0.123 R)
    assert max(offsets) < 0.1, offsets


@pytest.mark.slow
def test_capped_aorta_meshes_with_defaults_and_is_gmsh_valid(data_dir, tmp_path, capsys):
    msh = tmp_path / "mesh.msh"
    assert main(["mesh", str(data_dir / "abdominal_aorta_capped.stl"), "-o", str(msh), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["verification"]["passed"]
    stats, names = gmsh_check(msh)
    assert all(min_det > 0 for _, min_det in stats.values()), stats
    assert names == {"wall", "inlet", "outlet_1", "outlet_2", "core", "boundary_layer"}


def test_ends_cut_open_take_flow_extensions(data_dir):
    """The cuts leave rim points whose neighbours all lie on the rim (ear triangles): their wall direction is
    undefined, and the extension's points had come out NaN (then 'two moved ends are nearest to the same
    opening')."""
    model = run_pipeline(data_dir / "abdominal_aorta_capped.stl", until="extensions", flow_extension_outlet=5.0)
    assert np.isfinite(model.reference.points).all()
    assert len(model.extensions) == 2 and len(model.openings) == 3
    for e in model.extensions:
        moved = next(q for q in model.openings if q.cap_id == e.cap_id).center - e.center
        assert abs(moved @ e.direction - 5.0 * e.radius) < 0.05 * 5.0 * e.radius


def test_provisional_tip_holes_never_touch_a_rim_a_cap_or_each_other(carotid):
    """A "tip" one ring from an open end's rim (on a coarse wall, the rim's own corner: the coarsened aorta
    of test_architecture was refused, "two open ends touch") or beside an earlier tip is dropped; one far
    from every end is kept."""
    rim = boundary_loops(carotid.triangles)[0]
    beside_rim = np.setdiff1d(carotid.triangles[np.isin(carotid.triangles, rim[:1]).any(axis=1)], rim)[0]
    from scipy.spatial import cKDTree

    rims = np.concatenate(boundary_loops(carotid.triangles))
    far = int(np.argmax(cKDTree(carotid.points[rims]).query(carotid.points)[0]))  # farthest from every rim
    ring = np.setdiff1d(carotid.triangles[(carotid.triangles == far).any(axis=1)], [far])
    beside_far = next(int(v) for v in ring if v not in rim)
    kept = ends._off_the_rims(carotid, np.array([beside_rim, far, beside_far]), [])
    assert kept.tolist() == [far]
    cap = np.flatnonzero((carotid.triangles == far).any(axis=1))
    assert ends._off_the_rims(carotid, np.array([far]), [cap]).tolist() == []
