"""No sliver and no crossing for a valid input (issue 28, item 2): the target edge is shrunk where it is too
long for the geometry (the local feature size of `vascfem.sizing.feature_size`), what is left is repaired
(`vascfem.remesh.repair.remesh_and_repair`), and the stage reports where and by how much.

The example vessel's aneurysm overhangs its parent: at R_el 0.8 the remeshed surface folded at the neck
(5 crossing pairs) and at R_el 1.0 it left 2 slivers (f up to 29), both refused before."""

import numpy as np
import pytest

from test_remesh import capped_cylinder, sphere
from vascfem.app.example import ANEURYSM, build_example_vessel
from vascfem.errors import MeshingError
from vascfem.geometry.intersections import self_intersections
from vascfem.geometry.topology import unique_edges
from vascfem.model import Surface
from vascfem.pipeline import run_pipeline
from vascfem.remesh.driver import remesh
from vascfem.remesh.repair import MAX_ASPECT_RATIO, describe_shrink, offenders
from vascfem.sizing.feature_size import DIAMETER_EDGES, graded_minimum, local_feature_size
from vascfem.sizing.fields import edge_length_field
from vascfem.surface.io import write_surface


@pytest.fixture(scope="module")
def example_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("example") / "example_vessel.stl"
    write_surface(path, build_example_vessel())
    return path


@pytest.fixture(scope="module")
def example(example_file):
    """Return (the capped example vessel, its openings, its centerlines), made once."""
    model = run_pipeline(example_file, until="centerlines")
    return model.capped, model.openings, model.centerlines


def _sizing(example, rel):
    capped, openings, centerlines = example
    return capped, edge_length_field(capped, openings, centerlines, sizing="radius", rel=rel)


def _near_the_neck(point) -> bool:
    """Return whether a point lies within 2 mm of the aneurysm sphere's surface and of the parent's wall."""
    centre, radius = np.asarray(ANEURYSM[0]), ANEURYSM[1]
    return abs(np.linalg.norm(point - centre) - radius) < 2.0 and abs(np.linalg.norm(point[:2]) - 2.0) < 2.0


@pytest.mark.parametrize("rel", [0.2, 0.5, 0.7, 0.8, 1.0])
def test_the_example_vessel_remeshes_without_sliver_or_crossing_at_every_rel(example, rel):
    capped, sizing = _sizing(example, rel)
    surface, stats = remesh(capped, sizing)
    degenerate, crossing = offenders(surface)
    assert len(degenerate) == 0 and len(crossing) == 0
    assert stats.max_f <= 2.0 and stats.share_f_le_1_2 >= 0.98
    if rel >= 0.7:  # the neck's gap is narrower than the target: shrunk there, and said so
        assert 0 < stats.target_shrunk_area_share < 0.3 and stats.target_shrunk_min_factor < 0.6
        assert _near_the_neck(np.array(stats.shrunk_places[0]["centre"]))
        assert "shrunk" in describe_shrink(stats)
    if rel == 0.2:
        assert stats.target_shrunk_area_share == 0 and stats.shrunk_places == [] and describe_shrink(stats) is None


@pytest.mark.parametrize("rel, what", [(0.8, "crossings_repaired"), (1.0, "degenerate_repaired")])
def test_the_repair_alone_removes_the_fold_and_the_slivers(example, rel, what):
    """Without the feature-size shrink the first result has the fold (R_el 0.8) or the slivers (1.0);
    one round of repair, the target shrunk around them and the surface remeshed, removes them."""
    capped, sizing = _sizing(example, rel)
    surface, stats = remesh(capped, sizing, feature_size="off")
    assert getattr(stats, what) > 0 and stats.repair_rounds >= 1
    assert stats.feature_size_area_share == 0 and 0 < stats.target_shrunk_area_share < 0.3
    assert stats.max_f < MAX_ASPECT_RATIO and len(self_intersections(surface)) == 0
    assert _near_the_neck(np.array(stats.shrunk_places[0]["centre"]))


def test_a_result_the_repair_may_not_mend_is_refused_with_the_place(example):
    capped, sizing = _sizing(example, 1.0)
    with pytest.raises(MeshingError, match=r"2 degenerate triangles .* after 0 rounds of local repair.* near \["):
        remesh(capped, sizing, feature_size="off", repair_rounds=0)


def test_the_cli_reports_the_shrink_and_warns_with_the_place(example_file, tmp_path, capsys):
    """`vascfem remesh --json` at R_el 1: exit 0 (refused before), the figures in the summary, the warning names the neck."""
    import json

    from vascfem.app.cli import main

    assert main(["remesh", str(example_file), "--rel", "1.0", "-o", str(tmp_path / "r.vtp"), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["max_f"] < MAX_ASPECT_RATIO and summary["target_shrunk_area_share"] > 0
    assert summary["degenerate_repaired"] >= 0 and summary["crossings_repaired"] >= 0
    (warning,) = [w for w in summary["warnings"] if "shrunk" in w]
    assert str(summary["shrunk_places"][0]["centre"]) in warning


def test_an_easy_surface_shrinks_nothing():
    s = capped_cylinder()
    _, stats = remesh(s, np.full(s.n_points, 0.25))
    assert stats.target_shrunk_area_share == 0 and stats.target_shrunk_min_factor == 1
    assert stats.repair_rounds == 0 and stats.degenerate_repaired == stats.crossings_repaired == 0


def test_the_lumen_bounds_the_target_at_five_edges_around_a_tube():
    """Across a tube of radius 1 the ray reads D ≈ 2 (a chord of the faceted wall): λ = D / 1.6 ≈ 1.25."""
    s = capped_cylinder()
    lam = local_feature_size(s, np.full(s.n_points, 1.2))
    wall = np.unique(s.triangles[s.ids == 1])
    inside = wall[np.isfinite(lam[wall])]
    assert len(inside) > 0.5 * len(wall)  # the rims read nothing
    np.testing.assert_allclose(lam[inside], 2.0 / DIAMETER_EDGES, rtol=0.03)
    assert np.isinf(local_feature_size(s, np.full(s.n_points, 0.25))[wall]).all()  # 2 is beyond 1.25·1.6·0.25


def test_the_gap_between_two_spheres_bounds_the_target():
    """Two unit spheres 0.3 apart: at the facing poles λ is the gap, the field is shrunk there and blended
    back at the gradation, and is left exactly as it was far from them."""
    a, b = sphere(2000, seed=3), sphere(2000, seed=4)
    s = Surface(np.r_[a.points, b.points + (2.3, 0, 0)], np.r_[a.triangles, b.triangles + a.n_points])
    L = np.full(s.n_points, 0.5)
    lam = local_feature_size(s, L)
    pole = np.argmin(np.linalg.norm(s.points - (1.0, 0, 0), axis=1))
    assert lam[pole] == pytest.approx(0.3, abs=0.02)
    shrunk = graded_minimum(s, L, lam, gradation=0.3)
    assert shrunk[pole] == pytest.approx(lam[pole], abs=1e-12)
    far = np.linalg.norm(s.points - (1.15, 0, 0), axis=1) > 1.0
    assert (shrunk[far] == L[far]).all() and (shrunk <= L).all()
    edges, _ = unique_edges(s.triangles)  # the blend grows by at most the gradation along every edge
    length = np.linalg.norm(s.points[edges[:, 0]] - s.points[edges[:, 1]], axis=1)
    assert (np.abs(np.diff(shrunk[edges], axis=1)[:, 0]) <= 0.3 * length + 1e-12).all()


def test_the_reach_cuts_only_what_shrinks_nothing(monkeypatch):
    """The rays stop at REACH·β·L: the shrunk field is the same bits as with rays 8× as long, on the two
    spheres 0.3 apart and on a tube, at targets around the gap and the diameter (some shrunk, some not)."""
    from vascfem.sizing import feature_size

    a, b = sphere(2000, seed=3), sphere(2000, seed=4)
    spheres = Surface(np.r_[a.points, b.points + (2.3, 0, 0)], np.r_[a.triangles, b.triangles + a.n_points])
    cases = [(s, np.random.default_rng(5).uniform(low, high, s.n_points))
             for s in (spheres, capped_cylinder()) for low, high in ((0.2, 0.5), (0.9, 1.6))]
    short = [graded_minimum(s, L, local_feature_size(s, L)) for s, L in cases]
    monkeypatch.setattr(feature_size, "REACH", 8 * feature_size.REACH)
    long = [graded_minimum(s, L, local_feature_size(s, L)) for s, L in cases]
    assert any((g < L).any() for g, (_, L) in zip(short, cases))
    for g, h in zip(short, long):
        assert g.tobytes() == h.tobytes()


def test_a_surface_through_itself_is_refused_after_the_rounds_allowed():
    """Two spheres through each other (an input the check refuses): no target makes their crossing go away;
    after the rounds allowed the remesh is refused naming the crossings, the target shrunk there."""
    a, b = sphere(600, seed=5), sphere(600, seed=6)
    s = Surface(np.r_[a.points, b.points + (1.2, 0, 0)], np.r_[a.triangles, b.triangles + a.n_points])
    with pytest.raises(MeshingError, match=r"crossing triangle pairs after 2 rounds of local repair \(the target shrunk"):
        remesh(s, np.full(s.n_points, 0.3), repair_rounds=2)
    with pytest.raises(MeshingError, match=r"after [01] rounds of local repair \(another would ask for more than --max-triangles\)"):
        remesh(s, np.full(s.n_points, 0.3), max_triangles=1500)
