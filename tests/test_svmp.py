"""svMultiPhysics' mesh-complete folder, read back with VTK's XML readers (the ones svMultiPhysics uses)."""

import os

import numpy as np
import pytest
import vtk
from vtk.util.numpy_support import vtk_to_numpy

import exporters
from exporters.svmp import mesh_complete
from vascfem.app.cli import main
from vascfem.boundaries import mesh_boundaries
from vascfem.errors import BadInputError
from verification.tube_mesh import quadratic_tube

FACES = ("wall", "inlet", "outlet_1")

SVMP_FACE_ORDERING = {vtk.VTK_TETRA: [(0, 1, 2), (0, 1, 3), (1, 2, 3), (2, 0, 3)],
                      vtk.VTK_QUADRATIC_TETRA: [(0, 1, 2, 4, 5, 6), (0, 3, 1, 7, 8, 4), (1, 3, 2, 8, 9, 5),
                                                (2, 3, 0, 9, 7, 6)]}
"""svMultiPhysics' vtk_cell_ordering (vtk_xml_parser.cpp): the nodes of each face of a volume cell, from
which load_msh.cpp's createElementHashMap keys every face by its sorted global node ids."""


def _read(path):
    """Return a dataset read by VTK's XML reader for its suffix: (points, cells (n, k), types, point data, cell data)."""
    reader = vtk.vtkXMLUnstructuredGridReader() if path.suffix == ".vtu" else vtk.vtkXMLPolyDataReader()
    reader.SetFileName(str(path))
    reader.Update()
    data = reader.GetOutput()
    cells = data.GetCells() if path.suffix == ".vtu" else data.GetPolys()
    offsets, conn = vtk_to_numpy(cells.GetOffsetsArray()), vtk_to_numpy(cells.GetConnectivityArray())
    size = offsets[1] - offsets[0]
    assert np.all(np.diff(offsets) == size)
    types = np.array([data.GetCellType(i) for i in range(data.GetNumberOfCells())])

    def arrays(fd):
        return {fd.GetArrayName(i): fd.GetArray(i) for i in range(fd.GetNumberOfArrays())}
    return (vtk_to_numpy(data.GetPoints().GetData()), conn.reshape(-1, size), types,
            arrays(data.GetPointData()), arrays(data.GetCellData()))


def _check_folder(folder, face_ext, volume_type, face_type, n_nodes):
    """Assert the layout, the Int32 1-based ids, face points = volume points by GlobalNodeID, owners."""
    names = sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file())
    assert names == sorted([f"mesh-complete.exterior{face_ext}", "mesh-complete.mesh.vtu", f"walls_combined{face_ext}"]
                           + [f"mesh-surfaces/{f}{face_ext}" for f in FACES])
    points, cells, types, pd, cd = _read(folder / "mesh-complete.mesh.vtu")
    assert set(types) == {volume_type} and cells.shape[1] == n_nodes
    for arr in (pd["GlobalNodeID"], cd["GlobalElementID"], cd["ModelRegionID"]):
        assert arr.GetDataType() == vtk.VTK_INT  # Int32: svMultiPhysics' vtkIntArray::SafeDownCast
    assert np.array_equal(vtk_to_numpy(pd["GlobalNodeID"]), np.arange(1, len(points) + 1))
    assert np.array_equal(vtk_to_numpy(cd["GlobalElementID"]), np.arange(1, len(cells) + 1))
    a, b, c, d = (points[cells[:, k]] for k in range(4))
    assert np.einsum("ij,ij->i", np.cross(b - a, c - a), d - a).min() > 0  # positive tets, as svMultiPhysics checks
    # svMultiPhysics finds a face point's volume point by its coordinates printed to 16 digits (load_msh.cpp)
    keys = {",".join(f"{x:.16e}" for x in p): i + 1 for i, p in enumerate(points)}
    assert len(keys) == len(points)
    node_sets = np.sort(cells, axis=1)
    element_of_face = {tuple(sorted(cell[list(face)])): e for e, cell in enumerate(cells)
                       for face in SVMP_FACE_ORDERING[volume_type]}
    areas = {}
    for name in [f"mesh-complete.exterior{face_ext}", f"walls_combined{face_ext}"] + [f"mesh-surfaces/{f}{face_ext}" for f in FACES]:
        fp, fc, ft, fpd, fcd = _read(folder / name)
        assert set(ft) == {face_type}
        for arr in (fpd["GlobalNodeID"], fcd["GlobalElementID"], fcd["ModelFaceID"]):
            assert arr.GetDataType() == vtk.VTK_INT
        gid = vtk_to_numpy(fpd["GlobalNodeID"])
        assert gid.min() >= 1 and gid.max() <= len(points)
        assert np.array_equal(fp, points[gid - 1])  # the coordinates copied exactly
        assert [keys[",".join(f"{x:.16e}" for x in p)] for p in fp] == gid.tolist()
        owner = vtk_to_numpy(fcd["GlobalElementID"]) - 1
        face_nodes = gid[fc] - 1
        assert all(np.isin(f, node_sets[o]).all() for f, o in zip(face_nodes, owner))  # every node of the face in its cell
        # as load_msh.cpp finds a face's element: its nodes by coordinates, then the sorted ids in the face hash
        found = [element_of_face[tuple(sorted(keys[",".join(f"{x:.16e}" for x in fp[k])] - 1 for k in f))] for f in fc]
        assert found == owner.tolist()
        areas[name] = len(fc)
    assert areas[f"walls_combined{face_ext}"] == areas[f"mesh-surfaces/wall{face_ext}"]
    assert areas[f"mesh-complete.exterior{face_ext}"] == sum(areas[f"mesh-surfaces/{f}{face_ext}"] for f in FACES)


@pytest.fixture(scope="module")
def tube():
    return quadratic_tube(1.0, 1.0, 0.35, n_layers=1)


def test_quadratic_folder_tet10_and_tri6_vtu(tmp_path, tube):
    exporters.write(tmp_path / "mesh-complete", tube, boundaries=mesh_boundaries(tube))
    _check_folder(tmp_path / "mesh-complete", ".vtu", vtk.VTK_QUADRATIC_TETRA, vtk.VTK_QUADRATIC_TRIANGLE, 10)
    n_tets = len(tube.cells[0].data) + 3 * len(tube.cells[1].data)
    assert len(_read(tmp_path / "mesh-complete" / "mesh-complete.mesh.vtu")[1]) == n_tets  # every prism as 3 tets


def test_linear_folder_tet4_and_triangle_vtp(tmp_path, tube):
    exporters.write(tmp_path / "mesh-complete", tube.corner_mesh())
    _check_folder(tmp_path / "mesh-complete", ".vtp", vtk.VTK_TETRA, vtk.VTK_TRIANGLE, 4)


def test_an_earlier_folder_is_replaced_and_no_temporary_is_left(tmp_path, tube):
    exporters.write(tmp_path / "mesh-complete", tube.corner_mesh())
    exporters.write(tmp_path / "mesh-complete", tube)
    assert (tmp_path / "mesh-complete" / "mesh-surfaces" / "wall.vtu").is_file()
    assert not (tmp_path / "mesh-complete" / "mesh-surfaces" / "wall.vtp").exists()
    assert sorted(os.listdir(tmp_path)) == ["mesh-complete"]


def test_a_failed_write_leaves_nothing(tmp_path, tube, monkeypatch):
    written = []

    def fail_after_two(path, item):
        if len(written) == 2:
            raise OSError("disk full")
        written.append(path)
    monkeypatch.setattr(mesh_complete, "_write_file", fail_after_two)
    with pytest.raises(OSError):
        exporters.write(tmp_path / "mesh-complete", tube)
    assert os.listdir(tmp_path) == []


@pytest.mark.parametrize("case", ["missing parent", "option", "foreign folder", "wrong name"])
def test_bad_requests_are_refused_and_write_nothing(tmp_path, tube, case):
    target = {"missing parent": tmp_path / "nowhere" / "mesh-complete",
              "wrong name": tmp_path / "mesh_complete"}.get(case, tmp_path / "mesh-complete")
    if case == "foreign folder":
        target.mkdir()
        (target / "notes.txt").write_text("mine")
    options = {"binary": False} if case == "option" else {}
    call = mesh_complete.write if case == "wrong name" else exporters.write
    with pytest.raises(BadInputError) as error:
        call(target, tube, **options)
    message = str(error.value)
    assert {"missing parent": "does not exist", "option": "does not apply to mesh-complete output",
            "foreign folder": "not an svMultiPhysics mesh-complete folder", "wrong name": "must be named"}[case] in message
    if case == "foreign folder":
        assert os.listdir(target) == ["notes.txt"]
    else:
        assert os.listdir(tmp_path) == []


def test_cli_refuses_a_mesh_complete_in_a_missing_folder(tmp_path, capsys):
    code = main(["mesh", str(tmp_path / "any.stl"), "-o", str(tmp_path / "nowhere" / "mesh-complete")])
    err = capsys.readouterr().err
    assert code == 2 and "nowhere does not exist" in err and len(err.strip().splitlines()) == 1
    assert os.listdir(tmp_path) == []


def test_cli_refuses_a_format_flag_that_no_output_takes(tmp_path, capsys):
    (tmp_path / "out").mkdir()
    code = main(["mesh", str(tmp_path / "any.stl"), "-o", str(tmp_path / "out" / "mesh-complete"), "--ascii"])
    err = capsys.readouterr().err
    assert code == 2 and "--ascii applies to .msh output" in err and "mesh-complete takes no options" in err
    assert os.listdir(tmp_path / "out") == []
