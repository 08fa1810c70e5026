"""meshio reads what we write (issue 31): every .vtu and the split XDMF layout, checked against our own
reader; VTK and DOLFINx still read them; `vascfem convert` is the safe path for prisms that meshio is not."""

import json
import os
import subprocess
import xml.etree.ElementTree as ET
from pathlib import Path

import gmsh
import meshio
import numpy as np
import pytest
import vtk
from vtk.util.numpy_support import vtk_to_numpy

import exporters
from dolfinx_env import CANDIDATES, SKIP_REASON, _version
from exporters.vtu.vtu import cell_types
from exporters.xdmf import facets_path
from vascfem.app.cli import main
from vascfem.app.mesh_command import writer_options
from vascfem.boundaries import mesh_boundaries, sidecar_path, write_boundaries
from vascfem.errors import BadInputError
from vascfem.base.gmsh_session import gmsh_model
from vascfem.highorder.prism_split import split_prisms
from vascfem.base.node_order import to_format
from vascfem.pipeline import MeshOptions
from vascfem.volume.blocks import corner_mesh
from verification.tube_mesh import quadratic_tube

R, L, H = 1.0, 2.0, 0.35
VOLUME, WALL, CAP = np.pi * R**2 * L, 2 * np.pi * R * L, np.pi * R**2
VOLUME_TYPES = ("tetra", "wedge", "tetra10", "wedge18")
MESHIO_WEDGE = [0, 2, 1, 3, 5, 4]
"""meshio's VTU reader mirrors a linear VTK wedge into its own (Gmsh-like) order; VTK 9.7 needs no mirror
(vascfem/base/node_order.py), so meshio's "wedge" rows are our VTK rows in this order."""


@pytest.fixture(scope="module")
def meshes():
    """The tube (tet10 core + 2 wedge18 layers, curved wall), its linear corners, and both tetrahedralised."""
    hybrid = quadratic_tube(R, L, H, n_layers=2)
    split = split_prisms(hybrid)
    return {"hybrid": hybrid, "hybrid_linear": corner_mesh(hybrid), "split": split, "split_linear": corner_mesh(split)}


def _by_type(blocks, types) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Return {type: (cells, tags)} of meshio-style (type, data, tags) triples, blocks of one type joined in order."""
    out = {}
    for kind, data, tags in blocks:
        if kind in types:
            cells, old = out.get(kind, (np.empty((0, data.shape[1]), int), np.empty(0, int)))
            out[kind] = (np.vstack([cells, data]), np.concatenate([old, tags]))
    return out


def _theirs(m: meshio.Mesh, tag_name: str) -> list:
    return [(b.type, b.data, np.asarray(t)) for b, t in zip(m.cells, m.cell_data[tag_name])]


def _ours(mesh, types) -> list:
    """Return our reader's blocks as (type, cells in VTK order (meshio's for linear wedges), tags)."""
    out = []
    for b in mesh.cells + mesh.facets:
        rows = to_format(b.data, b.type, "vtk")
        out.append((b.type, rows[:, MESHIO_WEDGE] if b.type == "wedge" else rows, b.tags))
    return [o for o in out if o[0] in types]


def _assert_same_cells(theirs_points, theirs, ours_points, ours):
    """Same types, counts, tags and node coordinates cell by cell (both in file order)."""
    assert {k: len(v[0]) for k, v in theirs.items()} == {k: len(v[0]) for k, v in ours.items()}
    for kind, (cells, tags) in theirs.items():
        np.testing.assert_array_equal(theirs_points[cells], ours_points[ours[kind][0]])
        np.testing.assert_array_equal(tags, ours[kind][1])


# --- VTU ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("binary", [True, False])
@pytest.mark.parametrize("which", ["hybrid", "hybrid_linear", "split", "split_linear"])
def test_meshio_reads_our_vtu_as_our_reader_does(tmp_path, meshes, which, binary):
    path = tmp_path / "out.vtu"
    exporters.write(path, meshes[which], log=[{"name": "capping", "note": "naïve ∅"}], binary=binary)
    m = meshio.read(path)
    ours = exporters.read(path)
    np.testing.assert_array_equal(m.points, ours.points)
    facet_types = {b.type for b in ours.facets}
    cells = _by_type(_theirs(m, "RegionIds"), VOLUME_TYPES)
    facets = _by_type(_theirs(m, "CellEntityIds"), facet_types)
    _assert_same_cells(m.points, cells, ours.points, _by_type(_ours(ours, VOLUME_TYPES), VOLUME_TYPES))
    _assert_same_cells(m.points, facets, ours.points, _by_type(_ours(ours, facet_types), facet_types))
    assert all((_by_type(_theirs(m, "CellEntityIds"), VOLUME_TYPES)[k][1] == 0).all() for k in cells)
    assert all((_by_type(_theirs(m, "RegionIds"), facet_types)[k][1] == 0).all() for k in facets)
    text = {k: json.loads(bytes(m.field_data[k])) for k in ("FacetNames", "RegionNames", "StageLog")}
    assert {int(k): v for k, v in text["FacetNames"].items()} == ours.facet_names == {1: "wall", 2: "inlet", 3: "outlet_1"}
    assert {int(k): v for k, v in text["RegionNames"].items()} == ours.cell_names
    assert text["StageLog"] == [{"name": "capping", "note": "naïve ∅"}]
    assert m.field_data["NumberOfVertices"][0] == ours.n_vertices and m.field_data["ElementOrder"][0] == ours.order


@pytest.mark.parametrize("which", ["hybrid", "hybrid_linear", "split"])
def test_vtk_still_reads_our_vtu_with_its_arrays(tmp_path, meshes, which):
    mesh = meshes[which]
    path = tmp_path / "out.vtu"
    exporters.write(path, mesh, log=[{"name": "capping"}])
    reader = vtk.vtkXMLUnstructuredGridReader()
    reader.SetFileName(str(path))
    reader.Update()
    grid = reader.GetOutput()
    types = cell_types(grid)
    assert grid.GetNumberOfCells() == sum(len(b.data) for b in mesh.cells + mesh.facets)
    solid = np.isin(types, [10, 13, 24, 32])
    sizes = vtk.vtkCellSizeFilter()
    sizes.SetInputData(grid)
    sizes.Update()
    assert vtk_to_numpy(sizes.GetOutput().GetCellData().GetArray("Volume"))[solid].min() > 0
    cd, fd = grid.GetCellData(), grid.GetFieldData()
    np.testing.assert_array_equal(vtk_to_numpy(cd.GetArray("CellEntityIds"))[~solid],
                                  np.concatenate([b.tags for b in mesh.facets]))
    np.testing.assert_array_equal(vtk_to_numpy(cd.GetArray("RegionIds"))[solid],
                                  np.concatenate([b.tags for b in mesh.cells]))
    names = fd.GetArray("FacetNames")
    assert isinstance(names, vtk.vtkUnsignedCharArray)
    assert json.loads(vtk_to_numpy(names).tobytes()) == {"1": "wall", "2": "inlet", "3": "outlet_1"}
    assert json.loads(vtk_to_numpy(fd.GetArray("RegionNames")).tobytes()) == {"1": "core", "2": "boundary_layer"}
    assert json.loads(vtk_to_numpy(fd.GetArray("StageLog")).tobytes()) == [{"name": "capping"}]
    assert vtk_to_numpy(fd.GetArray("NumberOfVertices"))[0] == mesh.n_vertices


def test_our_reader_still_reads_string_names_of_earlier_vtu(tmp_path, meshes):
    mesh = meshes["hybrid_linear"]
    reader_input = exporters.vtu.vtu.to_grid(mesh)
    fd = reader_input.GetFieldData()
    fd.RemoveArray("FacetNames")
    old = vtk.vtkStringArray()
    old.SetName("FacetNames")
    for entry in ("1=wall", "2=inlet", "3=outlet_1"):
        old.InsertNextValue(entry)
    fd.AddArray(old)
    writer = vtk.vtkXMLUnstructuredGridWriter()
    writer.SetFileName(str(tmp_path / "old.vtu"))
    writer.SetInputData(reader_input)
    writer.Write()
    assert exporters.read(tmp_path / "old.vtu").facet_names == {1: "wall", 2: "inlet", 3: "outlet_1"}


# --- XDMF: the split layout ---------------------------------------------------------------------

SPLIT_CASES = {"fenics": ("split", {}), "fenics_linear": ("split_linear", {}),
               "hybrid_linear": ("hybrid_linear", {"profile": "hybrid"})}


@pytest.mark.parametrize("case", SPLIT_CASES)
def test_meshio_reads_both_files_of_the_split_xdmf(tmp_path, meshes, case):
    which, options = SPLIT_CASES[case]
    path = tmp_path / "vessel.xdmf"
    exporters.write(path, meshes[which], layout="split", log=[{"name": "capping"}], **options)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["vessel.h5", "vessel.xdmf", "vessel_facets.h5",
                                                         "vessel_facets.xdmf"]
    for file in (path, facets_path(path)):
        assert [e.tag for e in ET.parse(file).getroot().find("Domain")] == ["Grid"]  # all meshio reads
    ours = exporters.read(path)
    body, facets = meshio.read(path), meshio.read(facets_path(path))
    np.testing.assert_array_equal(body.points, ours.points)
    np.testing.assert_array_equal(facets.points, ours.points)
    volume_types, facet_types = {b.type for b in ours.cells}, {b.type for b in ours.facets}
    vtk_rows = lambda blocks: [(b.type, to_format(b.data, b.type, "vtk"), b.tags) for b in blocks]  # noqa: E731
    _assert_same_cells(body.points, _by_type(_theirs(body, "cell_tags"), volume_types), ours.points,
                       _by_type(vtk_rows(ours.cells), volume_types))
    _assert_same_cells(facets.points, _by_type(_theirs(facets, "facet_tags"), facet_types), ours.points,
                       _by_type(vtk_rows(ours.facets), facet_types))
    assert {k: v.tolist() for k, v in facets.field_data.items()} == {"wall": [1, 2], "inlet": [2, 2], "outlet_1": [3, 2]}
    assert {k: v.tolist() for k, v in body.field_data.items()} == {"core": [1, 3], "boundary_layer": [2, 3]}


def test_split_layout_reads_back_as_the_one_file_layout(tmp_path, meshes):
    exporters.write(tmp_path / "one.xdmf", meshes["hybrid"], split_prisms=True, log=[{"name": "capping"}])
    exporters.write(tmp_path / "two.xdmf", meshes["hybrid"], split_prisms=True, layout="split", log=[{"name": "capping"}])
    one, two = exporters.read(tmp_path / "one.xdmf"), exporters.read(tmp_path / "two.xdmf")
    np.testing.assert_array_equal(one.points, two.points)
    assert (one.order, one.n_vertices, one.facet_names, one.cell_names) == (two.order, two.n_vertices,
                                                                            two.facet_names, two.cell_names)
    for a, b in zip(one.cells + one.facets, two.cells + two.facets):
        assert a.type == b.type
        np.testing.assert_array_equal(a.data, b.data)
        np.testing.assert_array_equal(a.tags, b.tags)
    import h5py

    with h5py.File(tmp_path / "two.h5") as h5:
        assert json.loads(h5.attrs["stage_log"]) == [{"name": "capping"}]
        assert json.loads(h5.attrs["boundaries"]) == json.loads(json.dumps(mesh_boundaries(meshes["hybrid"])))
    with pytest.raises(BadInputError, match="read .*two.xdmf instead"):
        exporters.read(tmp_path / "two_facets.xdmf")


def test_split_layout_failures_leave_neither_file(tmp_path, meshes, monkeypatch):
    replace = os.replace

    def fail_on_the_mesh(src, dst):
        if Path(dst).name == "vessel.h5":  # the mesh pair's first rename, after the facet pair is in place
            raise OSError("disk full")
        replace(src, dst)
    monkeypatch.setattr("vascfem.base.atomic.os.replace", fail_on_the_mesh)
    with pytest.raises(OSError):
        exporters.write(tmp_path / "vessel.xdmf", meshes["split"], layout="split")
    assert not list(tmp_path.iterdir())
    monkeypatch.setattr("vascfem.base.atomic.os.replace", replace)
    with pytest.raises(BadInputError, match="layout"):
        exporters.write(tmp_path / "vessel.xdmf", meshes["split"], layout="two")
    assert not list(tmp_path.iterdir())


def test_xdmf_layout_is_an_output_option_threaded_to_the_writer(meshes):
    options = MeshOptions.from_dict({"xdmf_layout": "split"})
    assert writer_options(Path("v.xdmf"), options, meshes["hybrid"])["layout"] == "split"
    assert writer_options(Path("v.xdmf"), MeshOptions.from_dict({}), meshes["hybrid"])["layout"] == "one"
    with pytest.raises(BadInputError, match="xdmf_layout"):
        MeshOptions.from_dict({"xdmf_layout": "two"})


# --- DOLFINx reads the split files (Debian's 0.5, the 0.11 wheel: whichever are here) -------------

def _dolfinx_pythons() -> dict[tuple[int, ...], str]:
    """Return {DOLFINx version: interpreter} of each `dolfinx_env` candidate that imports DOLFINx (the
    first per version): both versions are tested where both are installed."""
    found = {}
    for python in filter(None, CANDIDATES):
        if _version(python) is not None:
            found.setdefault(_version(python), python)
    return found


@pytest.fixture(scope="module")
def dolfinx_pythons():
    found = _dolfinx_pythons()
    if not found:
        pytest.skip(SKIP_REASON)
    return found


def test_dolfinx_reads_the_split_xdmf_as_the_one_file(tmp_path, meshes, dolfinx_pythons):
    exporters.write(tmp_path / "one.xdmf", meshes["hybrid"], split_prisms=True)
    exporters.write(tmp_path / "two.xdmf", meshes["hybrid"], split_prisms=True, layout="split")
    script = Path(__file__).with_name("dolfinx_read.py")
    for version, python in dolfinx_pythons.items():
        results = []
        for files in (("one.xdmf", "one.xdmf"), ("two.xdmf", "two_facets.xdmf")):
            out = subprocess.run([python, str(script), *files], capture_output=True, text=True, timeout=600,
                                 cwd=tmp_path)
            assert out.returncode == 0, f"DOLFINx {version}: {out.stderr[-2000:]}"
            results.append(json.loads(out.stdout.strip().splitlines()[-1]))
        one, two = results
        assert one == two, f"DOLFINx {version}"
        assert two["degree"] == 2 and two["n_cells"] == len(meshes["split"].block("tetra10").data)
        assert two["volume"] == pytest.approx(VOLUME, rel=1e-4)
        assert two["areas"]["1"] == pytest.approx(WALL, rel=1e-4)
        assert two["areas"]["2"] == pytest.approx(CAP, rel=1e-4) and two["areas"]["3"] == pytest.approx(CAP, rel=1e-4)


# --- the prism18 trap and `vascfem convert` ------------------------------------------------------

def _gmsh_jacobians(path) -> dict[str, np.ndarray]:
    """Return per Gmsh element type the det J at Gmsh's Gauss points (elements x points), elements
    sorted by their node coordinates, and min minDetJac."""
    with gmsh_model("convert"):
        gmsh.merge(str(path))
        out = {}
        for t in gmsh.model.mesh.getElementTypes():
            name, dim, _, n_nodes = gmsh.model.mesh.getElementProperties(t)[:4]
            if dim != 3:
                continue
            tags, nodes = gmsh.model.mesh.getElementsByType(t)
            local, weights = gmsh.model.mesh.getIntegrationPoints(t, "Gauss6")
            _, det, _ = gmsh.model.mesh.getJacobians(t, local)
            node_tags, coords, _ = gmsh.model.mesh.getNodes()
            xyz = np.empty((int(node_tags.max()) + 1, 3))
            xyz[node_tags.astype(int)] = coords.reshape(-1, 3)
            key = xyz[nodes.astype(int)].reshape(len(tags), -1)
            order = np.lexsort(key.T[::-1])
            out[name] = (det.reshape(len(tags), len(weights))[order],
                         gmsh.model.mesh.getElementQualities(tags, "minDetJac").min())
    return out


def _gmsh_min_det(path, element: str) -> np.ndarray:
    """Return Gmsh's minDetJac of every element of the named type ("Prism 18") in the file."""
    with gmsh_model("min-det"):
        gmsh.merge(str(path))
        for t in gmsh.model.mesh.getElementTypes():
            if gmsh.model.mesh.getElementProperties(t)[0] == element:
                return gmsh.model.mesh.getElementQualities(gmsh.model.mesh.getElementsByType(t)[0], "minDetJac")
    raise AssertionError(f"no {element} in {path}")


def test_convert_msh_vtu_msh_keeps_every_jacobian(tmp_path, meshes):
    exporters.write(tmp_path / "a.msh", meshes["hybrid"])
    assert main(["convert", str(tmp_path / "a.msh"), str(tmp_path / "b.vtu")]) == 0
    assert main(["convert", str(tmp_path / "b.vtu"), str(tmp_path / "c.msh"), "--ascii"]) == 0
    before, after = _gmsh_jacobians(tmp_path / "a.msh"), _gmsh_jacobians(tmp_path / "c.msh")
    assert set(before) == set(after) == {"Tetrahedron 10", "Prism 18"}
    for kind in before:
        np.testing.assert_array_equal(after[kind][0], before[kind][0])
        assert after[kind][1] == before[kind][1] > 0
    back = exporters.read(tmp_path / "c.msh")
    assert back.facet_names == meshes["hybrid"].facet_names


def test_meshio_scrambles_prism18_between_msh_and_vtu_which_convert_does_not(tmp_path, meshes):
    """The README's measured claim (meshio issue #1517): meshio passes Gmsh's prism18 order into VTK's and back."""
    exporters.write(tmp_path / "a.msh", meshes["hybrid"])
    meshio.write(tmp_path / "meshio.vtu", meshio.read(tmp_path / "a.msh"))
    assert main(["convert", str(tmp_path / "a.msh"), str(tmp_path / "ours.vtu")]) == 0
    volumes = {}
    for name in ("meshio", "ours"):
        reader = vtk.vtkXMLUnstructuredGridReader()
        reader.SetFileName(str(tmp_path / f"{name}.vtu"))
        reader.Update()
        sizes = vtk.vtkCellSizeFilter()
        sizes.SetInputData(reader.GetOutput())
        sizes.Update()
        wedges = cell_types(reader.GetOutput()) == 32
        volumes[name] = vtk_to_numpy(sizes.GetOutput().GetCellData().GetArray("Volume"))[wedges]
    assert volumes["ours"].min() > 0 and (volumes["meshio"] < 0).any()
    assert volumes["meshio"].sum() < 0.5 * volumes["ours"].sum()
    # and back, VTK's order into Gmsh's; MSH 2.2, as meshio's 4.1 writer wants gmsh:dim_tags for mixed cells
    back = meshio.read(tmp_path / "ours.vtu")
    meshio.write(tmp_path / "meshio.msh", meshio.Mesh(back.points, back.cells), file_format="gmsh22", binary=False)
    assert (_gmsh_min_det(tmp_path / "meshio.msh", "Prism 18") < 0).all()
    assert (_gmsh_min_det(tmp_path / "a.msh", "Prism 18") > 0).all()


def test_convert_carries_the_boundary_json_and_splits_prisms_for_fenics_xdmf(tmp_path, meshes, capsys):
    exporters.write(tmp_path / "a.msh", meshes["hybrid"])
    metadata = {**mesh_boundaries(meshes["hybrid"]), "probes": {"per_line": 0, "points": [], "dropped": 0}}
    write_boundaries(sidecar_path(tmp_path / "a.msh"), metadata)
    assert main(["convert", str(tmp_path / "a.msh"), str(tmp_path / "b.xdmf"), "--xdmf-layout", "split", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["outputs"] == [str(tmp_path / "b.xdmf"), str(tmp_path / "b_facets.xdmf")]
    assert summary["writer_options"]["split_prisms"] is True
    assert json.loads(sidecar_path(tmp_path / "b.xdmf").read_text()) == json.loads(json.dumps(metadata))
    assert exporters.read(tmp_path / "b.xdmf").block("tetra10").data.shape == meshes["split"].block("tetra10").data.shape


BAD_CONVERSIONS = {
    "missing input": (["missing.msh", "b.vtu"], "no such file"),
    "unknown input suffix": (["a.stl", "b.vtu"], "unknown mesh suffix"),
    "garbage msh": (["garbage.msh", "b.vtu"], "cannot read"),
    "garbage h5": (["garbage.h5", "b.vtu"], "cannot read"),
    "garbage xdmf": (["garbage.xdmf", "b.vtu"], "cannot read"),
    "unknown output suffix": (["a.msh", "b.stl"], "cannot write meshes as '.stl'"),
    "missing folder": (["a.msh", "nowhere/b.vtu"], "does not exist"),
    "flag of another format": (["a.msh", "b.vtu", "--ascii"], "--ascii applies to .msh output, not .vtu"),
    "overwrites the heavy data": (["a.xdmf", "a.h5"], "would overwrite"),
}


@pytest.mark.parametrize("case", BAD_CONVERSIONS)
def test_convert_refuses_bad_input_with_exit_2_and_writes_nothing(tmp_path, meshes, case, capsys, monkeypatch):
    exporters.write(tmp_path / "a.msh", meshes["hybrid_linear"])
    exporters.write(tmp_path / "a.xdmf", meshes["hybrid_linear"], profile="hybrid")
    (tmp_path / "a.stl").write_text("solid\nendsolid\n")
    for name in ("garbage.msh", "garbage.h5", "garbage.xdmf"):
        (tmp_path / name).write_text("<not a mesh")
    before = sorted(tmp_path.iterdir())
    monkeypatch.chdir(tmp_path)
    argv, message = BAD_CONVERSIONS[case]
    assert main(["convert", *argv]) == 2
    assert message in capsys.readouterr().err
    assert sorted(tmp_path.iterdir()) == before


def test_convert_failing_inside_the_writer_leaves_nothing(tmp_path, meshes, monkeypatch):
    exporters.write(tmp_path / "a.msh", meshes["hybrid"])
    write_boundaries(sidecar_path(tmp_path / "a.msh"), mesh_boundaries(meshes["hybrid"]))
    before = sorted(tmp_path.iterdir())

    def fail(*_):
        raise RuntimeError("broken")
    monkeypatch.setattr("exporters.vtu.vtu.to_grid", fail)  # after the boundary JSON beside OUT is written
    assert main(["convert", str(tmp_path / "a.msh"), str(tmp_path / "b.vtu")]) == 1
    assert sorted(tmp_path.iterdir()) == before
