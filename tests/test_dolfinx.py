"""DOLFINx reads what we write, in DOLFINx's own Python (`dolfinx_env`: the 0.11 wheel where a Python 3.12
venv has it, else Debian's 0.5; skipped where neither is): the fenics `.vtkhdf` through
`dolfinx.io.vtkhdf.read_mesh`, the `.msh` through `dolfinx.io.gmsh.read_from_msh`, and
`examples/dolfinx_stokes.py` on straight tubes against Poiseuille.
The profiles of `.vtkhdf` are checked by h5py and VTK here too. The carotid cases are in test_solver_coupling."""

import json
import subprocess
from pathlib import Path

import h5py
import numpy as np
import pytest
import vtk
from dolfinx_env import SKIP_REASON, dolfinx_imports, dolfinx_python, dolfinx_version

import exporters
from exporters.vtu.vtu import cell_types
from vascfem import MeshOptions
from vascfem.app.cli import build_parser
from vascfem.app.mesh_command import writer_options
from vascfem.errors import BadInputError
from vascfem.highorder.prism_split import split_prisms
from vascfem.model import MeshModel, Surface
from vascfem.volume.blocks import corner_mesh
from verification.tube_mesh import quadratic_tube

ROOT = Path(__file__).resolve().parents[1]
R, EDGE = 1.0, 0.35
VOLUME = np.pi * R**2 * 2.0


@pytest.fixture(scope="module")
def hybrid():
    """tet10 core + 2 wedge18 layers, curved wall, R = 1, L = 2."""
    return quadratic_tube(R, 2.0, EDGE, n_layers=2)


def _run_dolfinx(*args, cwd) -> dict:
    """Run a script in the DOLFINx Python and return the JSON of its last stdout line."""
    python = dolfinx_python()
    if python is None:
        pytest.skip(SKIP_REASON)
    out = subprocess.run([python, *map(str, args)], capture_output=True, text=True, timeout=900, cwd=cwd)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def _model(mesh) -> MeshModel:
    empty = Surface(np.zeros((0, 3)), np.zeros((0, 3)))
    return MeshModel(reference=empty, surface=empty, volume=mesh)


# --- the two profiles of .vtkhdf, read by h5py and VTK ---------------------------------------

def test_fenics_vtkhdf_holds_the_split_mesh_as_lagrange_tets_and_no_facets(tmp_path, hybrid):
    exporters.write(tmp_path / "m.vtkhdf", hybrid)  # the default profile
    split = split_prisms(hybrid)
    n_tets = len(split.block("tetra10").data)
    assert n_tets == len(hybrid.block("tetra10").data) + 3 * len(hybrid.block("wedge18").data)
    with h5py.File(tmp_path / "m.vtkhdf") as h5:
        root = h5["VTKHDF"]
        assert set(np.unique(root["Types"][()])) == {71} and root["NumberOfCells"][0] == n_tets
        assert list(root["CellData"]) == ["RegionIds"] and set(np.unique(root["CellData/RegionIds"][()])) == {1, 2}
        assert root["FieldData/Profile"][0] == b"fenics"
    reader = vtk.vtkHDFReader()
    reader.SetFileName(str(tmp_path / "m.vtkhdf"))
    reader.Update()
    assert set(cell_types(reader.GetOutput())) == {71}
    back = exporters.read(tmp_path / "m.vtkhdf")
    assert back.facets == [] and back.n_vertices == hybrid.n_vertices
    np.testing.assert_array_equal(back.points, hybrid.points)
    ours, theirs = split.block("tetra10"), back.block("tetra10")
    np.testing.assert_array_equal(np.sort(ours.data, axis=0), np.sort(theirs.data, axis=0))


def test_fenics_vtkhdf_of_a_linear_mesh_is_linear_tets(tmp_path, hybrid):
    exporters.write(tmp_path / "m.vtkhdf", corner_mesh(hybrid))
    with h5py.File(tmp_path / "m.vtkhdf") as h5:
        assert set(np.unique(h5["VTKHDF/Types"][()])) == {10}


def test_hybrid_vtkhdf_keeps_prisms_facets_and_ids(tmp_path, hybrid):
    exporters.write(tmp_path / "m.vtkhdf", hybrid, profile="hybrid")
    with h5py.File(tmp_path / "m.vtkhdf") as h5:
        assert set(np.unique(h5["VTKHDF/Types"][()])) == {24, 32, 22, 28}
        assert set(np.unique(h5["VTKHDF/CellData/CellEntityIds"][()])) == {0, 1, 2, 3}


def test_unknown_vtkhdf_profile_is_bad_input_and_nothing_written(tmp_path, hybrid):
    with pytest.raises(BadInputError, match="unknown VTKHDF profile 'paraview'; choose one of fenics, hybrid"):
        exporters.write(tmp_path / "m.vtkhdf", hybrid, profile="paraview")
    assert not list(tmp_path.iterdir())


def test_vtkhdf_profile_option_reaches_the_writer(hybrid):
    args = build_parser().parse_args(["mesh", "s.stl", "-o", "m.vtkhdf", "--vtkhdf-profile", "hybrid"])
    assert args.vtkhdf_profile == "hybrid"
    assert writer_options(Path("m.vtkhdf"), MeshOptions(vtkhdf_profile="hybrid"), hybrid) == {"profile": "hybrid"}
    assert writer_options(Path("m.vtkhdf"), MeshOptions(), hybrid) == {"profile": "fenics"}


# --- DOLFINx's own readers -------------------------------------------------------------------

def test_dolfinx_vtkhdf_reader_takes_the_fenics_file_at_degree_2(tmp_path, hybrid):
    if dolfinx_python() is not None and dolfinx_version() < (0, 10):
        pytest.skip(f"DOLFINx {dolfinx_version()} has no dolfinx.io.vtkhdf.read_mesh (0.10 on)")
    exporters.write(tmp_path / "m.vtkhdf", hybrid)
    exporters.write(tmp_path / "m.xdmf", hybrid, split_prisms=True)
    script = ROOT / "tests" / "dolfinx_read.py"
    vtkhdf = _run_dolfinx(script, tmp_path / "m.vtkhdf", cwd=tmp_path)
    xdmf = _run_dolfinx(script, tmp_path / "m.xdmf", cwd=tmp_path)
    assert vtkhdf["cell_type"] == "tetrahedron" and vtkhdf["degree"] == 2
    assert vtkhdf["n_cells"] == xdmf["n_cells"] == len(split_prisms(hybrid).block("tetra10").data)
    assert vtkhdf["volume"] == pytest.approx(xdmf["volume"], rel=1e-12)
    assert vtkhdf["volume"] == pytest.approx(VOLUME, rel=1e-4)


def test_dolfinx_gmsh_reader_takes_the_mixed_msh_without_tags_and_the_all_tet_msh_with_them(tmp_path, hybrid):
    if dolfinx_python() is not None and (dolfinx_version() < (0, 10) or not dolfinx_imports("gmsh")):
        pytest.skip("needs DOLFINx >= 0.10 with the gmsh module in its Python (pip install gmsh), as .ci/run installs")
    exporters.write(tmp_path / "hybrid.msh", hybrid)
    exporters.write(tmp_path / "tets.msh", split_prisms(hybrid))  # = vascfem mesh --tetrahedralize-bl
    script = ROOT / "tests" / "dolfinx_read.py"
    mixed = _run_dolfinx(script, tmp_path / "hybrid.msh", cwd=tmp_path)
    assert mixed["cells_per_type"] == {"prism": len(hybrid.block("wedge18").data),
                                       "tetrahedron": len(hybrid.block("tetra10").data)}
    assert mixed["degrees"] == [2, 2] and mixed["tags"] is False  # DOLFINx 0.11 gives no tags on a mixed mesh
    assert set(mixed["physical_groups"]) == {"wall", "inlet", "outlet_1", "core", "boundary_layer"}
    tets = _run_dolfinx(script, tmp_path / "tets.msh", cwd=tmp_path)
    assert tets["tags"] and tets["degree"] == 2 and set(tets["areas"]) == {"1", "2", "3"}
    assert tets["volume"] == pytest.approx(VOLUME, rel=1e-4) and tets["areas"]["1"] == pytest.approx(4 * np.pi * R, rel=1e-4)


# --- the Stokes example ----------------------------------------------------------------------

def test_stokes_example_pressure_gradient_is_poiseuilles(tmp_path):
    """Δp(L=4) − Δp(L=2) = 8 μ (4 − 2) Q / (π R⁴): the outlet's traction-free end correction (0.41 of
    10.2 Pa at L = 4, the same at L = 2 and 8) cancels in the difference; measured 5e-5."""
    results = {}
    for length in (2.0, 4.0):
        path = tmp_path / f"tube{length:g}.xdmf"
        exporters.write_model(path, _model(quadratic_tube(R, length, EDGE, n_layers=2)), split_prisms=True)
        results[length] = _run_dolfinx(ROOT / "examples" / "dolfinx_stokes.py", path, "--flow", 1, "--viscosity", 1,
                                       "--json", cwd=tmp_path)
    r = results[4.0]
    assert list(r)[:3] == ["pressure_drop", "outlet_flows", "cells"] and set(r["outlet_flows"]) == {"outlet_1"}
    assert r["cells"] == len(split_prisms(quadratic_tube(R, 4.0, EDGE, n_layers=2)).block("tetra10").data)
    assert abs(r["mass_balance"]) < 1e-10 and r["outlet_flows"]["outlet_1"] == pytest.approx(r["inflow"], rel=1e-10)
    assert r["inflow"] == pytest.approx(1.0, rel=1e-3)
    gradient = (r["pressure_drop"] - results[2.0]["pressure_drop"]) / 2.0
    assert gradient == pytest.approx(8 * r["inflow"] / np.pi, rel=1e-3)
    assert (tmp_path / "tube4_velocity.pvd").is_file()
