"""VTU writer and reader through VTK's own classes (vtkXMLUnstructuredGridWriter/Reader).

One grid holds the volume cells and the boundary facets, VMTK-style: `CellEntityIds` is the
boundary id on facets and 0 on volume cells; `RegionIds` is the region id on volume cells and 0
on facets. Node order: `node_order` "vtk" row.

Field data: `NumberOfVertices`, `ElementOrder` (Int32), and three text arrays, `FacetNames`,
`RegionNames` ({"id": "name"}) and `StageLog` (the stage log, when one is given). Text is UTF-8
JSON stored as a UInt8 array, one byte per tuple: `json.loads(bytes(array))` (numpy / meshio) or
`json.loads(vtk_to_numpy(array).tobytes())` (VTK). Not VTK string arrays: meshio 5.3.5 refuses the
whole file on one ("Illegal data type 'String'"); a UInt8 array every VTU reader takes. `read`
also takes the "id=name" string arrays of our earlier .vtu files and of the .vtkhdf.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import vtk
from vtk.util.numpy_support import numpy_to_vtk, numpy_to_vtkIdTypeArray, vtk_to_numpy

from vascfem.base.atomic import atomic_output
from vascfem.elements import N_NODES, QUADRATIC
from vascfem.errors import BadInputError
from vascfem.model import CellBlock, VolumeMesh, cell_names, facet_names

from vascfem.base.node_order import from_format, to_format
from vascfem.volume.blocks import vertices_first
from exporters.rows import CHUNK

VTK_TYPES = {"triangle": 5, "quad": 9, "tetra": 10, "wedge": 13,
             "triangle6": 22, "quad9": 28, "tetra10": 24, "wedge18": 32}
"""meshio cell type name -> VTK cell type id."""

MESHIO_TYPES = {v: k for k, v in VTK_TYPES.items()}


def _int_array(name, values):
    arr = numpy_to_vtk(np.ascontiguousarray(values, dtype=np.int32), deep=1)
    arr.SetName(name)
    return arr


def _text_array(name, value):
    """Return `value` as JSON in a UInt8 field-data array (UTF-8 bytes, one per tuple)."""
    arr = numpy_to_vtk(np.frombuffer(json.dumps(value, default=str).encode("utf-8"), dtype=np.uint8).copy(),
                       deep=1, array_type=vtk.VTK_UNSIGNED_CHAR)
    arr.SetName(name)
    return arr


def cell_types(grid: vtk.vtkUnstructuredGrid) -> np.ndarray:
    """Return the VTK cell type id of every cell of `grid` (GetCellTypes from VTK 9.6 on)."""
    new = vtk.vtkVersion.GetVTKMajorVersion() * 100 + vtk.vtkVersion.GetVTKMinorVersion() >= 906
    return vtk_to_numpy(grid.GetCellTypes() if new else grid.GetCellTypesArray())


def vtk_arrays(mesh: VolumeMesh) -> dict[str, np.ndarray]:
    """Return the cells and facets of `mesh` as VTK's flat arrays: connectivity (VTK node order),
    offsets (n + 1), types (uint8), CellEntityIds (boundary id on facets, 0 on cells), RegionIds
    (region id on cells, 0 on facets)."""
    blocks = mesh.cells + mesh.facets
    conn, at = np.empty(sum(b.data.size for b in blocks), np.int64), 0
    for b in blocks:  # filled block by block, chunk by chunk: one table, never a second copy of it
        for s in range(0, len(b.data), CHUNK):
            part = to_format(b.data[s:s + CHUNK], b.type, "vtk").ravel()
            conn[at:at + part.size], at = part, at + part.size
    sizes = np.concatenate([np.full(len(b.data), N_NODES[b.type]) for b in blocks])
    n_cells = sum(len(b.data) for b in mesh.cells)
    tags = np.concatenate([b.tags for b in blocks])
    is_cell = np.arange(len(tags)) < n_cells
    return {"connectivity": conn, "offsets": np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64),
            "types": np.concatenate([np.full(len(b.data), VTK_TYPES[b.type], np.uint8) for b in blocks]),
            "CellEntityIds": np.where(is_cell, 0, tags).astype(np.int32),
            "RegionIds": np.where(is_cell, tags, 0).astype(np.int32)}


def name_strings(mesh: VolumeMesh) -> dict[str, list[str]]:
    """Return the names as string field data: FacetNames and RegionNames, "id=name" each."""
    return {"FacetNames": [f"{k}={v}" for k, v in facet_names(mesh).items()],
            "RegionNames": [f"{k}={v}" for k, v in cell_names(mesh).items()]}


def to_grid(mesh: VolumeMesh, log=None) -> vtk.vtkUnstructuredGrid:
    """Return a vtkUnstructuredGrid of the cells and facets of `mesh` in VTK node order."""
    arrays = vtk_arrays(mesh)
    grid = vtk.vtkUnstructuredGrid()
    points = vtk.vtkPoints()
    points.SetData(numpy_to_vtk(mesh.points, deep=1))
    grid.SetPoints(points)
    cell_array = vtk.vtkCellArray()
    cell_array.SetData(numpy_to_vtkIdTypeArray(arrays["offsets"], deep=0),  # VTK keeps a reference: no copy
                       numpy_to_vtkIdTypeArray(arrays["connectivity"], deep=0))
    grid.SetCells(numpy_to_vtk(arrays["types"], deep=1, array_type=vtk.VTK_UNSIGNED_CHAR), cell_array)
    grid.GetCellData().AddArray(_int_array("CellEntityIds", arrays["CellEntityIds"]))
    grid.GetCellData().AddArray(_int_array("RegionIds", arrays["RegionIds"]))
    fd = grid.GetFieldData()
    fd.AddArray(_text_array("FacetNames", {str(k): v for k, v in facet_names(mesh).items()}))
    fd.AddArray(_text_array("RegionNames", {str(k): v for k, v in cell_names(mesh).items()}))
    fd.AddArray(_int_array("NumberOfVertices", [mesh.n_vertices]))
    fd.AddArray(_int_array("ElementOrder", [mesh.order]))
    if log is not None:
        fd.AddArray(_text_array("StageLog", log))
    return grid


def write(path, mesh: VolumeMesh, *, log=None, binary: bool = True) -> None:
    """Write `mesh` as a .vtu (appended binary, zlib-compressed unless `binary` is False: ASCII)."""
    grid = to_grid(mesh, log)
    with atomic_output(path) as tmp:
        writer = vtk.vtkXMLUnstructuredGridWriter()
        writer.SetFileName(str(tmp))
        writer.SetInputData(grid)
        if binary:
            writer.SetDataModeToAppended()
            writer.SetCompressorTypeToZLib()
        else:
            writer.SetDataModeToAscii()
        if not writer.Write():
            raise BadInputError(f"VTK could not write {path}; check free space and permissions")


def _names(fd, name) -> dict[int, str]:
    """Return {id: name} from a field-data array: UTF-8 JSON bytes (ours) or "id=name" strings."""
    arr = fd.GetAbstractArray(name)
    if arr is None:
        return {}
    if isinstance(arr, vtk.vtkUnsignedCharArray):
        return {int(k): v for k, v in json.loads(vtk_to_numpy(arr).tobytes()).items()}
    pairs = [arr.GetValue(i).split("=", 1) for i in range(arr.GetNumberOfValues())]
    return {int(k): v for k, v in pairs}


def read(path) -> VolumeMesh:
    """Return the volume mesh in a .vtu file (ours, or VMTK's: volume cells with CellEntityIds 0)."""
    if not Path(path).is_file():
        raise BadInputError(f"cannot read {path}: no such file")
    reader = vtk.vtkXMLUnstructuredGridReader()
    reader.SetFileName(str(path))
    reader.Update()
    return from_grid(reader.GetOutput(), path)


def from_grid(grid: vtk.vtkUnstructuredGrid, path) -> VolumeMesh:
    """Return the volume mesh of an unstructured grid with CellEntityIds / RegionIds (read from `path`)."""
    if grid.GetNumberOfCells() == 0:
        raise BadInputError(f"{path} holds no cells; is it a VTK unstructured grid?")
    points = vtk_to_numpy(grid.GetPoints().GetData()).astype(np.float64)
    types = cell_types(grid)
    offsets = vtk_to_numpy(grid.GetCells().GetOffsetsArray())
    conn = vtk_to_numpy(grid.GetCells().GetConnectivityArray())
    cd = grid.GetCellData()
    entity = vtk_to_numpy(cd.GetArray("CellEntityIds")) if cd.GetArray("CellEntityIds") else np.zeros(len(types))
    region = vtk_to_numpy(cd.GetArray("RegionIds")) if cd.GetArray("RegionIds") else np.ones(len(types))
    cells, facets = [], []
    for code in np.unique(types):
        if code not in MESHIO_TYPES:
            continue
        kind = MESHIO_TYPES[code]
        sel = np.flatnonzero(types == code)
        data = conn[offsets[sel][:, None] + np.arange(N_NODES[kind])]
        volume = kind in ("tetra", "wedge", "tetra10", "wedge18")
        (cells if volume else facets).append(
            CellBlock(kind, from_format(data, kind, "vtk"), (region if volume else entity)[sel]))
    if not cells:
        raise BadInputError(f"{path} holds no volume cells (tetra/wedge, linear or quadratic)")
    points, (cells, facets), n_vertices = vertices_first(points, [cells, facets])
    order = 2 if any(b.type in QUADRATIC.values() for b in cells) else 1
    fd = grid.GetFieldData()
    return VolumeMesh(points, cells, facets, order=order, n_vertices=n_vertices,
                      facet_names=_names(fd, "FacetNames"), cell_names=_names(fd, "RegionNames") or
                      {1: "core", 2: "boundary_layer"})
