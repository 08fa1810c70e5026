"""The per-span peak memory (vascfem.base.memory) that the stage log and `vascfem mesh --json` report."""

import sys

import numpy as np
import pytest

from vascfem.base.memory import peak_mb, span

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="VmHWM is Linux's")


def test_a_span_sees_its_own_peak_not_the_runs_so_far():
    with span() as big:
        a = np.ones(2 ** 25)  # 256 MB, touched
        del a
    with span() as small:
        b = np.ones(2 ** 20)
        del b
    assert big["peak_mb"] > small["peak_mb"] + 200
    assert small["seconds"] >= 0 and peak_mb() is not None


def test_the_stage_log_carries_each_stages_peak():
    from vascfem.model import MeshModel, Surface

    s = Surface(np.zeros((3, 3)), np.array([[0, 1, 2]]), np.array([1]))
    model = MeshModel(reference=s, surface=s)
    with model.stage("big"):
        a = np.ones(2 ** 25)
        del a
    with model.stage("small"):
        pass
    assert model.log[0].peak_mb > model.log[1].peak_mb + 200
