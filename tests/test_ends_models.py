"""Flow extensions and damaged ends on every shared model, not only the carotid (issue 14, items 1 and 3).

Flow extensions: every end of each model extended F radii (F = 5 along the normals; F = 10 along the
centerlines with the section preserved; F = 1 along the aorta's centerlines, whose outlet_1 is 18.7°
off its normal), each new cap checked as the issue asks on the carotid. The ICA's inlet, whose
centerline leaves it 46° off its normal, is refused. Damaged ends: one end at a time made wavy,
oblique (a plane tilted 30°) or ragged by `test_ends.damaged`, and cut by the ends stage. The ICA's
inlet opens onto a bend: the generator's plane and its 3 R ball remove wall 4 R deep along the
centerline there, and the stage rightly refuses it.

Measured on every end, every F in (1, 3, 5, 10), both directions and both shapes, and every end
damaged each way (scratch; numbers in the branch's report).
"""

import json

import numpy as np
import pytest
from scipy.spatial import cKDTree

from test_ends import damaged, opened_ends
from test_pipeline import gmsh_check
from vascfem.app.cli import main
from vascfem.errors import BadInputError
from vascfem.geometry.intersections import self_intersections
from vascfem.geometry.topology import boundary_loops, triangle_components
from vascfem.model import Surface
from vascfem.pipeline import run_pipeline
from vascfem.surface import extensions
from vascfem.surface import io as surface_io
from vascfem.surface.check import repair_surface
from vascfem.surface.openings import find_openings
from vascfem.surface.trim import subset

FAST = dict(rel=0.5, boundary_layer=1, order=1)
"""Coarse options for the stages after the extensions: the new rims do not depend on them, and the sizing is
R_el × the radius at any R_el."""
FAST_FLAGS = [f"--{k.replace('_', '-')}={v}" for k, v in FAST.items()]


@pytest.fixture(scope="module")
def models(data_dir, manifest):
    """Return model id -> (path, scale, the model up to its openings), loaded once per module."""
    cache = {}

    def get(model_id):
        if model_id not in cache:
            path, scale = data_dir / f"{model_id}.stl", manifest[model_id]["scale_to_mm"]
            cache[model_id] = path, scale, run_pipeline(path, until="openings", scale=scale)
        return cache[model_id]
    return get


def nearest(openings, center):
    """Return the opening (or end cut) whose centre is nearest to `center`."""
    return min(openings, key=lambda o: np.linalg.norm(o.center - center))


EXTENSIONS = [(m, 5.0, "normal", "transition") for m in ("ica_tube", "carotid_bifurcation", "cerebral_aneurysm",
                                                            "abdominal_aorta", "cerebral_arteries")] + \
             [(m, 10.0, "centerline", "preserve") for m in ("carotid_bifurcation", "cerebral_aneurysm",
                                                              "abdominal_aorta", "cerebral_arteries")] + \
             [("abdominal_aorta", 1.0, "centerline", "transition")]


@pytest.mark.parametrize("model_id, F, direction, shape", EXTENSIONS)
def test_every_end_is_extended_F_radii_out_to_a_round_cap(models, model_id, F, direction, shape):
    path, scale, plain = models(model_id)
    model = run_pipeline(path, until="extensions", scale=scale, flow_extension_inlet=F, flow_extension_outlet=F,
                         flow_extension_direction=direction, flow_extension_shape=shape)
    assert [(o.cap_id, o.name) for o in model.openings] == [(o.cap_id, o.name) for o in plain.openings]
    assert len(model.extensions) == len(plain.openings)
    surface = model.reference
    for old, new, e in zip(plain.openings, model.openings, model.extensions):
        assert e.length == e.asked == pytest.approx(F * old.radius), old.name  # none shortened on the shared models
        d = old.normal if direction == "normal" else e.direction
        offset = new.center - old.center
        assert offset @ d == pytest.approx(F * old.radius, rel=0.05), old.name
        assert np.linalg.norm(offset - (offset @ d) * d) < 0.05 * F * old.radius, old.name
        assert new.normal @ d > 0.999, old.name
        rim = surface.points[new.rim] - new.center
        if shape == "transition":
            r = np.linalg.norm(rim, axis=1)
            assert np.ptp(r) / r.mean() <= 0.02, old.name  # 0 now; 0.07 (ICA) to 0.41 (aneurysm) spread by arc length
        else:  # the end's own section, moved out along d (its edges split where the rim has under MIN_RING points)
            section = surface.points[old.rim] - old.center
            section -= np.outer(section @ d, d)
            assert len(rim) == extensions.ring_size(len(old.rim))
            assert cKDTree(rim).query(section)[0].max() < 1e-9 * old.radius, old.name
        assert any(f"flow extension at the {old.name} " in w for w in model.warnings)
    assert len(self_intersections(surface)) == 0


@pytest.mark.parametrize("model_id", ["ica_tube", "cerebral_aneurysm", "abdominal_aorta",
                                      pytest.param("cerebral_arteries", marks=pytest.mark.slow)])
def test_remeshed_caps_are_round_and_the_centerlines_and_sizing_run_through_the_extensions(models, model_id):
    """The sizing on the extension is R_el × the circle's radius R; at an elliptic end the inscribed radius is
    smaller (the aneurysm's outlet_4: the end's sizing is 16% under the extension's)."""
    path, scale, plain = models(model_id)
    F = 5.0
    model = run_pipeline(path, until="remesh", scale=scale, flow_extension_inlet=F, flow_extension_outlet=F, **FAST)
    surface, cl = model.surface, model.centerlines
    ends = np.array([cl.points[line[i]] for line in cl.lines for i in (0, -1)])
    wall = np.unique(model.capped.triangles[model.capped.ids == 1])
    for old, new in zip(plain.openings, model.openings):
        loops = boundary_loops(surface.triangles[surface.ids == new.cap_id])
        assert len(loops) == 1
        r = np.linalg.norm(surface.points[loops[0]] - new.center, axis=1)
        assert np.ptp(r) / r.mean() <= 0.02, old.name
        assert np.linalg.norm(ends - new.center, axis=1).min() < 0.05 * old.radius, old.name
        x = model.capped.points[wall] - old.center
        s = x @ old.normal
        near = np.linalg.norm(x - np.outer(s, old.normal), axis=1) < 1.5 * old.radius
        on_extension = model.sizing[wall][near & (s > 2 * old.radius) & (s < (F - 0.5) * old.radius)]
        assert np.median(on_extension) == pytest.approx(FAST["rel"] * old.radius, rel=0.05), old.name
    assert len(self_intersections(surface)) == 0


def test_an_extension_along_a_centerline_far_off_the_ends_normal_is_refused_naming_the_end(models, tmp_path, capsys):
    """The ICA's inlet opens onto a bend: its centerline leaves it 46° off its normal; the tube cannot turn that far
    at the rim and crosses itself 0.06 R out (it was a NaN tube before: two points of that rim are ears)."""
    path, scale, plain = models("ica_tube")
    out = tmp_path / "ica.msh"
    code = main(["mesh", str(path), "-o", str(out), "--flow-extension-inlet", "5",
                 "--flow-extension-direction", "centerline"] + FAST_FLAGS)
    err = capsys.readouterr().err
    assert code == 2 and list(tmp_path.iterdir()) == []
    inlet = plain.openings[0]
    assert f"flow extension at the inlet (cap id {inlet.cap_id}" in err and "crosses itself" in err
    assert "° from the end's normal" in err and "Traceback" not in err
    model = run_pipeline(path, until="extensions", flow_extension_inlet=5.0, flow_extension_outlet=5.0)
    assert len(self_intersections(model.reference)) == 0  # along the normals it extends cleanly


@pytest.mark.slow
def test_extended_cerebral_arteries_mesh_gmsh_valid(models, tmp_path, capsys):
    """The hardest: nine ends, outlets of radius 0.45-0.96 mm 7.5 R apart at the closest."""
    path, scale, plain = models("cerebral_arteries")
    msh = tmp_path / "arteries.msh"
    code = main(["mesh", str(path), "--scale", str(scale), "--flow-extension-inlet", "5", "--flow-extension-outlet",
                 "5", "-o", str(msh), "--json"] + FAST_FLAGS)
    summary = json.loads(capsys.readouterr().out)
    assert code == 0 and summary["verification"]["passed"]
    stats, names = gmsh_check(msh)
    assert all(min_det > 0 for _, min_det in stats.values()), stats
    assert names >= {"wall", "inlet"} | {f"outlet_{k}" for k in range(1, 9)}


def damaged_end(surface: Surface, opening, kind: str, rng) -> Surface:
    """Return `surface` with the end `opening` damaged by `test_ends.damaged`, keeping only the damage connected
    to that end's rim: the generator removes triangles by a plane within 3 R of the end's centre, which on a bend
    (the ICA's, the arteries' inlet) also takes wall across the bend."""
    marked = Surface(surface.points, surface.triangles, np.arange(surface.n_triangles))
    removed = np.ones(surface.n_triangles, dtype=bool)
    removed[damaged(marked, opening, kind, rng).ids] = False
    gone = np.flatnonzero(removed)
    _, label = triangle_components(surface.triangles[gone])
    at_end = np.isin(surface.triangles[gone], opening.rim).any(axis=1)
    drop = np.zeros(surface.n_triangles, dtype=bool)
    drop[gone[np.isin(label, label[at_end])]] = True
    return subset(surface, ~drop)


@pytest.fixture(scope="module")
def repaired(data_dir, manifest):
    """Return model id -> the repaired surface (in mm) and its clean openings, loaded once per module."""
    cache = {}

    def get(model_id):
        if model_id not in cache:
            scale = manifest[model_id]["scale_to_mm"]
            surface, _ = repair_surface(surface_io.read_surface(data_dir / f"{model_id}.stl", scale=scale))
            cache[model_id] = surface, find_openings(surface)
        return cache[model_id]
    return get


def write_damaged_end(repaired, model_id, end, kind, path):
    """Write the model with end number `end` (as find_openings orders them) damaged by `kind`; return that clean end."""
    surface, clean = repaired(model_id)
    surface_io.write_surface(path, damaged_end(surface, clean[end], kind, np.random.default_rng(1)))
    return clean[end]


CUTS = [("cerebral_aneurysm", 0, "wavy"), ("cerebral_aneurysm", 1, "ragged"), ("cerebral_aneurysm", 2, "oblique"),
        ("abdominal_aorta", 0, "wavy"), ("abdominal_aorta", 1, "ragged"), ("abdominal_aorta", 2, "oblique"),
        ("ica_tube", 1, "wavy"), ("ica_tube", 1, "ragged"),
        ("cerebral_arteries", 1, "wavy"), ("cerebral_arteries", 4, "ragged")]
"""The arteries' outlet 1 (R 0.96) is 7.5 R from the next end, its outlet 4 (R 0.60) 8.7 R."""


@pytest.mark.parametrize("model_id, end, kind", CUTS)
def test_a_damaged_end_is_cut_planar_within_two_radii(repaired, model_id, end, kind, tmp_path):
    path = tmp_path / f"{model_id}_{end}_{kind}.stl"
    o = write_damaged_end(repaired, model_id, end, kind, path)
    model = run_pipeline(path, until="openings")
    assert [c.kind for c in opened_ends(model.ends, repaired(model_id)[1])] == ["clipped"]  # the sac left closed
    cut, R = next(c for c in model.ends if c.kind == "clipped"), o.radius
    assert 0 < cut.removed <= 2 * R, cut.removed / R
    assert any("clipped at" in w and f"removed {cut.removed:.3g} mm" in w for w in model.warnings)
    new = nearest(model.openings, o.center)
    assert np.abs((model.reference.points[new.rim] - new.center) @ new.normal).max() < 1e-6 * R
    assert abs(new.radius / R - 1) < 0.1 and np.linalg.norm(new.center - o.center) < 2.5 * R
    assert len(model.openings) == len(repaired(model_id)[1])


@pytest.mark.parametrize("model_id, end", [("cerebral_aneurysm", 4),
                                           pytest.param("cerebral_arteries", 7, marks=pytest.mark.slow)])
def test_an_end_whose_first_clean_cut_lies_past_two_radii_is_refused_naming_it(repaired, model_id, end, tmp_path):
    """30° oblique damage reaching 1.97 R in: the first clean plane is 2.16-2.19 R in. The limit counts in the
    radius of the section left (the vessel's), not in the damaged rim's (1.09-1.12 R), which had let 2.0-2.1 R
    through; --max-clip lets the user allow it."""
    path = tmp_path / "oblique.stl"
    o = write_damaged_end(repaired, model_id, end, "oblique", path)
    with pytest.raises(BadInputError, match=r"the end at \(.*no clean planar cut within 2 radii"):
        run_pipeline(path, until="openings")
    model = run_pipeline(path, until="openings", max_clip=2.5)
    (cut,) = opened_ends(model.ends, repaired(model_id)[1])  # the aneurysm's sac is left closed
    assert 2 * cut.radius < cut.removed <= 2.5 * cut.radius and abs(cut.radius / o.radius - 1) < 0.1


@pytest.mark.parametrize("model_id, end", [("abdominal_aorta", 0), ("ica_tube", 1), ("cerebral_arteries", 1)])
def test_an_oblique_end_left_planar_is_capped_as_it_is(repaired, model_id, end, tmp_path):
    """Whole triangles beyond a plane tilted 30° leave a rim within STRAY of its plane that flattens with no
    triangle turned over: the stage leaves it (the cap is 30° off the vessel's normal plane)."""
    path = tmp_path / "oblique.stl"
    o = write_damaged_end(repaired, model_id, end, "oblique", path)
    model = run_pipeline(path, until="cap")
    assert model.ends == []
    new = nearest(model.openings, o.center)
    assert np.degrees(np.arccos(new.normal @ o.normal)) == pytest.approx(30, abs=5)
    assert (model.capped.ids >= 1).all() and len(boundary_loops(model.capped.triangles)) == 0


@pytest.mark.parametrize("kind", ["wavy", "oblique"])
def test_a_damaged_end_on_a_bend_is_refused_naming_it(repaired, tmp_path, capsys, kind):
    """The ICA's inlet: the damage reaches 4.1 R along the centerline into the bend; no cut within 2 R is clean."""
    path, out = tmp_path / "ica.stl", tmp_path / "ica.msh"
    write_damaged_end(repaired, "ica_tube", 0, kind, path)
    code = main(["mesh", str(path), "-o", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and not out.exists()
    assert "the end at (" in err and "no clean planar cut within 2 radii" in err and "Traceback" not in err


@pytest.mark.slow
@pytest.mark.parametrize("model_id, damages, flags", [
    ("cerebral_aneurysm", ((3, "wavy"), (2, "oblique"), (1, "ragged")), []),
    ("cerebral_arteries", ((1, "wavy"), (5, "oblique"), (4, "ragged")), FAST_FLAGS)])
def test_damaged_models_mesh_and_are_gmsh_valid(repaired, model_id, damages, flags, tmp_path, capsys):
    """With defaults (the arteries with FAST flags: with defaults they mesh too, Gmsh-valid, in 67 s)."""
    surface, clean = repaired(model_id)
    rng = np.random.default_rng(1)
    for end, kind in damages:  # ragged last: its rim may touch itself, which find_openings refuses
        surface = damaged_end(surface, nearest(find_openings(surface), clean[end].center), kind, rng)
    path, msh = tmp_path / "damaged.stl", tmp_path / "damaged.msh"
    surface_io.write_surface(path, surface)
    code = main(["mesh", str(path), "-o", str(msh), "--json"] + flags)
    summary = json.loads(capsys.readouterr().out)
    assert code == 0 and summary["verification"]["passed"]
    stats, names = gmsh_check(msh)
    assert all(min_det > 0 for _, min_det in stats.values()), stats
    assert names >= {"wall", "inlet"} | {f"outlet_{k}" for k in range(1, len(clean))}
    model = run_pipeline(path, until="openings")
    assert len(opened_ends(model.ends, clean)) == len(damages)
    for cut in model.ends:
        assert cut.removed <= 2 * nearest(clean, cut.center).radius
