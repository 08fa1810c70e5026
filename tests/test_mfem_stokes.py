"""examples/mfem_stokes.py (PyMFEM, the `test` extra) on our mixed tet10 + wedge18 MSH 4.1: Poiseuille in a tube.

With --viscous gradient the outlet's natural condition μ ∂u/∂n − p n = 0 holds for Poiseuille flow, so
the exact pressure drop of a tube of radius R and length L carrying Q is 8 μ L Q / (π R⁴). The curved
P2 mesh (order-2 nodes on the circle) is compared with the P1 mesh of its corner vertices (a polygonal
tube), both solved with the same P2-P1 Taylor–Hood elements.
"""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import exporters
from vascfem.boundaries import mesh_boundaries, sidecar_path, write_boundaries
from vascfem.model import VolumeMesh
from verification.tube_mesh import quadratic_tube

pytest.importorskip("mfem.ser")

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "mfem_stokes.py"
R, L, H, MU, Q = 1.0, 3.0, 0.3, 1.0, np.pi
EXACT = 8 * MU * L * Q / (np.pi * R**4)


def _solve(path: Path, mesh: VolumeMesh, *flags) -> dict:
    """Write `mesh` as .msh with its boundary JSON, run the example with --json, return its result."""
    exporters.write(path, mesh)
    write_boundaries(sidecar_path(path), mesh_boundaries(mesh))
    run = subprocess.run([sys.executable, str(EXAMPLE), str(path), "--flow", str(Q), "--viscosity", str(MU),
                          "--json", *flags], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    return json.loads(run.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    folder = tmp_path_factory.mktemp("mfem")
    tube = quadratic_tube(R, L, H, n_layers=2)
    assert {b.type for b in tube.cells} == {"tetra10", "wedge18"}
    return {order: _solve(folder / f"tube{order}.msh", mesh, "--viscous", "gradient")
            for order, mesh in ((2, tube), (1, tube.corner_mesh()))}


def test_p2_mesh_gives_poiseuille_pressure_drop(results):
    p2 = results[2]
    assert set(p2) >= {"pressure_drop", "outlet_flows", "cells"}
    assert abs(p2["pressure_drop"] / EXACT - 1) < 1e-3  # measured 1.7e-4 at R_el 0.3
    assert p2["outlet_flows"]["outlet_1"] == pytest.approx(Q, rel=1e-3)
    assert abs(p2["mass_balance"]) < 1e-9  # the quad9 cap faces of the prisms need mfem_stokes.BOUNDARY_ORDER


def test_p1_mesh_is_much_worse(results):
    errors = {k: abs(r["pressure_drop"] / EXACT - 1) for k, r in results.items()}
    assert results[1]["cells"] == results[2]["cells"]
    assert errors[1] > 0.01  # measured 2.4 %: the polygon's smaller area
    assert errors[1] > 20 * errors[2]
