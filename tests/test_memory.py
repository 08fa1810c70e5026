"""The per-span peak memory (vascfem.base.memory) that the stage log and `vascfem mesh --json` report."""

import sys

import numpy as np
import pytest

from vascfem.base.memory import peak_mb, span

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="VmHWM is Linux's")


def test_a_span_sees_its_own_peak_not_the_runs_so_far(monkeypatch):
    monkeypatch.setenv("VASCFEM_PEAK_PER_SPAN", "1")
    with span() as big:
        a = np.ones(2 ** 25)  # 256 MB, touched
        del a
    with span() as small:
        b = np.ones(2 ** 20)
        del b
    assert big["peak_mb"] > small["peak_mb"] + 200
    assert small["seconds"] >= 0 and peak_mb() is not None


def test_by_default_the_peak_is_the_runs_so_far_and_the_kernels_account_is_kept(monkeypatch):
    import resource

    monkeypatch.delenv("VASCFEM_PEAK_PER_SPAN", raising=False)
    with span():
        a = np.ones(2 ** 25)
        del a
    with span() as later:
        pass
    assert later["peak_mb"] >= 256
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 >= later["peak_mb"] - 1


def test_the_stage_log_carries_each_stages_peak(monkeypatch):
    monkeypatch.setenv("VASCFEM_PEAK_PER_SPAN", "1")
    from vascfem.model import MeshModel, Surface

    s = Surface(np.zeros((3, 3)), np.array([[0, 1, 2]]), np.array([1]))
    model = MeshModel(reference=s, surface=s)
    with model.stage("big"):
        a = np.ones(2 ** 25)
        del a
    with model.stage("small"):
        pass
    assert model.log[0].peak_mb > model.log[1].peak_mb + 200


def test_a_runs_children_figure_counts_only_the_children_it_started(monkeypatch):
    from vascfem.base import memory

    monkeypatch.setattr(memory, "CHILD_PEAKS", [5000.0])  # an earlier run's core mesher in the same process
    started = len(memory.CHILD_PEAKS)
    assert memory.children_peak_mb(started) is None
    memory.record_child_peak(120.0)
    memory.record_child_peak(None)
    assert memory.children_peak_mb(started) == 120.0 and memory.children_peak_mb() == 5000.0
