"""Smoothing (Taubin, Laplace): noise damped, volume kept by Taubin and lost by Laplace, open ends fixed so
the caps stay planar, the displacement and volume change reported; off by default."""

import numpy as np
import pytest

from noisy import noisy
from test_openings import frustum
from vascfem.app.cli import main
from vascfem.errors import BadInputError
from vascfem.geometry.topology import boundary_edges
from vascfem.pipeline import run_pipeline
from vascfem.surface.check import closed_volume
from vascfem.surface.smoothing import smooth_surface, taubin_mu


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
