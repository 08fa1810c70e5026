"""Refinement regions: FACTOR × the field inside each sphere, blended at the gradation limit, the field
elsewhere untouched; --refine X Y Z R FACTOR repeatable, a list in TOML, bad regions refused; on the
carotid bifurcation the remeshed wall follows it with the remeshing quality goals kept."""

import numpy as np
import pytest

from test_openings import frustum
from vascfem.app.cli import build_parser
from vascfem.app.flags import options_from_args
from vascfem.centerlines.io import read_centerlines
from vascfem.errors import BadInputError
from vascfem.geometry.topology import unique_edges
from vascfem.pipeline import MeshOptions, run_pipeline
from vascfem.sizing.regions import BLEND_GRADATION, refined_field


def tube():
    return frustum(n=40, r0=2.0, r1=2.0, height=20.0, rings=130)


def gradients(surface, length):
    e, _ = unique_edges(surface.triangles)
    return np.abs(length[e[:, 0]] - length[e[:, 1]]) / np.linalg.norm(surface.points[e[:, 0]] - surface.points[e[:, 1]], axis=1)


def test_field_is_factor_inside_blended_outside_and_untouched_far_away():
    s = tube()
    field = 0.3 + 0.02 * s.points[:, 2]  # grows along the tube at 0.02 < g
    out = refined_field(s, field, ((2.0, 0.0, 10.0, 1.5, 0.5),))
    d = np.linalg.norm(s.points - (2.0, 0.0, 10.0), axis=1)
    assert np.allclose(out[d <= 1.5], 0.5 * field[d <= 1.5])
    assert gradients(s, out).max() <= BLEND_GRADATION + 1e-9
    far = d > 1.5 + 0.5 * field.max() / BLEND_GRADATION + 0.5
    assert np.array_equal(out[far], field[far])
    assert (out <= field).all() and (out[(d > 1.6) & (d < 2.0)] < field[(d > 1.6) & (d < 2.0)]).all()


def test_given_gradation_sets_the_blend_and_overlaps_take_the_smaller_factor():
    s = tube()
    field = np.full(s.n_points, 0.4)
    out = refined_field(s, field, ((2.0, 0.0, 10.0, 1.5, 0.5), (2.0, 0.0, 11.0, 1.5, 0.25)), gradation=0.05)
    assert gradients(s, out).max() <= 0.05 + 1e-9
    assert out.min() == pytest.approx(0.1)
    assert np.allclose(out[np.linalg.norm(s.points - (2.0, 0.0, 11.0), axis=1) <= 1.5], 0.1)


def test_refine_flags_repeat_and_toml_takes_a_list(tmp_path):
    args = build_parser().parse_args(["mesh", "s.stl", "-o", "m.msh", "--refine", "1", "2", "3", "4", "0.5",
                                      "--refine", "0", "0", "0", "1", "0.25"])
    assert options_from_args(args).refine == ((1.0, 2.0, 3.0, 4.0, 0.5), (0.0, 0.0, 0.0, 1.0, 0.25))
    config = tmp_path / "c.toml"
    config.write_text("refine = [[1, 2, 3, 4, 0.5]]\n")
    assert MeshOptions.from_toml(config).refine == ((1.0, 2.0, 3.0, 4.0, 0.5),)
    assert MeshOptions().refine == ()


@pytest.mark.parametrize("refine, match", [
    ([[1, 2, 3, 0, 0.5]], "radius R > 0"), ([[1, 2, 3, 4, 1.5]], r"FACTOR in \(0, 1\]"),
    ([[1, 2, 3, 4]], "takes 5 values"), ([["a", 2, 3, 4, 0.5]], "--refine must be a number"),
])
def test_bad_regions_are_refused_naming_the_flag(refine, match):
    with pytest.raises(BadInputError, match=match):
        MeshOptions.from_dict({"refine": refine})


def wall_edges(surface):
    """Return (edges, lengths, midpoints) of the wall triangles' edges."""
    e, _ = unique_edges(surface.triangles[surface.ids == 1])
    x = surface.points[e]
    return e, np.linalg.norm(x[:, 0] - x[:, 1], axis=1), x.mean(axis=1)


@pytest.fixture(scope="module")
def carotid(data_dir):
    """Return (the carotid's centerlines, its remeshed wall edges' (midpoints, lengths) without a sphere)."""
    cl = read_centerlines(data_dir / "carotid_bifurcation_centerlines.vtp", scale=1000)
    plain = run_pipeline(data_dir / "carotid_bifurcation.stl", scale=1000, until="remesh").surface
    _, length, mid = wall_edges(plain)
    return cl, mid, length


@pytest.mark.parametrize("line, at, halves_its_surroundings", [
    (0, 12.0, True), (0, 20.0, True), (0, 28.0, False),  # the common carotid (the bifurcation is at 45 mm)
    (0, 60.0, False), (1, 60.0, False),  # the two branches (line 1's has the carotid sinus at 50 mm)
])
def test_carotid_sphere_halves_the_wall_edges_with_the_quality_goals_kept(data_dir, carotid, line, at,
                                                                          halves_its_surroundings):
    """A sphere of radius 4 mm, FACTOR 0.5, `at` mm along a centerline: the wall edges inside are 0.5 ± 0.05
    of the same edges without the sphere; the remesher follows the target inside as outside (median
    edge / target within 0.05); the median edge inside over the median outside near it is within 0.05
    of what the target asks there, and 0.5 ± 0.05 where the field itself is even around the sphere
    (at 28 mm and on the branches it is not: the vessel narrows or widens within the shell)."""
    cl, plain_mid, plain_length = carotid
    points = cl.points[cl.lines[line]]
    arc = np.r_[0, np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))]
    centre, radius = points[np.searchsorted(arc, at)], 4.0
    model = run_pipeline(data_dir / "carotid_bifurcation.stl", scale=1000, until="remesh",
                         refine=[[*centre, radius, 0.5]])
    t = model.surface
    e, length, mid = wall_edges(t)
    target = t.point_data["TargetEdgeLength"][e].mean(axis=1)
    d = np.linalg.norm(mid - centre, axis=1)
    blend = 0.5 * np.median(model.sizing) / BLEND_GRADATION
    inside, near = d < radius, (d > radius + blend) & (d < 2 * radius + blend)
    plain_inside = np.linalg.norm(plain_mid - centre, axis=1) < radius
    assert np.median(length[inside]) / np.median(plain_length[plain_inside]) == pytest.approx(0.5, abs=0.05)
    ratio = length / target
    assert np.median(ratio[inside]) == pytest.approx(np.median(ratio[near]), abs=0.05)
    measured = np.median(length[inside]) / np.median(length[near])
    assert measured == pytest.approx(np.median(target[inside]) / np.median(target[near]), abs=0.05)
    if halves_its_surroundings:
        assert measured == pytest.approx(0.5, abs=0.05)
    edges, _ = unique_edges(model.capped.triangles)
    around = np.linalg.norm(model.capped.points[edges[:, 0]] - centre, axis=1) < radius + 2 * blend
    assert gradients(model.capped, model.sizing)[around].max() <= BLEND_GRADATION + 1e-9
    stats = model.remesh_stats
    assert stats.share_f_le_1_2 >= 0.995 and stats.share_valence_6 >= 0.80
