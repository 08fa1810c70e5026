"""Holes and openings (issue 19): which boundary loops the check fills, which it keeps, the overrides
--fill-hole K / --keep-opening K, and what `vascfem info` says about each loop."""

import json

import numpy as np
import pytest

from test_check import tube
from volume_fixtures import _occ_surface

from vascfem.app.cli import build_parser, main
from vascfem.app.flags import options_from_args
from vascfem.errors import BadInputError
from vascfem.geometry.inscribed import inscribed_radii
from vascfem.geometry.topology import boundary_loops
from vascfem.model import Surface
from vascfem.pipeline import MeshOptions, run_pipeline
from vascfem.surface.check import repair_surface
from vascfem.surface.loops import END_RATIO, FEW_EDGES, HOLE_RATIO
from vascfem.surface.io import write_surface
from vascfem.surface.trim import subset

CHAMBER_R, TUBE_R, CUT_Z = 10.0, 2.0, -7.0
TUBES = np.array([(1, 0, 0.4), (-1, 0, 0.4), (0, 1, 0.4), (0, -1, 0.4)]) / np.sqrt(1.16)


def chamber(size=1.0) -> Surface:
    """Return an open chamber: a ball of radius 10 with four short tubes (radius 2, reaching 13 from the
    centre) and one wide opening (radius 7.1, the ball cut at z = −7): a left atrium in miniature."""
    def build(occ):
        ball = occ.addSphere(0, 0, 0, CHAMBER_R)
        tubes = [occ.addCylinder(0, 0, 0, *(13 * d), TUBE_R) for d in TUBES]
        fused, _ = occ.fuse([(3, ball)], [(3, t) for t in tubes])
        occ.intersect(fused, [(3, occ.addBox(-20, -20, CUT_Z, 40, 40, 40))])
    s = _occ_surface(build, size)
    return subset(s, s.ids == 1)


def punched(s: Surface, where, radius: float) -> Surface:
    """Return s without the triangles whose centroid lies within `radius` of the wall point nearest `where`."""
    p = s.points[np.argmin(np.linalg.norm(s.points - where, axis=1))]
    return subset(s, np.linalg.norm(s.points[s.triangles].mean(axis=1) - p, axis=1) > radius)


def loop_near(report, where) -> int:
    """Return the index of the loop whose centre is nearest `where`."""
    return int(np.argmin([np.linalg.norm(np.array(l.center) - where) for l in report.loops]))


@pytest.fixture(scope="module")
def room():
    return chamber()


@pytest.fixture(scope="module")
def room_file(room, tmp_path_factory):
    path = tmp_path_factory.mktemp("chamber") / "chamber.stl"
    write_surface(path, room)
    return path


# three holes in the ball's wall, away from the tubes: a missing triangle, a small and a middle-sized hole
TINY, SMALL, MIDDLE = (np.array(d) * CHAMBER_R / np.linalg.norm(d) for d in ((1, 1, 0.2), (-1, 1, -0.3), (1, -1, -0.2)))


@pytest.fixture(scope="module")
def holed(room):
    s = punched(punched(room, SMALL, 1.3), MIDDLE, 3.2)
    k = int(np.argmin(np.linalg.norm(s.points[s.triangles].mean(axis=1) - TINY, axis=1)))
    return subset(s, np.arange(s.n_triangles) != k)


def test_inscribed_ball_is_the_vessel_radius():
    t = tube(radius=1.5, length=9.0, n_around=32, n_along=24)
    rings = np.arange(5 * 32, 20 * 32)
    np.testing.assert_allclose(inscribed_radii(t.points, t.triangles, rings, inward=-1.0), 1.5, rtol=0.02)
    # the normals' sign matters: an outward ball of a lone tube is unbounded (the bounding-box diagonal)
    assert inscribed_radii(t.points, t.triangles, rings[:5], inward=1.0).min() > 5


def test_chamber_with_wide_short_openings_keeps_all_five(room):
    out, report = repair_surface(room)
    assert report.counts["holes_filled"] == 0 and out.n_triangles == room.n_triangles
    assert [l.action for l in report.loops] == ["opening"] * 5
    wide = report.loops[0]  # the largest: the wall lies across it, as across a hole (what misled the old rule)
    assert not wide.wall_along and "largest" in wide.reason and not wide.unsure
    assert np.array(wide.center)[2] == pytest.approx(CUT_Z, abs=0.1)
    assert wide.vessel_radius == pytest.approx(CHAMBER_R, rel=0.1)
    for loop in report.loops[1:]:  # the tubes: measured at their own rims, not the chamber's
        assert loop.wall_along and loop.vessel_radius == pytest.approx(TUBE_R, rel=0.1) and loop.ratio >= END_RATIO
        assert "vessel end" in loop.reason
    assert not any("fill-hole" in n for n in report.notes)


def test_chamber_meshes_with_all_five_openings(room_file):
    model = run_pipeline(room_file, sizing="constant", edge_length=1.6, boundary_layer=0, order=1)
    assert len(model.openings) == 5 and model.check.counts["holes_filled"] == 0
    tags = np.unique(np.concatenate([b.tags for b in model.volume.facets]))
    np.testing.assert_array_equal(tags, [1, 2, 3, 4, 5, 6])
    inlet = next(o for o in model.openings if o.role == "inlet")
    assert inlet.center[2] == pytest.approx(CUT_Z, abs=0.1)  # the wide opening: the largest


def test_defects_are_filled_and_unclear_holes_kept_with_a_warning(holed):
    out, report = repair_surface(holed, source="room.stl")
    tiny, small, middle = (loop_near(report, w) for w in (TINY, SMALL, MIDDLE))
    loops = report.loops
    assert len(loops) == 8 and loops[tiny].edges == 3 <= FEW_EDGES
    assert loops[small].edges > FEW_EDGES and loops[small].ratio < HOLE_RATIO < loops[middle].ratio < END_RATIO
    # the one-sided normals at a hole's rim tilt the ball: it reads small, so a hole looks larger, never smaller
    assert 0.7 * CHAMBER_R < loops[small].vessel_radius <= 1.02 * CHAMBER_R
    assert {k for k, l in enumerate(loops) if l.action == "hole"} == {tiny, small}
    assert report.counts["holes_filled"] == 2 and len(out.triangles) > len(holed.triangles)
    filled = next(r for r in report.repairs if "filled 2 hole(s)" in r)
    assert f"loop {tiny} (3 edges" in filled and f"loop {small} (" in filled and "--keep-opening K" in filled
    assert loops[middle].unsure and loops[middle].action == "opening"
    note = next(n for n in report.notes if "neither clearly" in n)
    assert note.startswith(f"room.stl: boundary loop {middle} (") and note.endswith(
        f"kept as an opening; `--fill-hole {middle}` to close it")
    # the wall openings are ordered like the openings: largest first
    radii = [l.radius for l in loops]
    assert radii.index(max(radii)) == 0


def test_fill_hole_and_keep_opening_override(holed):
    _, report = repair_surface(holed)
    tiny, small, middle = (loop_near(report, w) for w in (TINY, SMALL, MIDDLE))
    out, changed = repair_surface(holed, fill_hole=(middle, 0), keep_opening=(small,))
    assert [l.action for l in changed.loops] == [
        "hole" if k in (middle, 0, tiny) else "opening" for k in range(len(changed.loops))]
    assert changed.loops[middle].reason == f"filled by --fill-hole {middle}"
    assert changed.loops[small].reason == f"kept by --keep-opening {small}"
    assert not any("neither clearly" in n for n in changed.notes)
    assert changed.counts["holes_filled"] == 3


@pytest.mark.parametrize("kwargs, words", [
    (dict(fill_hole=(8,)), r"--fill-hole 8 names no boundary loop: the surface has 8, numbered 0 to 7"),
    (dict(keep_opening=(3,), fill_hole=(3,)), "loop 3 is given both to --fill-hole and to --keep-opening"),
    (dict(fill_hole=(-1,)), r"--fill-hole must be >= 0, got -1"),
    (dict(keep_opening=("two",)), r"--keep-opening must be a whole number"),
])
def test_bad_loop_choices_are_refused(holed, kwargs, words):
    with pytest.raises(BadInputError, match=words):
        repair_surface(holed, **kwargs)


def test_options_reach_the_check_stage_from_flags_and_toml(room_file, tmp_path):
    config = tmp_path / "c.toml"
    config.write_text("[mesh]\nfill_hole = [1, 2]\nkeep_opening = 0\n")
    args = build_parser().parse_args(["info", str(room_file), "--config", str(config), "--fill-hole", "3",
                                      "--fill-hole", "4"])
    opts = options_from_args(args)
    assert (opts.fill_hole, opts.keep_opening) == ((3, 4), (0,))  # the flags replace the file's list
    assert MeshOptions.from_toml(config).fill_hole == (1, 2)
    model = run_pipeline(room_file, opts, until="openings")
    assert len(model.openings) == 3 and model.check.counts["holes_filled"] == 2
    assert model.log[0].params["fill_hole"] == (3, 4)
    model = run_pipeline(room_file, until="openings", fill_hole=[0])
    assert len(model.openings) == 4 and all(o.center[2] > CUT_Z + 1 for o in model.openings)


def test_info_explains_every_loop(holed, tmp_path, capsys):
    path = tmp_path / "holed.stl"
    write_surface(path, holed)
    assert main(["info", str(path), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    loops = summary["loops"]
    assert [l["index"] for l in loops] == list(range(8))
    assert sum(l["action"] == "hole" for l in loops) == 2 and sum(l["unsure"] for l in loops) == 1
    openings = [l["opening"] for l in loops if l["action"] == "opening"]
    assert sorted(openings) == list(range(len(summary["openings"]))) == list(range(6))
    for l in loops:
        assert l["ratio"] == pytest.approx(l["radius"] / l["vessel_radius"]) and l["reason"]
        k = l["opening"]
        if k is not None:
            assert np.allclose(summary["openings"][k]["center"], l["center"], atol=1e-6)
    assert main(["info", str(path)]) == 0
    text = capsys.readouterr().out
    assert "boundary loops: 8 (largest first; K of --fill-hole K / --keep-opening K)" in text
    middle = next(l for l in loops if l["unsure"])["index"]
    row = next(line for line in text.splitlines() if line.strip().startswith(f"[{middle}] opening"))
    assert "× the local vessel radius" in row and f"`--fill-hole {middle}` to close it" in row
    assert sum("filled hole: " in line and "a defect" in line for line in text.splitlines()) == 2


def staircase_tube(radius=4.0, length=24.0, voxel=(0.84, 0.84, 1.0)) -> Surface:
    """Return the marching-cubes surface of a label map of a tube along z (anisotropic voxels, a staircase
    wall), open at both ends where the label meets the image border."""
    pytest.importorskip("skimage", reason="scikit-image (the test extra) makes the marching-cubes surface")
    from marching import slab_marching_cubes

    h = np.asarray(voxel)
    reach = (radius + 2, radius + 2, length / 2)
    x, y, z = (h[k] * np.arange(-int(c / h[k]), int(c / h[k]) + 1) for k, c in enumerate(reach))
    label = (x[:, None, None] ** 2 + y[None, :, None] ** 2 <= radius ** 2) & (np.abs(z)[None, None, :] <= length / 2)
    mask = np.ones(label.shape, dtype=bool)
    mask[:, :, [0, 1, -2, -1]] = False  # the image border: the cubes there are not computed, the ends stay open
    points, triangles = slab_marching_cubes(label, mask, h)
    return Surface(points + [x[0], y[0], z[0]], triangles)


@pytest.mark.parametrize("angle", (0.0, 45.0, 100.0))
def test_a_one_voxel_drop_out_in_a_staircase_wall_is_filled_and_the_ends_kept(angle):
    """Issue 28: the hole is 0.2-0.4 × the vessel radius (a voxel is much of a small vessel) and the wall lies
    across it; at most DROP_OUT_EDGES × its edge in radius, it is a drop-out; the staircase ends, where the wall
    runs along, stay openings, their inscribed ball (normals averaged over the stairs) near the tube's radius."""
    tube_ = staircase_tube()
    where = 4.0 * np.array([np.cos(np.radians(angle)), np.sin(np.radians(angle)), 0.0])  # on the wall, mid-length
    wall = tube_.points[np.argmin(np.linalg.norm(tube_.points - where, axis=1))]
    holed_ = subset(tube_, np.linalg.norm(tube_.points[tube_.triangles].mean(axis=1) - wall, axis=1) > 1.0)
    out, report = repair_surface(holed_)
    assert report.counts["holes_filled"] == 1 and not any(loop.unsure for loop in report.loops)
    ends = [loop for loop in report.loops if loop.action == "opening"]
    assert len(ends) == 2 and all(loop.wall_along and "vessel end" in loop.reason for loop in ends)
    assert all(0.75 * 4.0 < loop.vessel_radius < 1.05 * 4.0 for loop in ends)
    hole = next(loop for loop in report.loops if loop.action == "hole")
    assert hole.edges > FEW_EDGES and HOLE_RATIO < hole.ratio < END_RATIO and "drop-out" in hole.reason
    assert any("filled 1 hole(s) in the wall with a fan" in r for r in report.repairs)
    assert len(boundary_loops(out.triangles)) == 2
