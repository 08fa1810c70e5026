"""Local repair of small self-intersections: shared models with 10% vertex noise (fixed seeds) self-intersect
and are repaired region by region, each region named; two parts crossing far apart along the surface, and
crossings whose repair would move points too far, are refused clearly."""

import json

import numpy as np
import pytest

from conftest import MODEL_IDS
from noisy import noisy
from test_pipeline import gmsh_check
from vascfem.app.cli import main
from vascfem.errors import BadInputError
from vascfem.geometry.intersections import self_intersections
from vascfem.geometry.topology import boundary_edges
from vascfem.model import Surface
from vascfem.surface.check import repair_surface
from vascfem.surface.io import read_surface, write_surface
from vascfem.surface.repair import MAX_MOVE, local_edge_length


def figure_eight_tube(n_around=16, n_along=240, radius=0.25):
    """Return an open tube around the figure-eight c(s) = 3 (cos s, sin 2s / 2, 0): it passes through itself
    at the origin (s = π/2 and 3π/2, at right angles), far apart along the surface."""
    s = np.linspace(0.3, 2 * np.pi - 0.3, n_along)
    c = np.stack([np.cos(s), np.sin(2 * s) / 2, 0 * s], axis=1) * 3.0
    tangent = np.gradient(c, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    side = np.stack([-tangent[:, 1], tangent[:, 0], 0 * s], axis=1)
    theta = 2 * np.pi * np.arange(n_around) / n_around
    pts = c[:, None] + radius * (np.cos(theta)[None, :, None] * side[:, None] + np.sin(theta)[None, :, None] * [0, 0, 1])
    i = np.arange(n_around)
    j = np.arange(n_along - 1)[:, None] * n_around
    a, b = j + i, j + (i + 1) % n_around
    tris = np.concatenate([np.stack([a, b + n_around, b], -1), np.stack([a, a + n_around, b + n_around], -1)], 1)
    return Surface(pts.reshape(-1, 3), tris.reshape(-1, 3))


@pytest.mark.parametrize("model_id, seed", [("abdominal_aorta", 0), ("abdominal_aorta", 1), ("cerebral_aneurysm", 0),
                                            ("cerebral_aneurysm", 1)])
def test_noisy_models_are_repaired_region_by_region(model_id, seed, data_dir, manifest):
    s = noisy(read_surface(data_dir / f"{model_id}.stl", scale=manifest[model_id]["scale_to_mm"]), 0.1, seed)
    pairs = self_intersections(s)
    assert len(pairs) > 0
    out, report = repair_surface(s)
    assert len(self_intersections(out)) == 0
    message = next(r for r in report.repairs if "self-intersection" in r)
    assert f"smoothed away {len(pairs)} small self-intersection(s)" in message
    n_regions = int(message.split(" in ")[1].split(" region")[0])
    assert message.count(" points moved by up to ") == n_regions >= 1
    assert report.counts["self_intersections"] == len(pairs)
    assert out.n_points == s.n_points  # only points moved: compare point by point
    moved = np.linalg.norm(out.points - s.points, axis=1)
    assert (moved <= MAX_MOVE * local_edge_length(s) + 1e-12).all()
    assert (moved[np.unique(boundary_edges(s.triangles))] == 0).all()


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("model_id", MODEL_IDS)
def test_noisy_models_mesh_with_defaults(model_id, seed, data_dir, manifest, tmp_path, capsys):
    """Each shared model with 10% vertex noise meshes with default options into a Gmsh-valid mesh, every
    repair named. (The noise folds T0's slivers; the collapses that would remove them turned a folded
    neighbour by more than the turn limit, and the aorta's seed 0 stopped with 6 degenerate triangles.)"""
    s = noisy(read_surface(data_dir / f"{model_id}.stl", scale=manifest[model_id]["scale_to_mm"]), 0.1, seed)
    path, msh = tmp_path / "noisy.stl", tmp_path / "noisy.msh"
    write_surface(path, s)
    assert main(["mesh", str(path), "-o", str(msh), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["verification"]["passed"]
    remeshed = next(stage for stage in summary["stages"] if stage["name"] == "remesh")
    assert remeshed["max_f"] < 2.0 and remeshed["feature_patches"] == 0  # noise makes no feature line
    pairs = len(self_intersections(s))
    if pairs:
        assert any(f"smoothed away {pairs} small self-intersection(s)" in w for w in summary["warnings"])
    stats, _ = gmsh_check(msh)
    assert set(stats) == {"Tetrahedron 10", "Prism 18"}
    assert all(min_det > 0 for _, min_det in stats.values()), stats


def test_a_noisy_model_meshes_with_the_repair_named(data_dir, tmp_path, capsys):
    # the Taubin-smoothed noisy T0 meshes too, both preparations named
    path = tmp_path / "noisy_aorta.stl"
    write_surface(path, noisy(read_surface(data_dir / "abdominal_aorta.stl"), 0.1, 0))
    assert main(["mesh", str(path), "-o", str(tmp_path / "m.msh"), "--order", "1", "--boundary-layer", "1",
                 "--smooth", "taubin"]) == 0
    out = capsys.readouterr().out
    assert "smoothed away 172 small self-intersection(s) (crossing triangle pairs) in 23 region(s)" in out
    assert "smoothed T0 (taubin" in out


def test_two_parts_through_each_other_are_refused():
    tube = figure_eight_tube()
    assert len(self_intersections(tube)) > 20
    with pytest.raises(BadInputError, match="far apart along it.*fix the segmentation there"):
        repair_surface(tube)


def test_crossings_that_need_large_moves_are_refused(data_dir):
    s = noisy(read_surface(data_dir / "cerebral_aneurysm.stl", scale=1000), 0.3, 0)
    with pytest.raises(BadInputError, match=r"intersects itself near .* more than 0.5 × the local edge"):
        repair_surface(s)
