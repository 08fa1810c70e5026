"""Solver coupling on the carotid bifurcation (R_el 0.5, one prism layer): the boundary metadata
against DOLFINx's and Gmsh's own integration, the default (fenics) .vtkhdf through VTK's vtkHDFReader
and DOLFINx's, probe points located by VTK inside the mesh, and the DOLFINx Stokes example's mass
balance and pressure drop. DOLFINx runs in its own Python (dolfinx_env: 0.11 where there is one)."""

import fcntl
import json
import subprocess
import xml.etree.ElementTree as ET
from pathlib import Path

import gmsh
import h5py
import numpy as np
import pytest
import vtk
from dolfinx_env import SKIP_REASON, dolfinx_python, dolfinx_version
from vtk.util.numpy_support import vtk_to_numpy

from vascfem.app.cli import build_parser, main
from vascfem.base.gmsh_session import gmsh_model

ROOT = Path(__file__).resolve().parents[1]
PROBES = 4


@pytest.fixture(scope="module")
def carotid(data_dir, tmp_path_factory):
    """The carotid meshed once for every xdist worker (a file lock in the shared temp folder):
    .msh, FEniCS .xdmf, .vtkhdf and native .h5, with the summary of `vascfem mesh --json`."""
    base = tmp_path_factory.getbasetemp()  # pytest-N/popen-gwK under xdist: share pytest-N, this run's only
    shared = (base.parent if base.name.startswith("popen-gw") else base) / "carotid_r05"
    shared.mkdir(exist_ok=True)
    summary_path = shared / "summary.json"
    with open(shared / "lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not summary_path.is_file():
            argv = ["mesh", str(data_dir / "carotid_bifurcation.stl"), "--scale", "1000", "--rel", "0.5",
                    "--boundary-layer", "1", "--probes", str(PROBES), "--json",
                    "-o", str(shared / "car.msh"), "-o", str(shared / "car.xdmf"),
                    "-o", str(shared / "car.vtkhdf"), "-o", str(shared / "native.h5")]
            args = build_parser().parse_args(argv)
            summary, _ = args.func(args)
            summary_path.write_text(json.dumps(summary, default=float))
    return shared, json.loads(summary_path.read_text())


def _gmsh_facet_areas_and_volume(path: Path):
    """Return ({physical surface tag: ∫ dA by Gmsh's Gauss10 on the curved facets}, ∫ det J dV by
    Gauss6, exact for det J of tet10 (degree 3) and prism18 (4 × 5))."""
    with gmsh_model("areas"):
        gmsh.merge(str(path))
        areas, volume = {}, 0.0
        for dim, tag in gmsh.model.getPhysicalGroups():
            total = 0.0
            for entity in gmsh.model.getEntitiesForPhysicalGroup(dim, tag):
                for t in gmsh.model.mesh.getElementTypes(dim, entity):
                    local, weights = gmsh.model.mesh.getIntegrationPoints(t, "Gauss10" if dim == 2 else "Gauss6")
                    _, det, _ = gmsh.model.mesh.getJacobians(t, local, entity)
                    total += float((np.abs(det).reshape(-1, len(weights)) @ weights).sum())
            if dim == 2:
                areas[tag] = total
            else:
                volume += total
    return areas, volume


def test_boundary_json_beside_the_meshes_and_inside_them(carotid, data_dir, capsys):
    folder, summary = carotid
    sidecar = json.loads((folder / "car.boundaries.json").read_text())
    assert sidecar["boundaries"] == summary["boundaries"]["boundaries"]
    assert json.loads((folder / "native.boundaries.json").read_text())["boundaries"] == sidecar["boundaries"]
    with h5py.File(folder / "native.h5") as h5:
        assert json.loads(h5["facets"].attrs["boundaries"])["boundaries"] == sidecar["boundaries"]
    info = {i.get("Name"): i.get("Value") for i in ET.parse(folder / "car.xdmf").getroot().iter("Information")}
    assert json.loads(info["boundaries"])["boundaries"] == sidecar["boundaries"]
    by_role = {}
    for b in sidecar["boundaries"]:
        by_role.setdefault(b["role"], []).append(b)
    assert len(by_role["wall"]) == 1 and len(by_role["inlet"]) == 1 and len(by_role["outlet"]) == 2
    for key in ("split_area", "split_murray"):
        assert sum(b[key] for b in by_role["outlet"]) == pytest.approx(1.0, abs=1e-12)
    inlet = by_role["inlet"][0]
    assert inlet["mean_velocity_per_unit_flow"] * inlet["area"] == pytest.approx(1.0, rel=1e-12)
    # `vascfem info` on the surface: the same ids, roles, outward normals, and disc areas within 1%
    assert main(["info", str(data_dir / "carotid_bifurcation.stl"), "--scale", "1000", "--json"]) == 0
    openings = {b["id"]: b for b in json.loads(capsys.readouterr().out)["boundaries"]["boundaries"]}
    for b in by_role["inlet"] + by_role["outlet"]:
        assert openings[b["id"]]["role"] == b["role"]
        assert np.dot(openings[b["id"]]["normal"], b["normal"]) > 0.9999
        assert b["area"] == pytest.approx(openings[b["id"]]["area"], rel=0.01)


def test_areas_equal_gmsh_and_dolfinx_integration(carotid):
    folder, summary = carotid
    ours = {b["id"]: b["area"] for b in summary["boundaries"]["boundaries"]}
    gmsh_areas, _ = _gmsh_facet_areas_and_volume(folder / "car.msh")
    assert set(gmsh_areas) == set(ours)
    for i, area in ours.items():
        assert area == pytest.approx(gmsh_areas[i], rel=1e-5)
    if dolfinx_python() is None:
        pytest.skip(SKIP_REASON)
    out = subprocess.run([dolfinx_python(), str(Path(__file__).with_name("dolfinx_read.py")), str(folder / "car.xdmf")],
                         capture_output=True, text=True, timeout=600, cwd=folder)
    assert out.returncode == 0, out.stderr[-2000:]
    dolfinx_areas = json.loads(out.stdout.strip().splitlines()[-1])["areas"]
    for i, area in ours.items():
        assert area == pytest.approx(dolfinx_areas[str(i)], rel=1e-5)


def _vtk_reference_rule(vtk_type: int):
    """Return (parametric points (k, 3), weights) exact for det J of tet10 (degree 3) and wedge18
    (degree 4 in the triangle, 5 along it): collapsed Gauss on VTK's reference tet / wedge."""
    t, w = np.polynomial.legendre.leggauss(5)
    t, w = (t + 1) / 2, w / 2
    a, b, c = (x.ravel() for x in np.meshgrid(t, t, t, indexing="ij"))
    wa, wb, wc = (x.ravel() for x in np.meshgrid(w, w, w, indexing="ij"))
    if vtk_type in (24, 71):
        points = np.stack([a, b * (1 - a), c * (1 - a) * (1 - b)], 1)
        return points, wa * wb * wc * (1 - a) ** 2 * (1 - b)
    return np.stack([a, b * (1 - a), c], 1), wa * wb * wc * (1 - a)


def _vtk_volume(grid, vtk_type: int) -> float:
    """Return Σ ∫ det J over the cells of this type, with VTK's own shape-function derivatives."""
    cls, n = {24: (vtk.vtkQuadraticTetra, 10), 71: (vtk.vtkQuadraticTetra, 10),  # 71: Lagrange, same nodes
              32: (vtk.vtkBiQuadraticQuadraticWedge, 18)}[vtk_type]
    points, weights = _vtk_reference_rule(vtk_type)
    derivs = []
    for p in points:
        d = [0.0] * (3 * n)
        cls.InterpolationDerivs(list(p), d)
        derivs.append(np.reshape(d, (3, n)))
    derivs = np.array(derivs)
    types = vtk_to_numpy(grid.GetCellTypes())
    offsets = vtk_to_numpy(grid.GetCells().GetOffsetsArray())
    conn = vtk_to_numpy(grid.GetCells().GetConnectivityArray())
    rows = conn[offsets[np.flatnonzero(types == vtk_type)][:, None] + np.arange(n)]
    x = vtk_to_numpy(grid.GetPoints().GetData())[rows]
    jac = np.einsum("kdn,cnj->ckjd", derivs, x)
    return float((np.linalg.det(jac) @ weights).sum())


def _read_vtkhdf(path: Path):
    reader = vtk.vtkHDFReader()
    reader.SetFileName(str(path))
    reader.Update()
    return reader.GetOutput()


def test_vtk_reads_the_vtkhdf_with_counts_types_volume_of_the_msh(carotid):
    folder, summary = carotid
    grid = _read_vtkhdf(folder / "car.vtkhdf")  # the fenics profile: the split mesh as Lagrange tets (71)
    types, counts = np.unique(vtk_to_numpy(grid.GetCellTypes()), return_counts=True)
    cells = summary["cells"]
    assert dict(zip(types.tolist(), counts.tolist())) == {71: cells["tetra10"] + 3 * cells["wedge18"]}
    _, msh_volume = _gmsh_facet_areas_and_volume(folder / "car.msh")
    assert _vtk_volume(grid, 71) == pytest.approx(msh_volume, rel=1e-10)
    cd, fd = grid.GetCellData(), grid.GetFieldData()
    assert cd.GetArray("CellEntityIds") is None and set(np.unique(vtk_to_numpy(cd.GetArray("RegionIds")))) == {1, 2}
    names = fd.GetAbstractArray("FacetNames")
    assert {names.GetValue(i) for i in range(names.GetNumberOfValues())} == {"1=wall", "2=inlet", "3=outlet_1", "4=outlet_2"}
    boundaries = json.loads(fd.GetAbstractArray("Boundaries").GetValue(0))
    assert boundaries["boundaries"] == summary["boundaries"]["boundaries"]


def test_probe_points_lie_inside_the_mesh(carotid):
    folder, summary = carotid
    probes = json.loads((folder / "car.boundaries.json").read_text())["probes"]
    n_lines = 2
    assert probes["per_line"] == PROBES and len(probes["points"]) + probes["dropped"] == PROBES * n_lines
    assert len(probes["points"]) == PROBES * n_lines
    grid = _read_vtkhdf(folder / "car.vtkhdf")
    solid = vtk.vtkExtractCellsByType()
    solid.SetInputData(grid)
    solid.AddCellType(71)
    solid.Update()
    locator = vtk.vtkCellLocator()
    locator.SetDataSet(solid.GetOutput())
    locator.BuildLocator()
    found = [locator.FindCell(list(p)) for p in probes["points"]]
    assert min(found) >= 0


def _dolfinx_json(*args, cwd) -> dict:
    """Run a script in the DOLFINx Python (skip where there is none); return its last line's JSON."""
    if dolfinx_python() is None:
        pytest.skip(SKIP_REASON)
    out = subprocess.run([dolfinx_python(), *map(str, args)], capture_output=True, text=True, timeout=900, cwd=cwd)
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_dolfinx_reads_the_default_vtkhdf_as_the_split_mesh_of_the_xdmf(carotid):
    folder, summary = carotid
    if dolfinx_python() is not None and dolfinx_version() < (0, 10):
        pytest.skip(f"DOLFINx {dolfinx_version()} has no dolfinx.io.vtkhdf.read_mesh (0.10 on)")
    script = Path(__file__).with_name("dolfinx_read.py")
    vtkhdf = _dolfinx_json(script, folder / "car.vtkhdf", cwd=folder)
    xdmf = _dolfinx_json(script, folder / "car.xdmf", cwd=folder)
    cells = summary["cells"]
    assert vtkhdf["cell_type"] == "tetrahedron" and vtkhdf["degree"] == 2
    assert vtkhdf["n_cells"] == xdmf["n_cells"] == cells["tetra10"] + 3 * cells["wedge18"]
    assert vtkhdf["volume"] == pytest.approx(xdmf["volume"], rel=1e-12)
    assert set(xdmf["areas"]) == {"1", "2", "3", "4"} and set(xdmf["region_volumes"]) == {"1", "2"}


def test_dolfinx_stokes_example_conserves_mass(carotid):
    folder, summary = carotid
    result = _dolfinx_json(ROOT / "examples" / "dolfinx_stokes.py", folder / "car.xdmf", "--flow", "6000", "--json",
                           "-o", folder / "velocity.pvd", cwd=folder)
    assert list(result)[:3] == ["pressure_drop", "outlet_flows", "cells"]
    assert set(result["outlet_flows"]) == {"outlet_1", "outlet_2"}
    assert result["cells"] == summary["cells"]["tetra10"] + 3 * summary["cells"]["wedge18"]
    assert sum(result["outlet_flows"].values()) == pytest.approx(result["inflow"], rel=1e-6)
    assert abs(result["mass_balance"]) < 1e-6 and abs(result["wall_flux"]) < 1e-6 * result["inflow"]
    assert result["inflow"] == pytest.approx(6000, rel=0.05)  # the parabola on the equivalent radius
    assert all(0 < s < 1 for s in result["split"].values())
    # 394.8 Pa on DOLFINx 0.11 and 0.5 alike (2026-12-24, 27 002 tet10); a band, not a pin: the mesher moves
    assert result["pressure_drop"] == pytest.approx(394.8, rel=0.05)
    assert (folder / "velocity.pvd").is_file()


def test_xdmf_and_native_h5_of_the_same_name_are_refused(tmp_path, data_dir, capsys):
    code = main(["mesh", str(data_dir / "ica_tube.stl"), "-o", str(tmp_path / "m.xdmf"), "-o", str(tmp_path / "m.h5")])
    assert code == 2 and "give one of them another name" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())
