"""A real P2-P1 solve on our exported mesh: Taylor–Hood Stokes (scikit-fem) against Poiseuille."""

import json
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from xdmf_grids import meshio_grids

import exporters
from vascfem.base.node_order import from_format
from vascfem.highorder.prism_split import split_prisms
from vascfem.model import CellBlock, VolumeMesh
from verification.stokes import poiseuille_check
from verification.tube_mesh import quadratic_tube, straighten

R, L, H = 1.0, 2.0, 0.3  # R_el = edge / radius = 0.3


def _read_fenics_export(path, tmp_path) -> VolumeMesh:
    """Return the mesh as meshio reads our FEniCS-profile .xdmf, back in the internal node order."""
    grids = meshio_grids(path, tmp_path)
    info = {i.get("Name"): i.get("Value") for i in ET.parse(path).getroot().find("Domain").findall("Information")}
    mesh, facets = grids["mesh"], grids["facet_tags"]
    tet = from_format(mesh.cells_dict["tetra10"], "tetra10", "vtk")
    tri = from_format(facets.cells_dict["triangle6"], "triangle6", "vtk")
    return VolumeMesh(mesh.points, [CellBlock("tetra10", tet, mesh.cell_data["cell_tags"][0])],
                      [CellBlock("triangle6", tri, facets.cell_data["facet_tags"][0])], order=2,
                      n_vertices=json.loads(info["n_vertices"]))


@pytest.fixture(scope="module")
def curved_result(tmp_path_factory):
    folder = tmp_path_factory.mktemp("stokes")
    exporters.write(folder / "tube.xdmf", quadratic_tube(R, L, H))
    return poiseuille_check(_read_fenics_export(folder / "tube.xdmf", folder), R, L)


def test_taylor_hood_on_our_curved_p2_export_matches_poiseuille(curved_result):
    assert curved_result["velocity_error"] < 1e-3
    assert curved_result["wss_error"] < 0.01  # the goal is 3 % at R_el 0.3
    assert curved_result["pressure_drop_error"] < 5e-3
    assert curved_result["wall_area"] == pytest.approx(2 * np.pi * R * L, rel=1e-4)


def test_straight_edged_mesh_is_clearly_worse(curved_result):
    straight = poiseuille_check(straighten(quadratic_tube(R, L, H)), R, L)
    assert straight["n_cells"] == curved_result["n_cells"]
    assert straight["wss_error"] > 4 * curved_result["wss_error"]
    assert straight["velocity_error"] > 10 * curved_result["velocity_error"]
    assert straight["pressure_drop_error"] > 10 * curved_result["pressure_drop_error"]


def test_boundary_layer_mesh_split_for_fenics_solves_as_well():
    short = 1.0
    result = poiseuille_check(split_prisms(quadratic_tube(R, short, H, n_layers=2)), R, short)
    assert result["velocity_error"] < 1e-3 and result["wss_error"] < 0.01
