"""Every writer checked by the format's own reader (Gmsh, VTK, h5py, meshio, DOLFINx), not ours."""

import json
import subprocess
import xml.etree.ElementTree as ET
from pathlib import Path

import gmsh
import h5py
import numpy as np
import pytest
import vtk
from vtk.util.numpy_support import vtk_to_numpy
from dolfinx_env import SKIP_REASON, dolfinx_python
from xdmf_grids import meshio_grids

import exporters
from vascfem.volume.blocks import corner_count, corner_mesh, merge_by_type
from exporters.gmsh.msh import GMSH_TYPES
from vascfem.base.gmsh_session import gmsh_model
from vascfem.base.node_order import PERMUTATIONS
from vascfem.highorder.prism_split import split_prisms
from exporters.vtu.vtu import VTK_TYPES, cell_types
from vascfem.errors import BadInputError, VerificationError
from vascfem.model import VolumeMesh
from verification.tube_mesh import quadratic_tube

R, L, H = 1.0, 2.0, 0.35
VOLUME, WALL, CAP = np.pi * R**2 * L, 2 * np.pi * R * L, np.pi * R**2


@pytest.fixture(scope="module")
def hybrid():
    """tet10 core + 2 wedge18 layers, curved wall."""
    return quadratic_tube(R, L, H, n_layers=2)


@pytest.fixture(scope="module")
def tets():
    return quadratic_tube(R, L, H, n_layers=0)


def _meshes(hybrid, tets):
    return {"hybrid": hybrid, "tets": tets, "hybrid_linear": corner_mesh(hybrid)}


def _rows(block):
    """Return the block's (tag, nodes) rows in sorted order, to compare blocks written in any order."""
    rows = np.hstack([block.tags[:, None], block.data])
    return rows[np.lexsort(rows.T[::-1])]


def _counts(mesh):
    return {b.type: len(b.data) for b in merge_by_type(mesh.cells + mesh.facets)}


# --- the node-order table, row by row, against each format's own reference nodes -------------

GMSH_CELL = {"triangle6": 9, "quad9": 10, "tetra10": 11, "wedge18": 13, "wedge": 6, "tetra": 4}
VTK_CELL = {"triangle6": vtk.vtkQuadraticTriangle, "quad9": vtk.vtkBiQuadraticQuad, "tetra10": vtk.vtkQuadraticTetra,
            "wedge18": vtk.vtkBiQuadraticQuadraticWedge, "wedge": vtk.vtkWedge, "tetra": vtk.vtkTetra}


def _gmsh_reference_nodes(cell_type):
    with gmsh_model("ref"):
        props = gmsh.model.mesh.getElementProperties(GMSH_CELL[cell_type])
    dim, n = props[1], props[3]
    return np.asarray(props[4]).reshape(n, dim)


def _same_up_to_affine(ours, theirs, n_corners):
    """Fit theirs = A ours + b on the corners; return (max node mismatch, det A)."""
    X = np.hstack([ours[:n_corners], np.ones((n_corners, 1))])
    coef, *_ = np.linalg.lstsq(X, theirs[:n_corners], rcond=None)
    mapped = np.hstack([ours, np.ones((len(ours), 1))]) @ coef
    return np.abs(mapped - theirs).max(), np.linalg.det(coef[:-1, : ours.shape[1]])


@pytest.mark.parametrize("cell_type", sorted(VTK_CELL))
def test_vtk_row_matches_vtk_parametric_nodes_and_keeps_orientation(cell_type):
    cell = VTK_CELL[cell_type]()
    n = cell.GetNumberOfPoints()
    pc = np.array(cell.GetParametricCoords()[: 3 * n]).reshape(n, 3)
    ours = _gmsh_reference_nodes(cell_type)
    theirs = pc[:, : ours.shape[1]]
    mismatch, det = _same_up_to_affine(ours[PERMUTATIONS["vtk"][cell_type]], theirs, corner_count(cell_type))
    assert mismatch < 1e-12
    assert det > 0  # no mirror: VTK's reference wedge has Gmsh's handedness


def test_vtk_wedge_faces_point_out_in_gmsh_handedness():
    """VTK's own face table: face 0 of a wedge is (0, 2, 1), i.e. (0, 1, 2) points into the cell."""
    wedge = vtk.vtkWedge()
    for i, p in enumerate([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [0, 1, 1]]):
        wedge.GetPoints().SetPoint(i, p)
        wedge.GetPointIds().SetId(i, i)
    face = wedge.GetFace(0)
    assert [face.GetPointId(k) for k in range(3)] == [0, 2, 1]


def test_skfem_row_matches_skfem_reference_dofs():
    from skfem import ElementTetP2
    theirs = ElementTetP2().doflocs
    mismatch, det = _same_up_to_affine(_gmsh_reference_nodes("tetra10")[PERMUTATIONS["skfem"]["tetra10"]], theirs, 4)
    assert mismatch < 1e-12 and det > 0


# --- Gmsh ------------------------------------------------------------------------------------

def _gmsh_volume_and_quality(path):
    """Return (volume by Gauss quadrature of det J, min over elements of minDetJac, counts, names)."""
    with gmsh_model("check"):
        gmsh.merge(str(path))
        volume, min_det, counts = 0.0, np.inf, {}
        for t in gmsh.model.mesh.getElementTypes():
            tags, _ = gmsh.model.mesh.getElementsByType(t)
            counts[gmsh.model.mesh.getElementProperties(t)[0]] = len(tags)
            if gmsh.model.mesh.getElementProperties(t)[1] == 3:
                min_det = min(min_det, gmsh.model.mesh.getElementQualities(tags, "minDetJac").min())
                local, weights = gmsh.model.mesh.getIntegrationPoints(t, "Gauss10")
                _, det, _ = gmsh.model.mesh.getJacobians(t, local)
                volume += float((det.reshape(-1, len(weights)) @ weights).sum())
        names = {(d, t): gmsh.model.getPhysicalName(d, t) for d, t in gmsh.model.getPhysicalGroups()}
    return volume, min_det, counts, names


@pytest.mark.parametrize("binary", [False, True])
@pytest.mark.parametrize("which", ["hybrid", "tets", "hybrid_linear"])
def test_gmsh_reads_our_msh(tmp_path, hybrid, tets, which, binary):
    mesh = _meshes(hybrid, tets)[which]
    path = tmp_path / "out.msh"
    exporters.write(path, mesh, binary=binary)
    assert path.read_bytes()[:11] == b"$MeshFormat"
    volume, min_det, counts, names = _gmsh_volume_and_quality(path)
    ours = _counts(mesh)
    assert sum(counts.values()) == sum(ours.values())
    assert min_det > 0
    assert volume == pytest.approx(VOLUME, rel=2e-4 if mesh.order == 2 else 5e-2)
    assert names[(2, 1)] == "wall" and names[(2, 2)] == "inlet" and names[(2, 3)] == "outlet_1"
    assert names[(3, 1)] == "core"
    if "hybrid" in which:
        assert names[(3, 2)] == "boundary_layer"


def _gmsh_api_msh(path, mesh, binary, version=4.1):
    """Write `mesh` as Gmsh's own writer does: the model built through the API (one discrete entity and
    physical group per id, all nodes on volume 1, elements tagged cells first), then gmsh.write."""
    regions, boundaries = exporters.gmsh.msh.cell_names(mesh), exporters.gmsh.msh.facet_names(mesh)
    with gmsh_model("reference"):
        for k in range(1, len(regions) + 1):
            gmsh.model.addDiscreteEntity(3, k)
        for k in range(1, len(boundaries) + 1):
            gmsh.model.addDiscreteEntity(2, k)
        gmsh.model.mesh.addNodes(3, 1, np.arange(1, len(mesh.points) + 1), mesh.points.ravel())
        tag = 1
        for dim, ids, blocks in ((3, regions, mesh.cells), (2, boundaries, mesh.facets)):
            for b in blocks:
                for entity, physical in enumerate(ids, 1):
                    rows = b.data[b.tags == physical]
                    if len(rows):
                        gmsh.model.mesh.addElementsByType(entity, GMSH_TYPES[b.type], np.arange(tag, tag + len(rows)),
                                                          (rows + 1).ravel())
                        tag += len(rows)
            for entity, (physical, name) in enumerate(ids.items(), 1):
                gmsh.model.addPhysicalGroup(dim, [entity], physical, name)
        for name, value in {"Mesh.MshFileVersion": version, "Mesh.Binary": int(binary), "Mesh.SaveAll": 0}.items():
            gmsh.option.setNumber(name, value)
        gmsh.write(str(path))


def _entity_boxes(data: bytes, binary: bool):
    """Return (the file without its $Entities section, the (entities, 6) bounding boxes in it)."""
    start = data.index(b"$Entities\n") + len(b"$Entities\n")
    end = data.index(b"$EndEntities\n")
    section, rest = data[start:end], data[:start] + data[end:]
    if not binary:
        lines = section.decode().splitlines()[1:]
        return rest, np.array([[float(x) for x in line.split()[1:7]] for line in lines])
    counts = np.frombuffer(section[:32], np.uint64)
    record = 4 + 48 + 8 + 4 + 8  # tag, box, one physical tag, no bounding entity
    assert counts[:2].sum() == 0 and len(section) == 32 + record * int(counts.sum()) + 1
    boxes = [np.frombuffer(section[32 + k * record + 4: 32 + k * record + 52], np.float64) for k in range(int(counts.sum()))]
    return rest, np.array(boxes)


@pytest.mark.parametrize("binary", [False, True])
@pytest.mark.parametrize("which", ["hybrid", "tets", "hybrid_linear"])
def test_msh_is_the_file_gmsh_writes(tmp_path, hybrid, tets, which, binary):
    """Byte for byte Gmsh's own file of the same model, but for the last bits of the entities' bounding
    boxes (Gmsh's differ from the nodes' exact min and max by a few ulp)."""
    assert_msh_is_gmsh_own_file(tmp_path, _meshes(hybrid, tets)[which], binary)


def assert_msh_is_gmsh_own_file(folder, mesh, binary):
    """Our MSH 4.1 of `mesh` is byte for byte Gmsh's own file of it, its entities' bounding boxes within ulps."""
    exporters.write(folder / "ours.msh", mesh, binary=binary)
    _gmsh_api_msh(folder / "gmsh.msh", mesh, binary)
    ours, ours_boxes = _entity_boxes((folder / "ours.msh").read_bytes(), binary)
    theirs, their_boxes = _entity_boxes((folder / "gmsh.msh").read_bytes(), binary)
    assert ours == theirs
    np.testing.assert_allclose(ours_boxes, their_boxes, rtol=1e-14, atol=1e-15)


@pytest.mark.parametrize("which", ["hybrid", "tets", "hybrid_linear"])
def test_msh22_is_the_file_gmsh_writes_and_meshio_reads(tmp_path, hybrid, tets, which):
    """MSH 2.2 ASCII (for OpenFOAM's gmshToFoam, FreeFEM): byte for byte Gmsh's own 2.2 file of the same
    model; meshio's MSH 2.2 reader gets the nodes, the cells and the physical ids, ours the names."""
    import meshio
    mesh = _meshes(hybrid, tets)[which]
    exporters.write(tmp_path / "ours.msh", mesh, version="2.2")
    _gmsh_api_msh(tmp_path / "gmsh.msh", mesh, False, version=2.2)
    assert (tmp_path / "ours.msh").read_bytes() == (tmp_path / "gmsh.msh").read_bytes()
    theirs = meshio.read(tmp_path / "ours.msh")
    np.testing.assert_allclose(theirs.points, mesh.points, rtol=0, atol=1e-15)  # Gmsh's %.16g: 1 ulp
    counts = {}
    for block in theirs.cells:
        counts[block.type] = counts.get(block.type, 0) + len(block.data)
    assert counts == _counts(mesh)
    ids = set(np.concatenate(theirs.cell_data["gmsh:physical"]).tolist())
    assert ids == {int(t) for b in mesh.cells + mesh.facets for t in np.unique(b.tags)}
    assert exporters.read(tmp_path / "ours.msh").facet_names == {1: "wall", 2: "inlet", 3: "outlet_1"}


def test_msh_version_and_binary_22_are_bad_input_and_nothing_written(tmp_path, tets):
    with pytest.raises(BadInputError, match="unknown MSH version '3'; choose one of 4.1, 2.2"):
        exporters.write(tmp_path / "out.msh", tets, version="3")
    with pytest.raises(BadInputError, match="MSH 2.2 is written as ASCII only"):
        exporters.write(tmp_path / "out.msh", tets, version="2.2", binary=True)
    assert not list(tmp_path.iterdir())
    from vascfem import MeshOptions
    from vascfem.app.mesh_command import writer_options
    assert writer_options(Path("m.msh"), MeshOptions(msh_version="2.2"), tets) == {"binary": False, "version": "2.2"}
    assert writer_options(Path("m.msh"), MeshOptions(), tets) == {"binary": True, "version": "4.1"}


@pytest.mark.parametrize("binary", [False, True])
def test_gmsh_and_meshio_read_back_the_nodes_cells_and_groups_written(tmp_path, hybrid, binary):
    import meshio

    path = tmp_path / "out.msh"
    exporters.write(path, hybrid, binary=binary)
    by_type = {b.type: b for b in merge_by_type(hybrid.cells + hybrid.facets)}
    rtol = 0 if binary else 1e-15  # ASCII: Gmsh's %.16g, one digit short of a round trip
    with gmsh_model("check"):
        gmsh.merge(str(path))
        tags, coords, _ = gmsh.model.mesh.getNodes()
        np.testing.assert_array_equal(tags, np.arange(1, len(hybrid.points) + 1))
        np.testing.assert_allclose(coords.reshape(-1, 3), hybrid.points, rtol=rtol, atol=0)
        for dim, physical in gmsh.model.getPhysicalGroups():
            (entity,) = gmsh.model.getEntitiesForPhysicalGroup(dim, physical)
            types, _, nodes = gmsh.model.mesh.getElements(dim, entity)
            for t, n in zip(types, nodes):
                block = by_type[exporters.gmsh.msh.MESHIO_TYPES[t]]
                rows = block.data[block.tags == physical] + 1
                np.testing.assert_array_equal(np.asarray(n).reshape(rows.shape), rows)
    back = meshio.read(path)
    np.testing.assert_allclose(back.points, hybrid.points, rtol=rtol, atol=0)
    for cells, physical in zip(back.cells, back.cell_data["gmsh:physical"]):
        block = by_type[cells.type]
        rows = block.data[block.tags == physical[0]]
        assert (physical == physical[0]).all() and len(cells.data) == len(rows)
        np.testing.assert_array_equal(np.sort(cells.data, axis=1), np.sort(rows, axis=1))  # meshio reorders tet10
    assert {n: int(t) for n, (t, _) in back.field_data.items()} == {
        "wall": 1, "inlet": 2, "outlet_1": 3, "core": 1, "boundary_layer": 2}


def test_msh_read_back_is_the_mesh_written(tmp_path, hybrid):
    path = tmp_path / "out.msh"
    exporters.write(path, hybrid)
    back = exporters.read(path)
    assert back.n_vertices == hybrid.n_vertices and back.order == 2
    np.testing.assert_allclose(back.points, hybrid.points, atol=1e-15)
    for a, b in zip(merge_by_type(back.cells + back.facets), merge_by_type(hybrid.cells + hybrid.facets)):
        assert a.type == b.type
        np.testing.assert_array_equal(_rows(a), _rows(b))
    assert back.facet_names == {1: "wall", 2: "inlet", 3: "outlet_1"}
    assert back.cell_names == {1: "core", 2: "boundary_layer"}


def test_read_any_gmsh_mesh_puts_corner_vertices_first(tmp_path):
    with gmsh_model("gen"):
        gmsh.model.occ.addBox(0, 0, 0, 1, 2, 3)
        gmsh.model.occ.synchronize()
        gmsh.model.addPhysicalGroup(3, [1], 7, "block")
        gmsh.option.setNumber("Mesh.MeshSizeMax", 0.8)
        gmsh.model.mesh.generate(3)
        gmsh.model.mesh.setOrder(2)
        gmsh.write(str(tmp_path / "box.msh"))
    mesh = exporters.read(tmp_path / "box.msh")
    tet = mesh.block("tetra10").data
    assert mesh.order == 2 and tet[:, :4].max() == mesh.n_vertices - 1 and tet[:, 4:].min() == mesh.n_vertices
    assert mesh.cell_names == {7: "block"} and set(mesh.block("tetra10").tags) == {7}


# --- VTU ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("which", ["hybrid", "tets", "hybrid_linear"])
def test_vtk_reads_our_vtu(tmp_path, hybrid, tets, which):
    mesh = _meshes(hybrid, tets)[which]
    path = tmp_path / "out.vtu"
    exporters.write(path, mesh)
    reader = vtk.vtkXMLUnstructuredGridReader()
    reader.SetFileName(str(path))
    reader.Update()
    grid = reader.GetOutput()
    types = cell_types(grid)
    expected = {VTK_TYPES[k]: v for k, v in _counts(mesh).items()}
    assert dict(zip(*np.unique(types, return_counts=True))) == expected
    sizes = vtk.vtkCellSizeFilter()
    sizes.SetInputData(grid)
    sizes.Update()
    volume = vtk_to_numpy(sizes.GetOutput().GetCellData().GetArray("Volume"))
    solid = np.isin(types, [10, 13, 24, 32])
    assert volume[solid].min() > 0  # wedge sign included: VTK's own convention
    assert volume[solid].sum() == pytest.approx(VOLUME, rel=1e-2 if mesh.order == 2 else 5e-2)
    if mesh.order == 1:
        quality = vtk.vtkMeshQuality()
        quality.SetInputData(grid)
        quality.SetTetQualityMeasureToVolume()
        quality.SetWedgeQualityMeasureToVolume()
        quality.Update()
        assert vtk_to_numpy(quality.GetOutput().GetCellData().GetArray("Quality"))[solid].min() > 0
    ids = vtk_to_numpy(grid.GetCellData().GetArray("CellEntityIds"))
    regions = vtk_to_numpy(grid.GetCellData().GetArray("RegionIds"))
    facet_tags = np.concatenate([b.tags for b in mesh.facets])
    np.testing.assert_array_equal(ids[~solid], facet_tags)
    assert (ids[solid] == 0).all() and set(regions[solid]) == set(np.concatenate([b.tags for b in mesh.cells]))
    names = grid.GetFieldData().GetArray("FacetNames")  # UTF-8 JSON in a UInt8 array (meshio reads no strings)
    assert json.loads(vtk_to_numpy(names).tobytes()) == {"1": "wall", "2": "inlet", "3": "outlet_1"}
    back = exporters.read(path)
    np.testing.assert_allclose(back.points, mesh.points)
    for a, b in zip(merge_by_type(back.cells + back.facets), merge_by_type(mesh.cells + mesh.facets)):
        np.testing.assert_array_equal(_rows(a), _rows(b))


# --- native HDF5 -------------------------------------------------------------------------------

def test_h5py_reads_the_documented_layout(tmp_path, hybrid):
    path = tmp_path / "out.h5"
    log = [{"name": "volume", "params": {"n_layers": 2}, "seconds": 0.5, "counts": {"cells": 3}}]
    exporters.write(path, hybrid, log=log, units="mm")
    with h5py.File(path, "r") as h5:
        assert h5.attrs["format"] == "vascfem-mesh" and h5.attrs["format_version"] == 1
        assert h5.attrs["order"] == 2 and h5.attrs["units"] == "mm"
        assert json.loads(h5.attrs["stage_log"]) == log
        assert "gmsh" in json.loads(h5.attrs["versions"])
        n_vertices = int(h5.attrs["n_vertices"])
        assert n_vertices == hybrid.n_vertices == h5["p1"].attrs["n_vertices"]
        np.testing.assert_array_equal(h5["points"][()], hybrid.points)
        for b in merge_by_type(hybrid.cells):
            group = h5["cells"][b.type]
            assert group.attrs["cell_type"] == b.type and group.attrs["gmsh_type"] == GMSH_TYPES[b.type]
            assert group.attrs["vtk_type"] == VTK_TYPES[b.type] and "Gmsh" in group.attrs["node_order"]
            np.testing.assert_array_equal(group["connectivity"][()], b.data)
            np.testing.assert_array_equal(group["region_ids"][()], b.tags)
            p1 = h5["p1"][{"tetra10": "tetra", "wedge18": "wedge"}[b.type]]["connectivity"][()]
            np.testing.assert_array_equal(p1, b.data[:, :p1.shape[1]])
            assert p1.max() < n_vertices
        assert set(h5["facets"]) == {"triangle6", "quad9"}
        assert json.loads(h5["facets"].attrs["names"]) == {"1": "wall", "2": "inlet", "3": "outlet_1"}
        assert json.loads(h5["cells"].attrs["names"]) == {"1": "core", "2": "boundary_layer"}
        assert set(np.unique(h5["facets"]["quad9"]["boundary_ids"][()])) == {2, 3}
    back = exporters.read(path)
    assert back.n_vertices == hybrid.n_vertices and _counts(back) == _counts(hybrid)


# --- XDMF --------------------------------------------------------------------------------------

def _xdmf_info(path):
    return {i.get("Name"): i.get("Value") for i in ET.parse(path).getroot().find("Domain").findall("Information")}


def test_meshio_reads_fenics_profile_tet10_in_vtk_order(tmp_path, tets):
    path = tmp_path / "out.xdmf"
    exporters.write(path, tets)
    assert (tmp_path / "out.h5").is_file()
    grids = meshio_grids(path, tmp_path)
    cells = grids["mesh"].cells_dict
    assert list(cells) == ["tetra10"] and len(cells["tetra10"]) == len(tets.block("tetra10").data)
    np.testing.assert_array_equal(grids["mesh"].cell_data["cell_tags"][0], 1)
    p, t = grids["mesh"].points, cells["tetra10"]
    edges_vtk = [(0, 1), (1, 2), (0, 2), (0, 3), (1, 3), (2, 3)]
    offset = max(np.abs(p[t[:, 4 + k]] - 0.5 * (p[t[:, a]] + p[t[:, b]])).max() for k, (a, b) in enumerate(edges_vtk))
    assert offset < 0.25 * H**2 / R  # each edge node sits on its VTK edge, off by the wall sagitta ~h²/8R
    facets = grids["facet_tags"]
    assert list(facets.cells_dict) == ["triangle6"]
    np.testing.assert_array_equal(facets.cell_data["facet_tags"][0], merge_by_type(tets.facets)[0].tags)
    info = _xdmf_info(path)
    assert json.loads(info["facet_names"]) == {"1": "wall", "2": "inlet", "3": "outlet_1"}
    assert json.loads(info["profile"]) == "fenics"


@pytest.mark.parametrize("profile", ["hybrid", "fenics"])
def test_xdmf_read_back_is_the_mesh_written(tmp_path, hybrid, tets, profile):
    mesh = hybrid if profile == "hybrid" else tets
    exporters.write(tmp_path / "out.xdmf", mesh, profile=profile)
    back = exporters.read(tmp_path / "out.xdmf")
    assert back.n_vertices == mesh.n_vertices and back.facet_names == {1: "wall", 2: "inlet", 3: "outlet_1"}
    np.testing.assert_array_equal(back.points, mesh.points)
    ours = {b.type: b for b in merge_by_type(mesh.cells + mesh.facets)}
    for b in merge_by_type(back.cells + back.facets):
        np.testing.assert_array_equal(_rows(b), _rows(ours[b.type]))
    assert set(ours) == {b.type for b in back.cells + back.facets}


def test_fenics_profile_splits_prisms_only_when_asked(tmp_path, hybrid):
    with pytest.raises(BadInputError, match="split_prisms=True"):
        exporters.write(tmp_path / "out.xdmf", hybrid)
    assert not list(tmp_path.iterdir())
    exporters.write(tmp_path / "out.xdmf", hybrid, split_prisms=True)
    grids = meshio_grids(tmp_path / "out.xdmf", tmp_path)
    n_tets = len(hybrid.block("tetra10").data) + 3 * len(hybrid.block("wedge18").data)
    assert len(grids["mesh"].cells_dict["tetra10"]) == n_tets
    assert set(grids["mesh"].cell_data["cell_tags"][0]) == {1, 2}


@pytest.mark.parametrize("which", ["hybrid", "hybrid_linear"])
def test_vtk_reads_hybrid_profile_mixed_cells(tmp_path, hybrid, tets, which):
    mesh = _meshes(hybrid, tets)[which]
    path = tmp_path / "out.xdmf"
    exporters.write(path, mesh, profile="hybrid")
    reader = vtk.vtkXdmfReader()
    reader.SetFileName(str(path))
    reader.Update()
    blocks = reader.GetOutputDataObject(0)
    grids = {blocks.GetMetaData(i).Get(vtk.vtkCompositeDataSet.NAME()): blocks.GetBlock(i)
             for i in range(blocks.GetNumberOfBlocks())}
    counts = {VTK_TYPES[k]: v for k, v in _counts(mesh).items()}
    solid = {k: v for k, v in counts.items() if k in (10, 13, 24, 32)}
    for name, expected in (("mesh", solid), ("facet_tags", {k: v for k, v in counts.items() if k not in solid})):
        assert dict(zip(*np.unique(cell_types(grids[name]), return_counts=True))) == expected
    sizes = vtk.vtkCellSizeFilter()
    sizes.SetInputData(grids["mesh"])
    sizes.Update()
    assert vtk_to_numpy(sizes.GetOutput().GetCellData().GetArray("Volume")).min() > 0
    assert set(vtk_to_numpy(grids["mesh"].GetCellData().GetArray("cell_tags"))) == {1, 2}
    assert set(vtk_to_numpy(grids["facet_tags"].GetCellData().GetArray("facet_tags"))) == {1, 2, 3}


def test_quadratic_split_takes_the_linear_split_of_vascfem_prism_split(hybrid):
    from vascfem.volume.prism_split import split_quads, split_wedges
    from vascfem.highorder.prism_split import split_quad_block, split_wedge_block
    wedges, quads = hybrid.block("wedge18"), hybrid.block("quad9")
    np.testing.assert_array_equal(split_wedge_block(wedges).data[:, :4], split_wedges(wedges.data[:, :6]))
    np.testing.assert_array_equal(split_quad_block(quads).data[:, :3], split_quads(quads.data[:, :4]))


def test_prism_split_is_conforming_valid_and_keeps_the_domain(tmp_path, hybrid):
    split = split_prisms(hybrid)
    tet = split.block("tetra10").data
    faces = np.sort(tet[:, [[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]]].reshape(-1, 3), axis=1)
    _, count = np.unique(faces, axis=0, return_counts=True)
    boundary = np.sort(split.block("triangle6").data[:, :3], axis=1)
    assert count.max() == 2 and (count == 1).sum() == len(boundary)
    for name, mesh in (("hybrid", hybrid), ("split", split)):
        exporters.write(tmp_path / f"{name}.msh", mesh)
    v_hybrid, det_hybrid, *_ = _gmsh_volume_and_quality(tmp_path / "hybrid.msh")
    v_split, det_split, *_ = _gmsh_volume_and_quality(tmp_path / "split.msh")
    assert det_split > 0 and det_hybrid > 0
    assert v_split == pytest.approx(v_hybrid, rel=1e-10)  # same boundary => same volume (Gmsh's Gauss10 to 1e-11)


def test_dolfinx_reads_fenics_xdmf_and_facet_tags(tmp_path, hybrid):
    python = dolfinx_python()  # the current DOLFINx where there is one (dolfinx_env), else Debian's 0.5
    if python is None:
        pytest.skip(SKIP_REASON)
    path = tmp_path / "out.xdmf"
    exporters.write(path, hybrid, split_prisms=True)
    script = Path(__file__).with_name("dolfinx_read.py")
    out = subprocess.run([python, str(script), str(path)], capture_output=True, text=True, timeout=600,
                         cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-2000:]
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result["degree"] == 2 and result["n_cells"] == len(split_prisms(hybrid).block("tetra10").data)
    assert result["volume"] == pytest.approx(VOLUME, rel=1e-4)
    assert result["areas"]["1"] == pytest.approx(WALL, rel=1e-4)
    assert result["areas"]["2"] == pytest.approx(CAP, rel=1e-4) and result["areas"]["3"] == pytest.approx(CAP, rel=1e-4)
    assert result["region_volumes"]["1"] + result["region_volumes"]["2"] == pytest.approx(result["volume"], rel=1e-12)
    np.testing.assert_array_equal(result["basix_tet10_points"], _gmsh_reference_nodes("tetra10")[PERMUTATIONS["basix"]["tetra10"]])
    np.testing.assert_array_equal(result["basix_tri6_points"], _gmsh_reference_nodes("triangle6")[PERMUTATIONS["basix"]["triangle6"]])


def test_split_that_would_invert_a_tet_is_refused_and_nothing_written(tmp_path, hybrid):
    bent = VolumeMesh(hybrid.points.copy(), hybrid.cells, hybrid.facets, 2, hybrid.n_vertices)
    wedge = hybrid.block("wedge18").data[0]
    bent.points[wedge[15:]] = bent.points[wedge[:6]].mean(axis=0) + 3 * (bent.points[wedge[15:]] - bent.points[wedge[:6]].mean(axis=0))
    with pytest.raises(VerificationError, match="cannot be split"):
        exporters.write(tmp_path / "out.xdmf", bent, split_prisms=True)
    assert not list(tmp_path.iterdir())


# --- a real pipeline volume (vascfem.volume.build.build_volume, linear tet + wedge) ---------------------

def test_pipeline_volume_mesh_exports_valid_in_every_format(tmp_path):
    from vascfem.volume.build import build_volume
    from volume_fixtures import cylinder
    volume, _ = build_volume(cylinder(radius=1.0, length=2.0, size=0.4), boundary_layer=2)
    assert {b.type for b in volume.cells} == {"tetra", "wedge"}
    exporters.write(tmp_path / "v.msh", volume)
    v_msh, min_det, counts, names = _gmsh_volume_and_quality(tmp_path / "v.msh")
    assert min_det > 0 and counts["Prism 6"] == len(volume.block("wedge").data)
    assert names[(2, 1)] == "wall" and names[(2, 2)] == "inlet" and names[(2, 3)] == "outlet_1"
    exporters.write(tmp_path / "v.vtu", volume)
    reader = vtk.vtkXMLUnstructuredGridReader()
    reader.SetFileName(str(tmp_path / "v.vtu"))
    reader.Update()
    sizes = vtk.vtkCellSizeFilter()
    sizes.SetInputData(reader.GetOutput())
    sizes.Update()
    cell_volume = vtk_to_numpy(sizes.GetOutput().GetCellData().GetArray("Volume"))
    solid = np.isin(cell_types(reader.GetOutput()), [10, 13])
    assert cell_volume[solid].min() > 0 and cell_volume[solid].sum() == pytest.approx(v_msh, rel=1e-9)
    exporters.write(tmp_path / "v.xdmf", volume, split_prisms=True)
    grids = meshio_grids(tmp_path / "v.xdmf", tmp_path)
    tet = grids["mesh"].cells_dict["tetra"]
    p = grids["mesh"].points
    signed = np.einsum("ij,ij->i", np.cross(p[tet[:, 1]] - p[tet[:, 0]], p[tet[:, 2]] - p[tet[:, 0]]), p[tet[:, 3]] - p[tet[:, 0]]) / 6
    assert signed.min() > 0 and signed.sum() == pytest.approx(v_msh, rel=1e-9)
    assert list(grids["facet_tags"].cells_dict) == ["triangle"]


def test_pipeline_quadratic_mesh_exports_valid(tmp_path):
    quadratic = pytest.importorskip("vascfem.highorder.quadratic")
    from vascfem.volume.build import build_volume
    from volume_fixtures import cylinder
    surface = cylinder(radius=1.0, length=2.0, size=0.4)
    mesh, _ = quadratic.upgrade_to_quadratic(build_volume(surface, boundary_layer=2)[0], surface)
    exporters.write(tmp_path / "q.msh", mesh, binary=True)
    v_msh, min_det, counts, _ = _gmsh_volume_and_quality(tmp_path / "q.msh")
    assert min_det > 0 and counts["Prism 18"] == len(mesh.block("wedge18").data)
    exporters.write(tmp_path / "q.xdmf", mesh, split_prisms=True)
    exporters.write(tmp_path / "q.msh", exporters.read(tmp_path / "q.xdmf"))
    v_split, min_det_split, counts, _ = _gmsh_volume_and_quality(tmp_path / "q.msh")
    assert min_det_split > 0 and v_split == pytest.approx(v_msh, rel=1e-10) and "Prism 18" not in counts


# --- bad input: clear errors, nothing half-written --------------------------------------------

def test_unknown_suffix_and_unwritable_path_are_bad_input(tmp_path, tets):
    with pytest.raises(BadInputError, match=r"\.stl.*\.msh, \.xdmf, \.h5, \.vtu"):
        exporters.write(tmp_path / "out.stl", tets)
    (tmp_path / "file").write_text("x")
    for target in (tmp_path / "file" / "out.msh", tmp_path / "missing" / "out.xdmf"):
        with pytest.raises(BadInputError, match="does not exist"):
            exporters.write(target, tets)
    with pytest.raises(BadInputError, match="options are: binary"):
        exporters.write(tmp_path / "out.msh", tets, profile="hybrid")
    with pytest.raises(BadInputError, match="unknown mesh suffix"):
        exporters.read(tmp_path / "out.stl")
    with pytest.raises(BadInputError, match="no such file"):
        exporters.read(tmp_path / "out.xdmf")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]


@pytest.mark.parametrize("suffix", [".msh", ".vtu", ".h5", ".xdmf", ".vtkhdf"])
def test_failure_at_the_final_rename_leaves_nothing(tmp_path, hybrid, suffix, monkeypatch):
    def fail(*_):
        raise OSError("disk full")
    monkeypatch.setattr("vascfem.base.atomic.os.replace", fail)
    with pytest.raises(OSError):
        exporters.write(tmp_path / f"out{suffix}", hybrid, **({"profile": "hybrid"} if suffix == ".xdmf" else {}))
    assert not list(tmp_path.iterdir())


def test_failure_inside_the_xdmf_writer_removes_the_h5_too(tmp_path, tets, monkeypatch):
    def fail(*_):
        raise RuntimeError("broken")
    monkeypatch.setattr("exporters.xdmf.xdmf._grid", fail)
    with pytest.raises(RuntimeError):
        exporters.write(tmp_path / "out.xdmf", tets)
    assert not list(tmp_path.iterdir())


# --- VTKHDF and the boundary metadata beside a mesh -----------------------------------------

@pytest.mark.parametrize("which", ["hybrid", "tets", "hybrid_linear"])
def test_vtkhdf_read_back_by_vtk_is_the_mesh_written(tmp_path, hybrid, tets, which):
    mesh = _meshes(hybrid, tets)[which]
    exporters.write(tmp_path / "m.vtkhdf", mesh, profile="hybrid")  # the fenics profile: test_dolfinx
    back = exporters.read(tmp_path / "m.vtkhdf")  # through vtk.vtkHDFReader
    np.testing.assert_array_equal(back.points, mesh.points)
    assert back.n_vertices == mesh.n_vertices and back.facet_names == {1: "wall", 2: "inlet", 3: "outlet_1"}
    for ours, theirs in zip(merge_by_type(mesh.cells + mesh.facets), merge_by_type(back.cells + back.facets)):
        assert ours.type == theirs.type
        np.testing.assert_array_equal(_rows(ours), _rows(theirs))


def test_write_model_puts_the_boundary_json_beside_and_nothing_on_failure(tmp_path, hybrid, monkeypatch):
    from vascfem.boundaries import read_boundaries
    from vascfem.model import MeshModel, Surface

    empty = Surface(np.zeros((0, 3)), np.zeros((0, 3)))
    model = MeshModel(reference=empty, surface=empty, volume=hybrid)
    exporters.write_model(tmp_path / "tube.h5", model)
    meta = read_boundaries(tmp_path / "tube.boundaries.json")
    area = {b["name"]: b["area"] for b in meta["boundaries"]}
    assert area["wall"] == pytest.approx(WALL, rel=1e-4) and area["inlet"] == pytest.approx(CAP, rel=1e-4)
    inlet = next(b for b in meta["boundaries"] if b["role"] == "inlet")
    np.testing.assert_allclose(inlet["normal"], [0, 0, -1], atol=1e-12)
    np.testing.assert_allclose(inlet["centroid"], [0, 0, 0], atol=1e-12)
    assert inlet["radius"] == pytest.approx(R, rel=1e-4)
    def broken(path, mesh, *, binary=True):
        raise RuntimeError("disk full")

    monkeypatch.setitem(exporters.FORMATS, ".msh", exporters.Format(broken, None, "fails"))
    with pytest.raises(RuntimeError):
        exporters.write_model(tmp_path / "other.msh", model)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tube.boundaries.json", "tube.h5"]


def test_vectors_are_written_without_negative_zeros():
    from vascfem.boundaries import vec
    assert vec([-0.0, 1.0, -2.5]) == "(0, 1, -2.5)"
    assert vec(np.array([0.0, -0.0, 1e-5])) == "(0, 0, 1e-05)"
