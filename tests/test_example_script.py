"""examples/mesh_for_solver.py: a solver receives the P2 mesh and its boundary ids intact."""

import importlib.util

import pytest

import vascfem
from conftest import ROOT


def load_example():
    spec = importlib.util.spec_from_file_location("mesh_for_solver", ROOT / "examples" / "mesh_for_solver.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow
def test_example_hands_mesh_and_ids_to_scikit_fem(data_dir):
    example = load_example()
    model = vascfem.mesh_vessel(data_dir / "abdominal_aorta.stl", rel=0.6, boundary_layer=1)
    fluxes = example.solve_potential(model)
    assert set(fluxes) == {"inlet", "outlet_1", "outlet_2"}
    assert fluxes["inlet"] > 0 and fluxes["outlet_1"] < 0 and fluxes["outlet_2"] < 0
    assert sum(fluxes.values()) == pytest.approx(0, abs=1e-8 * fluxes["inlet"])
