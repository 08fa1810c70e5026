"""Smoothing (Taubin, Laplace): noise damped, volume kept by Taubin and lost by Laplace, open ends fixed so
the caps stay planar, the displacement and volume change reported; off by default. The crossings smoothing
would make (a pinched tube) are undone locally and reported (issue 28, part 3)."""

import numpy as np
import pytest

from noisy import noisy
from test_openings import frustum
from vascfem.app.cli import main
from vascfem.errors import BadInputError
from vascfem.geometry.intersections import self_intersections
from vascfem.geometry.topology import boundary_edges
from vascfem.model import Surface
from vascfem.pipeline import run_pipeline
from vascfem.surface.loops import closed_volume
from vascfem.surface.smoothing import smooth_points, smooth_surface, taubin_mu


def noisy_cylinder(seed=0):
    """Return an open cylinder of radius 2 (48 × 40 vertices, edge ≈ 0.26) with 20% vertex noise."""
    return noisy(frustum(n=48, r0=2.0, r1=2.0, height=8.0, rings=40), 0.2, seed)


def radial_error(surface):
    return np.abs(np.linalg.norm(surface.points[:, :2], axis=1) - 2.0)


def test_taubin_mu_from_the_pass_band():
    assert taubin_mu(0.1) == pytest.approx(-0.5263, abs=1e-4)
    assert 1 / 0.5 + 1 / taubin_mu(0.1) == pytest.approx(0.1)


def test_taubin_damps_noise_keeps_volume_and_rims():
    s = noisy_cylinder()
    out, result = smooth_surface(s, smooth="taubin")
    rim = np.unique(boundary_edges(s.triangles))
    assert np.array_equal(out.points[rim], s.points[rim])
    inner = np.setdiff1d(np.arange(s.n_points), rim)
    assert radial_error(out)[inner].mean() < 0.5 * radial_error(s)[inner].mean()
    assert abs(result.volume_change) < 1e-6
    assert result.volume_before == pytest.approx(closed_volume(s))
    assert result.volume_after == pytest.approx(closed_volume(out))
    moved = np.linalg.norm(out.points - s.points, axis=1)
    assert result.max_displacement == pytest.approx(moved.max())
    assert np.allclose(result.where, s.points[np.argmax(moved)])
    assert 0 < result.max_deviation <= result.max_displacement


def test_laplace_shrinks_and_says_so():
    s = noisy_cylinder()
    _, weak = smooth_surface(s, smooth="laplace")
    _, strong = smooth_surface(s, smooth="laplace", smooth_relaxation=0.5, smooth_iterations=50)
    assert strong.volume_change < weak.volume_change < 0
    assert strong.volume_change < -0.005


def test_bad_smoothing_values_are_refused():
    with pytest.raises(BadInputError, match="--smooth-passband"):
        smooth_surface(noisy_cylinder(), smooth="taubin", smooth_passband=0)
    with pytest.raises(BadInputError, match="--smooth "):
        smooth_surface(noisy_cylinder(), smooth="windowed")


def test_taubin_on_the_raw_aneurysm_keeps_volume_and_planar_caps(data_dir):
    model = run_pipeline(data_dir / "cerebral_aneurysm_raw.stl", scale=1000, smooth="taubin", until="cap")
    record = next(r for r in model.log if r.name == "smooth")
    assert abs(record.counts["volume_change"]) < 0.005
    assert record.counts["max_displacement"] > 0
    assert any(w.startswith("smoothed T0 (taubin") and "volume change" in w for w in model.warnings)
    capped = model.capped
    for cap_id in np.unique(capped.ids[capped.ids > 1]):
        p = capped.points[np.unique(capped.triangles[capped.ids == cap_id])]
        normal = np.linalg.svd(p - p.mean(axis=0))[2][2]
        assert np.abs((p - p.mean(axis=0)) @ normal).max() < 1e-9 * np.ptp(capped.points).max()


def test_smoothing_is_off_by_default_and_runs_from_the_command_line(data_dir, tmp_path, capsys):
    model = run_pipeline(data_dir / "ica_tube.stl", until="openings")
    assert "smooth" not in [r.name for r in model.log]
    out = tmp_path / "t.stl"
    assert main(["remesh", str(data_dir / "ica_tube.stl"), "-o", str(out), "--rel", "0.6", "--smooth", "laplace",
                 "--smooth-iterations", "5"]) == 0
    assert "smoothed T0 (laplace, 5 iterations" in capsys.readouterr().out


def pinched_tube(gap=0.05):
    """Return an open tube of radius 2 (48 × 41 vertices) pinched in its middle: over about 2 of its 8 the
    cross-section is flattened to an ellipse twice as wide whose two long walls lie `gap` apart, the
    lower one shifted 0.1 along them (two close parallel sheets whose vertices do not face each other)."""
    s = frustum(n=48, r0=2.0, r1=2.0, height=8.0, rings=41)
    p = s.points.copy()
    bump = np.exp(-(p[:, 2] - 4.0) ** 2)
    p[:, 1] *= 1.0 - (1.0 - gap / 4) * bump
    p[:, 0] *= 1.0 + bump
    p[:, 0] += 0.1 * (p[:, 1] < 0)
    return Surface(p, s.triangles)


def test_smoothing_undoes_the_crossings_it_makes_and_leaves_the_rest_as_it_smoothed():
    """Taubin on a tube pinched to a gap of 0.05 (edge ≈ 0.26) carries one wall through the other; the
    crossing regions go back towards their start until none is left, everything else keeps its smoothing."""
    s = pinched_tube()
    assert len(self_intersections(s)) == 0
    free = np.ones(s.n_points, dtype=bool)
    free[boundary_edges(s.triangles).ravel()] = False
    plain = smooth_points(s.points, s.triangles, free, "taubin", 30, 0.1, 0.01)
    made = len(self_intersections(Surface(plain, s.triangles)))
    assert made > 0
    out, result = smooth_surface(s, smooth="taubin")
    assert len(self_intersections(out)) == 0
    back = result.pull_back
    assert back.crossings == made
    changed = np.any(out.points != plain, axis=1)
    assert back.pulled_back == changed.sum() == back.sizes.sum()
    assert 0 < back.pulled_back < 0.05 * s.n_points
    assert np.abs(s.points[changed, 2] - 4.0).max() < 1.0  # only in the pinch
    share = ((out.points - s.points) * (plain - s.points)).sum(axis=1)[changed] / \
        np.maximum(((plain - s.points) ** 2).sum(axis=1)[changed], 1e-300)
    assert np.allclose(np.cross(out.points - s.points, plain - s.points)[changed], 0, atol=1e-12)
    assert (share >= 0).all() and (share < 1).all()  # on the way from the start to the smoothed point
    assert len(back.centres) == len(back.sizes) == len(back.least_kept) >= 1
    assert np.all(np.abs(back.centres[:, 2] - 4.0) < 1.0)
    assert ((0 <= back.least_kept) & (back.least_kept < 1)).all()


def test_the_smoothing_stage_reports_the_vertices_pulled_back(tmp_path):
    from vascfem.surface.io import write_surface

    path = tmp_path / "pinched.stl"
    write_surface(path, pinched_tube())
    model = run_pipeline(path, smooth="taubin", until="openings", clip_ends="off")
    counts = next(r for r in model.log if r.name == "smooth").counts
    assert counts["crossings_undone"] > 0 and counts["pulled_back"] > 0
    assert all(abs(c[2] - 4.0) < 1.0 for c in counts["pulled_back_at"])
    assert len(self_intersections(model.reference)) == 0
    warning = next(w for w in model.warnings if w.startswith("smoothed T0 (taubin"))
    assert f"the {counts['crossings_undone']} crossing triangle pair(s) it made undone by pulling " \
           f"{counts['pulled_back']} vertices back towards their start" in warning


def test_smoothing_that_makes_no_crossing_pulls_nothing_back():
    _, result = smooth_surface(noisy_cylinder(), smooth="taubin")
    assert result.pull_back.crossings == result.pull_back.pulled_back == 0
