"""The wall curving computed from the layer while the core is meshed (`vascfem.highorder.curving`):
the quadratic mesh made with it has the bits of the one made without it, on a real model and with
every kind of layer and core; a curving of another mesh is set aside, with a warning; the volume stage's steps run on
its own thread, then on the caller's."""

import threading
import time

import numba
import numpy as np
import pytest
from test_features import lens
from test_quadratic import R, true_cylinder
from volume_fixtures import cylinder

from vascfem.highorder import curving, jacobian
from vascfem.highorder.curving import wall_curving_steps
from vascfem.highorder.quadratic import upgrade_to_quadratic
from vascfem.model import WALL_ID
from vascfem.pipeline import run_pipeline
from vascfem.volume.build import BackgroundSteps, build_volume


def assert_same_upgrade(linear, reference, curving, features=None):
    """Assert that the upgrade with `curving` has the points, cells, facets and report (timings aside)
    of the upgrade without it; return the report."""
    with_it, report = upgrade_to_quadratic(linear, reference, features=features, curving=curving)
    without, plain = upgrade_to_quadratic(linear, reference, features=features)
    assert with_it.points.tobytes() == without.points.tobytes()
    for a, b in zip(with_it.cells + with_it.facets, without.cells + without.facets, strict=True):
        assert (a.type, a.data.dtype) == (b.type, b.data.dtype)
        assert np.array_equal(a.data, b.data) and np.array_equal(a.tags, b.tags)
    timings = {"curving_placed_seconds"}
    assert {k: v for k, v in report.items() if "seconds" not in k} == \
        {k: v for k, v in plain.items() if "seconds" not in k}
    assert set(report) - set(plain) == timings
    return report


def test_the_pipeline_hands_the_wall_curving_to_the_quadratic_stage_with_the_same_bits(data_dir, monkeypatch):
    monkeypatch.setattr(curving, "BOUNDS_STEP", 2 * jacobian.CHUNK)  # several steps of wedge bounds, and a tail
    model = run_pipeline(data_dir / "ica_tube.stl", until="volume")
    n_wedges = len(model.volume.block("wedge").data)
    steps = curving.bound_steps(n_wedges)
    assert len(steps) > 1 and np.array_equal(np.concatenate(steps), np.arange(n_wedges))
    assert all(len(r) % jacobian.CHUNK == 0 for r in steps[:-1]) and len(steps[-1]) > jacobian.CHUNK
    counts = model.log[-1].counts
    assert model.curving is not None and counts["layer_work_seconds"] >= counts["layer_work_after_core_seconds"] >= 0
    assert model.curving.wedge_bounds is not None and model.curving.wedge_bounds[0].min() > 0
    report = assert_same_upgrade(model.volume, model.capped, model.curving, model.features)
    assert report["curved_edges"] > report["wall_edges"] > 0


def cylinder_case(**build):
    """Return (linear mesh, T0, WallCurving) of the coarse cylinder built with `build`."""
    got = {}

    def work(layer):
        got["curving"] = yield from wall_curving_steps(layer, reference_for(layer))

    def reference_for(layer):
        tri = layer.block("triangle")
        z = {int(k): layer.points[tri.data[tri.tags == k]][..., 2].mean() for k in np.unique(tri.tags) if k != WALL_ID}
        got["reference"] = true_cylinder(R, 4.0, tuple(sorted(z, key=z.get)))
        return got["reference"]

    surface = cylinder(R, 4.0, 0.5 * R)
    linear, _ = build_volume(surface, layer_work=work, **build)
    alone, _ = build_volume(surface, **build)
    assert linear.points.tobytes() == alone.points.tobytes()  # the layer work changes nothing of the linear mesh
    for a, b in zip(linear.cells + linear.facets, alone.cells + alone.facets, strict=True):
        assert a.type == b.type and np.array_equal(a.data, b.data) and a.data.dtype == b.data.dtype
    return linear, got["reference"], got["curving"]


@pytest.mark.parametrize("build", [dict(boundary_layer=3, bl_thickness=0.25), dict(boundary_layer=0),
                                   dict(boundary_layer=2, core_mesher="tetgen"),
                                   dict(boundary_layer=2, tetrahedralize_bl=True)],
                         ids=["layer", "no-layer", "tetgen", "split-layer"])
def test_every_kind_of_layer_and_core_gets_the_same_quadratic_mesh(build):
    linear, reference, curving = cylinder_case(**build)
    assert (curving.wedge_bounds is not None) == (build["boundary_layer"] > 0 and "tetrahedralize_bl" not in build)
    report = assert_same_upgrade(linear, reference, curving)
    assert report["max_wall_displacement"] > 0


def test_feature_line_nodes_come_from_the_curving_with_the_same_bits():
    from vascfem.remesh.driver import reference_patches, remesh

    t0 = lens()
    size = np.full(t0.n_points, 0.2)
    patches = reference_patches(t0, size, 45.0)
    surface, _ = remesh(t0, size, patches=patches)
    got = {}

    def work(layer):
        got["curving"] = yield from wall_curving_steps(layer, t0, patches)

    linear, _ = build_volume(surface, boundary_layer=1, layer_work=work)
    assert got["curving"].feature_line_edges > 0
    assert assert_same_upgrade(linear, t0, got["curving"], patches)["feature_line_edges"] > 0


def test_a_curving_of_another_mesh_or_other_options_is_not_used_but_said():
    """The curving is a cache of the stage's own work: one that does not fit is set aside with a warning,
    and the upgrade is the one computed without it."""
    linear, reference, curving = cylinder_case(boundary_layer=3, bl_thickness=0.25)
    other, _, _ = cylinder_case(boundary_layer=2, bl_thickness=0.25)
    for mesh, options, reason in ((other, {}, "another mesh"), (linear, {"curve_layer": False}, "curve_layer")):
        with pytest.warns(UserWarning, match=f"{reason}.*computed here instead"):
            got, report = upgrade_to_quadratic(mesh, reference, curving=curving, **options)
        want, plain = upgrade_to_quadratic(mesh, reference, **options)
        assert got.points.tobytes() == want.points.tobytes()
        assert all(np.array_equal(a.data, b.data) for a, b in zip(got.cells, want.cells, strict=True))
        assert "curving_placed_seconds" not in report


def test_background_steps_run_on_their_thread_then_on_the_callers():
    seen, holder, started = [], {}, threading.Event()

    def steps():
        started.set()
        while "work" not in holder or not holder["work"]._handed:  # the first step lasts until finish is called
            time.sleep(0.005)
        seen.append((threading.get_ident(), numba.get_num_threads()))
        yield
        for _ in range(3):
            seen.append((threading.get_ident(), numba.get_num_threads()))
            yield

    holder["work"] = BackgroundSteps(steps())
    started.wait()
    total, after = holder["work"].finish()
    me = threading.get_ident()
    assert seen[0][0] != me and seen[0][1] == 1
    assert all(s == (me, numba.get_num_threads()) for s in seen[1:]) and len(seen) == 4
    assert total >= after >= 0


def test_a_failing_step_is_raised_by_finish():
    def steps():
        yield
        raise ValueError("step failed")

    work = BackgroundSteps(steps())
    with pytest.raises(ValueError, match="step failed"):
        work.finish()
