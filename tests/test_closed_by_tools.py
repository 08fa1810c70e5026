"""Closed vessel surfaces as users' tools export them (issue 14, item 2): `open_ends` must open every end
where the tool closed it, and the surface must mesh with default options.

1. Capper caps (`caps.py`: VMTK's vmtksurfacecapper styles, made without VMTK) on the open shared models:
   each end must open within OFFSET_CAP × R of the clean opening (the rims' area centroids; a smooth cap's tip,
   of the vessel between the clean rim and its first full section: `test_ends.off_the_vessel`), its radius
   within RADIUS_CAP. Compared in scratch with the shared models capped by VMTK 1.5.2 itself: `caps.simple_capped`
   gives VMTK's simple triangles (170 of 170 on the aneurysm), and `open_ends` gives the same openings or the
   same error on VMTK's simple and centerpoint caps as on ours, on all five models, and on the saddle fans
   but for the ICA (VMTK's: 0.64 R off, ours: refused). VMTK's smooth caps are 0.44 R high on the aorta
   and 0.55-0.67 R on the others, near our BULGE-high ellipsoid (within 0.04 R), yet its aorta inlet opens
   0.138 R off where ours opens 0.005 R off: that VMTK case is not reproduced here.
2. Segmentations as 3D Slicer exports them (`marching.slicer_export`: the closed marching-cubes surface of
   test_segmented_closed.py, decimated and windowed-sinc smoothed with Slicer's VTK filters and settings):
   each vessel end must open within OFFSET_SEG × R of where the crop plane cut it (`where_the_crop_cuts`),
   its radius within RADIUS_SEG; the aneurysm's sac stays closed.

The cases that fail on the code of this commit are strict xfails whose reason gives the diagnosis (which
end, which step of `vascfem.surface.ends`, the numbers measured).
"""

import contextlib
import io

import numpy as np
import pytest

from caps import BULGE, centerpoint_capped, simple_capped, smooth_capped, warped
from marching import closed_segmentation, slicer_export, where_the_crop_cuts
from test_ends import area_centroid, off_the_vessel, opened_ends
from test_pipeline import gmsh_check
from vascfem.app.cli import main
from vascfem.centerlines.compute import compute_centerlines
from vascfem.geometry.topology import boundary_loops, edge_valence, triangle_components, triangle_normals
from vascfem.model import Surface
from vascfem.surface import closed_ends, ends
from vascfem.surface import io as surface_io
from vascfem.surface.check import repair_surface
from vascfem.surface.openings import find_openings

OFFSET_CAP, RADIUS_CAP = 0.1, 0.05
"""A capped end opens within this × R of the clean opening, its disc radius √(A/π) within this fraction."""

OFFSET_SEG, RADIUS_SEG = 0.5, 0.10
"""A segmented end opens within this × R of where the crop plane cut it, its radius within this fraction
(as test_segmented_closed.py asks of the unsmoothed segmentations)."""

SADDLE = 0.08
"""The not-quite-planar rims: each rim bent into a saddle straying this × R from its plane (`caps.warped`)."""

STYLES = {"simple": simple_capped, "centerpoint": centerpoint_capped, "smooth": smooth_capped,
          "saddle-fan": lambda s: centerpoint_capped(warped(s, SADDLE))}

SADDLE_CUT = (
    "a fan on a rim bent into a saddle ±0.08 R off its plane is cut off by a plane behind its lowest points "
    "(`_cut_near_cap`), and that opening lies {o} R from the rim's centre: the saddle's own stray, past OFFSET_CAP")

XFAIL_CAPS = {
    ("saddle-fan", "abdominal_aorta"): (
        "the aorta's saddle fans (R 4.4-7.7) are not found as nearly flat caps (no seed of SEED_AREA grows into a "
        "whole fan in CAP_ROUNDS), so all 3 ends are 'tip cut' at their dome_base: 0.18, 0.20, 0.14 R from the "
        "clean openings"),
    ("saddle-fan", "cerebral_aneurysm"): SADDLE_CUT.format(o="0.054-0.106"),
    ("saddle-fan", "ica_tube"): SADDLE_CUT.format(o="0.078 and 0.104"),
}
"""The failures of the code of this commit (measured with scratch runs; see the module docstring)."""

EXPECTED_KIND = {"simple": "cap removed", "centerpoint": "cap removed", "smooth": "tip cut"}
"""The branch of `open_ends` that must open each end: a capper's flat caps are removed, exactly where the ends were
or, on a rim that strays from its plane, by a plane just behind them (a saddle fan may be removed or cut: it is no
flat cap, and cutting it as a tip opens the end close enough)."""

CAP_MODELS = ["carotid_bifurcation", "abdominal_aorta", "cerebral_aneurysm", "ica_tube"]

CAP_CASES = [pytest.param(style, model_id, id=f"{style}-{model_id}",
                          marks=[pytest.mark.xfail(strict=True, reason=XFAIL_CAPS[style, model_id])]
                          if (style, model_id) in XFAIL_CAPS else [])
             for style in STYLES for model_id in CAP_MODELS]
CAP_CASES += [pytest.param(style, "cerebral_arteries", id=f"{style}-cerebral_arteries", marks=[pytest.mark.slow, *mark])
              for style, mark in [
                  ("simple", []), ("centerpoint", []),
                  ("smooth", [pytest.mark.xfail(strict=True, reason=(
                      "every end 'tip cut' at or behind its dome's base; on ends of 1.6-3 mean edges per radius, end 8 "
                      "(R 0.45) opens 0.16 R off the clean vessel (0.47 R behind its rim) and end 4 (R 0.59) 0.10 R, and "
                      "the radii of ends 5 and 8 are 5.5% and 7.0% large (VMTK's smooth caps: 0.03-0.13 R, and end 5 "
                      "2.16 R); before tip_radii measured each end's own radius, end 5 opened 2.16 R off"))])]]
"""cerebral_arteries, 9 ends: slow (7-11 CPU s per style)."""


@pytest.fixture(scope="module")
def clean(manifest, data_dir):
    """Return model id -> the open shared model in mm, repaired as the pipeline reads it, made once."""
    made = {}

    def make(model_id):
        if model_id not in made:
            path = data_dir / manifest[model_id]["surfaces"][0]["file"]
            made[model_id] = as_read(surface_io.read_surface(path, scale=manifest[model_id]["scale_to_mm"]))
        return made[model_id]
    return make


def as_read(surface: Surface) -> Surface:
    """Return the surface repaired as `vascfem mesh` reads it (vtkDecimatePro leaves a few double-sided fins at 80%)."""
    return repair_surface(surface)[0]


def _closed_one_piece(surface: Surface) -> bool:
    """Return whether the surface is closed, manifold and one piece."""
    return (not boundary_loops(surface.triangles) and set(edge_valence(surface.triangles)[2].tolist()) == {2}
            and triangle_components(surface.triangles)[0] == 1)


def test_the_capper_styles_close_every_end_as_vmtk_does(clean):
    """simple: no new points, n − 2 triangles per rim of n; centerpoint: one new point and n triangles per rim;
    smooth: a cap BULGE × R high; saddle-fan: the rim strays SADDLE × R from its plane and the fan is not flat."""
    surface = clean("carotid_bifurcation")
    openings = find_openings(surface)
    rims = sum(len(o.rim) for o in openings)
    closed = {name: make(surface) for name, make in STYLES.items()}
    assert all(_closed_one_piece(s) for s in closed.values())
    assert closed["simple"].n_points == surface.n_points
    assert closed["simple"].n_triangles - surface.n_triangles == rims - 2 * len(openings)
    assert closed["centerpoint"].n_points - surface.n_points == len(openings)
    assert closed["centerpoint"].n_triangles - surface.n_triangles == rims
    for o in openings:
        height = (closed["smooth"].points - o.center) @ o.normal
        near = np.linalg.norm(closed["smooth"].points - o.center, axis=1) < 1.5 * o.radius
        assert height[near].max() == pytest.approx(BULGE * o.radius, rel=1e-6)
    bent = warped(surface, SADDLE)
    fan = closed["saddle-fan"]
    for o in find_openings(bent):
        stray = np.abs((bent.points[o.rim] - o.center) @ o.normal).max() / o.radius
        assert 0.8 * SADDLE < stray < 1.2 * SADDLE  # (about the bent rim's own centre and plane)
        tris = fan.triangles[np.isin(fan.triangles, o.rim).sum(axis=1) == 2]  # the fan's triangles
        n = triangle_normals(fan.points, tris)
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        assert np.degrees(np.arccos((n @ o.normal).min())) > 5 * closed_ends.FLAT_DEG


@pytest.mark.parametrize("style, model_id", CAP_CASES)
def test_open_ends_opens_capper_caps_where_the_ends_were(style, model_id, clean):
    surface = clean(model_id)
    openings = find_openings(surface)
    opened, cuts = ends.open_ends(as_read(STYLES[style](surface)), centerlines=compute_centerlines)
    cuts = opened_ends(cuts, openings)  # the aneurysm's sac is left closed
    new = find_openings(opened)
    assert len(cuts) == len(new) == len(openings)
    if style in EXPECTED_KIND:
        assert {c.kind for c in cuts} == {EXPECTED_KIND[style]}
    matched = set()
    for o in openings:
        k = int(np.argmin([np.linalg.norm(q.center - o.center) for q in new]))
        matched.add(k)
        ours = area_centroid(opened.points[new[k].rim])
        # a tip is cut at its dome's base or behind it, where the section is full; a cap is removed where it was
        offset = (off_the_vessel(surface, o, ours) if EXPECTED_KIND.get(style) == "tip cut" else
                  np.linalg.norm(ours - area_centroid(surface.points[o.rim])) / o.radius)
        assert offset < OFFSET_CAP, (o.radius, offset)
        assert abs(np.sqrt(new[k].area / o.area) - 1) < RADIUS_CAP, (o.radius, np.sqrt(new[k].area / o.area))
    assert len(matched) == len(openings)


@pytest.mark.slow
def test_a_tips_radius_is_its_own_vessels_on_small_branches(clean, monkeypatch):
    """On the arteries (end radii 0.45-2.77 mm, typical radius 2V/A 1.8 mm) each smooth-capped end's radius is measured
    its own radii in (`tips.tip_radii`), not the typical radius's: it lies within 0.7-1.15 × the clean end's radius
    (measured 0.78-1.02; at 2-4 typical radii in, end 5 (R 0.52) measured 2.0 ×, past its junction)."""
    surface = clean("cerebral_arteries")
    openings = find_openings(surface)
    measured = []

    def logged(s, tips, axes):
        radii = tip_radii(s, tips, axes)
        measured.extend((min(openings, key=lambda o: np.linalg.norm(o.center - q.center)), r) for q, r in zip(tips, radii))
        return radii

    tip_radii = ends.tip_radii
    monkeypatch.setattr(ends, "tip_radii", logged)
    ends.open_ends(as_read(smooth_capped(surface)), centerlines=compute_centerlines)
    assert {id(o) for o, _ in measured} == {id(o) for o in openings}
    ratios = [r / o.radius for o, r in measured]
    assert 0.7 < min(ratios) and max(ratios) < 1.15, ratios


def _mesh_is_gmsh_valid(surface: Surface, n_ends: int, tmp_path) -> None:
    """Mesh `surface` (mm) with `vascfem mesh` and default options; assert the run passes verification and every
    element of the .msh has a positive minDetJac by Gmsh, with one named cap per end."""
    path, msh = tmp_path / "closed.stl", tmp_path / "mesh.msh"
    surface_io.write_surface(path, surface)
    err = io.StringIO()
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
        code = main(["mesh", str(path), "-o", str(msh)])
    assert code == 0, err.getvalue()
    stats, names = gmsh_check(msh)
    assert set(stats) == {"Tetrahedron 10", "Prism 18"}
    assert all(min_det > 0 for _, min_det in stats.values()), stats
    assert names == {"wall", "inlet", "core", "boundary_layer"} | {f"outlet_{k}" for k in range(1, n_ends)}


MESHED_CAPS = [("simple", "cerebral_aneurysm"), ("centerpoint", "ica_tube"), ("centerpoint", "abdominal_aorta"),
               ("smooth", "carotid_bifurcation"), ("saddle-fan", "carotid_bifurcation")]
"""One full mesh per way an end is opened (a nearly flat cap cut off, a flat cap removed, a dome cut, a saddle
fan), on the models where it happens: every style on every model would take most of the CI's half hour."""


@pytest.mark.slow
@pytest.mark.parametrize("style, model_id", MESHED_CAPS)
def test_capper_capped_surfaces_mesh_with_defaults_and_are_gmsh_valid(style, model_id, clean, tmp_path):
    surface = clean(model_id)
    _mesh_is_gmsh_valid(STYLES[style](surface), len(find_openings(surface)), tmp_path)


SEG_SPACING = 0.2
"""Voxel spacing of the segmentations: this × the smallest end radius (as test_segmented_closed.py)."""

SEG_CASES = {  # (smoothing factor, decimation): Slicer's default is (0.5, 0); its slider's usual range 0.3-0.7
    "smooth0.5": (0.5, 0.0), "smooth0.3": (0.3, 0.0), "smooth0.7": (0.7, 0.0),
    "smooth0.5-decimated50%": (0.5, 0.5), "smooth0.5-decimated80%": (0.5, 0.8)}

XFAIL_SEG = {
    ("abdominal_aorta", "smooth0.5-decimated50%"): (
        "outlet 1 (R 4.41) is cut at its dome_base found 0.45 R in (20.8° tilted) and opens 0.501 R from where "
        "the crop plane cut it: just past OFFSET_SEG on a wall decimated to 7344 triangles"),
    ("abdominal_aorta", "smooth0.5-decimated80%"): (
        "dome_base on a wall decimated to 2936 triangles: the outlets open 0.88 and 0.57 R from where the crop "
        "planes cut them (outlet 1 0.61 R at its dome's base; past the shoulder the first clean cut lies 0.13 R in)"),
    ("carotid_bifurcation", "smooth0.5-decimated80%"): (
        "outlet 1 (R 1.35): dome_base finds no closed contours of inclination on the dome decimated to 10334 "
        "triangles, and the fallback scan's first clean cut (TAPER) lies 0.87 R in (1.13 mm removed); outlet 2 "
        "0.51 R"),
    ("cerebral_aneurysm", "smooth0.5-decimated80%"): (
        "dome_base on a wall decimated to 31200 triangles: ends 3-5 open 0.55-0.69 R from where the crop "
        "planes cut them"),
}


def _seg_param(model_id, name):
    marks = [pytest.mark.slow] if model_id == "cerebral_aneurysm" else []  # 156k triangles: 3-18 CPU s per case
    if (model_id, name) in XFAIL_SEG:
        marks.append(pytest.mark.xfail(strict=True, reason=XFAIL_SEG[model_id, name]))
    return pytest.param(model_id, name, id=f"{model_id}-{name}", marks=marks)


SEG_MODELS = ["carotid_bifurcation", "abdominal_aorta", "cerebral_aneurysm"]


@pytest.fixture(scope="module")
def segmentation(manifest, data_dir):
    """Return model id -> (closed marching-cubes surface in mm, facts, clean openings in mm), made once."""
    made = {}

    def make(model_id):
        if model_id not in made:
            m = manifest[model_id]
            made[model_id] = closed_segmentation(data_dir / m["surfaces"][0]["file"], m["scale_to_mm"], SEG_SPACING)
        return made[model_id]
    return make


def test_slicer_export_rounds_the_crop_faces_shoulders(segmentation):
    """The input is the class: closed and one piece once repaired, and no flat face bounded by a crease is left at an end (the
    flat faces of the marching cubes are removed as flat caps; of the export, none is found)."""
    surface, _, clean_openings = segmentation("carotid_bifurcation")
    assert len(closed_ends.flat_caps(surface)) == len(clean_openings)
    for name, (smoothing, decimation) in SEG_CASES.items():
        exported = as_read(slicer_export(surface, smoothing, decimation))
        assert _closed_one_piece(exported), name
        assert exported.n_triangles == pytest.approx((1 - decimation) * surface.n_triangles, rel=0.01), name
        assert closed_ends.flat_caps(exported) == [], name


@pytest.mark.parametrize("model_id, name", [_seg_param(m, name) for m in SEG_MODELS for name in SEG_CASES])
def test_open_ends_opens_slicer_exports_where_the_crop_planes_cut(model_id, name, segmentation):
    surface, facts, clean_openings = segmentation(model_id)
    opened, cuts = ends.open_ends(as_read(slicer_export(surface, *SEG_CASES[name])), centerlines=compute_centerlines)
    cuts = opened_ends(cuts, clean_openings)
    new = find_openings(opened)
    assert len(cuts) == len(new) == len(clean_openings)  # the aneurysm's sac stays closed
    # an end face whose smoothed shoulder still turns within a ring or two is cut off as a nearly flat cap
    assert {c.kind for c in cuts} <= {"tip cut", "cap removed"}
    matched = set()
    for o, face in zip(clean_openings, facts["crop_faces"]):
        expected = where_the_crop_cuts(o, face)
        k = int(np.argmin([np.linalg.norm(q.center - expected) for q in new]))
        matched.add(k)
        assert np.linalg.norm(new[k].center - expected) < OFFSET_SEG * o.radius, (o.radius, k)
        assert abs(new[k].radius / o.radius - 1) < RADIUS_SEG, (o.radius, k)
    assert len(matched) == len(clean_openings)


@pytest.mark.slow
@pytest.mark.parametrize("model_id, name", [(m, name) for m in SEG_MODELS for name in SEG_CASES
                                            if (m, name) not in XFAIL_SEG and (m == "carotid_bifurcation"
                                                                               or name == "smooth0.5-decimated50%")])
def test_slicer_exports_mesh_with_defaults_and_are_gmsh_valid(model_id, name, segmentation, tmp_path):
    surface, _, clean_openings = segmentation(model_id)
    _mesh_is_gmsh_valid(slicer_export(surface, *SEG_CASES[name]), len(clean_openings), tmp_path)
