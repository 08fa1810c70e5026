"""Closed marching-cubes surfaces of the shared models (issue 14, item 2): a segmentation cropped by the
image border and exported closed. `marching.py` sets the label to 0 beyond an axis plane a little inside
each end and runs marching cubes on the whole zero-padded label, so each end is closed by a flat face in
that plane with a one-voxel staircase shoulder. `open_ends` must open every vessel end where the crop
plane cut it (the aneurysm's sac stays closed), and the surface must mesh with default options.

Where the crop plane cut an end: the point where the end's axis (the line through the clean opening's
centre along its normal: the shared ends were cut normal to the vessel) meets the plane of the flat face.
The spacing is SPACING × the smallest end radius: that end's face is about 5 voxels in radius (130
triangles) and marching cubes takes about a second per model. The face's own rim lies inside the
shoulder, 0.907-1.006 R from its centre on the carotid at 0.2 (0.945-0.997 R aneurysm, 0.96-0.97 R aorta),
inside the 10% asked of an opening; at 0.25 the carotid's smallest end gives 0.895 R, at 0.3 0.893 R.
"""

import contextlib
import io

import numpy as np
import pytest

from marching import closed_segmentation, where_the_crop_cuts
from test_pipeline import gmsh_check
from test_ends import opened_ends
from vascfem.app.cli import main
from vascfem.centerlines.compute import compute_centerlines
from vascfem.geometry.topology import boundary_loops, triangle_components
from vascfem.model import Surface
from vascfem.surface.ends import open_ends
from vascfem.surface.io import write_surface
from vascfem.surface.openings import find_openings

pytest.importorskip("skimage", reason="scikit-image (the test extra) makes the marching-cubes surfaces")

SPACING = 0.2
"""Voxel spacing: this × the smallest end radius."""

TILT = 20.0
"""The tilted image border: the carotid voxelised turned by this many degrees about -x (its ends' crop
planes then lie 15-25° off the ends' planes, against 2-24° unturned)."""

OFFSET = 0.5
"""A new opening's centre lies within this × R of where the crop plane cut the end."""

RADIUS = 0.10
"""... and its radius within this fraction of the clean end's."""

CASES = [pytest.param(("carotid_bifurcation", 0.0), id="carotid"),
         pytest.param(("cerebral_aneurysm", 0.0), id="aneurysm", marks=pytest.mark.slow),
         pytest.param(("abdominal_aorta", 0.0), id="aorta"),
         pytest.param(("carotid_bifurcation", TILT), id="carotid-tilted")]


def _turn(degrees: float) -> np.ndarray:
    """Return the rotation by `degrees` about -x."""
    c, s = np.cos(np.radians(degrees)), np.sin(np.radians(degrees))
    return np.array([[1.0, 0.0, 0.0], [0.0, c, s], [0.0, -s, c]])


@pytest.fixture(scope="module")
def closed_surface(manifest, data_dir):
    """Return (model id, tilt) -> (closed MC surface in mm, facts, clean openings in mm, manifest entry), made once."""
    made = {}

    def make(case):
        if case not in made:
            model_id, tilt = case
            m = manifest[model_id]
            made[case] = (*closed_segmentation(data_dir / m["surfaces"][0]["file"], m["scale_to_mm"], SPACING,
                                               rotation=_turn(tilt)), m)
        return made[case]
    return make


def _tilt(opening, face) -> float:
    """Return the angle in degrees between the end's plane and its crop face."""
    return float(np.degrees(np.arccos(min(1.0, abs(opening.normal @ face[1])))))


@pytest.mark.parametrize("case", CASES)
def test_each_end_is_closed_by_a_flat_face_in_its_crop_plane(case, closed_surface):
    """The input is the class: closed, one piece, each end closed by a face in its crop plane (the surface
    reaches the plane and stays behind it)."""
    surface, facts, clean, _ = closed_surface(case)
    assert not boundary_loops(surface.triangles)
    assert triangle_components(surface.triangles)[0] == 1
    for o, face in zip(clean, facts["crop_faces"]):
        near = np.linalg.norm(surface.points - where_the_crop_cuts(o, face), axis=1) < 2 * o.radius
        height = (surface.points[near] - face[0]) @ face[1]
        assert height.max() < 1e-6 and (np.abs(height) < 1e-6).sum() >= 10
    if case[1]:
        tilts = [_tilt(o, face) for o, face in zip(clean, facts["crop_faces"])]
        assert min(tilts) > 14, tilts


@pytest.mark.parametrize("case", CASES)
def test_open_ends_opens_every_vessel_end_where_the_crop_plane_cut_it(case, closed_surface):
    surface, facts, clean, _ = closed_surface(case)
    opened, cuts = open_ends(surface, centerlines=compute_centerlines)
    openings = find_openings(opened)
    cuts = opened_ends(cuts, clean)
    assert len(cuts) == len(openings) == len(clean)  # the aneurysm's sac stays closed
    matched = set()
    for o, face in zip(clean, facts["crop_faces"]):
        expected = where_the_crop_cuts(o, face)
        k = int(np.argmin([np.linalg.norm(q.center - expected) for q in openings]))
        matched.add(k)
        assert np.linalg.norm(openings[k].center - expected) < OFFSET * o.radius
        assert abs(openings[k].radius / o.radius - 1) < RADIUS
    assert len(matched) == len(clean)


@pytest.mark.slow
@pytest.mark.parametrize("case", CASES)
def test_closed_surfaces_mesh_with_defaults_and_gmsh_finds_them_valid(case, closed_surface, tmp_path):
    surface, _, clean, m = closed_surface(case)
    path, msh = tmp_path / "closed.stl", tmp_path / "mesh.msh"
    write_surface(path, Surface(surface.points / m["scale_to_mm"], surface.triangles))
    err = io.StringIO()
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
        code = main(["mesh", str(path), "--scale", str(m["scale_to_mm"]), "-o", str(msh)])
    assert code == 0, err.getvalue()
    stats, names = gmsh_check(msh)
    assert set(stats) == {"Tetrahedron 10", "Prism 18"}
    assert all(min_det > 0 for _, min_det in stats.values()), stats
    assert names == {"wall", "inlet", "core", "boundary_layer"} | {f"outlet_{k}" for k in range(1, len(clean))}
