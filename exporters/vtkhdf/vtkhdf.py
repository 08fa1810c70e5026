"""VTKHDF writer (h5py) and reader (VTK's vtkHDFReader): VTK's HDF5 unstructured-grid layout,
version 2.0, one partition, the same grid as our .vtu.

/VTKHDF                   attrs Version = [2, 0], Type = "UnstructuredGrid" (ASCII)
/VTKHDF/NumberOfPoints, NumberOfCells, NumberOfConnectivityIds   (1,) int64
/VTKHDF/Points            (n, 3) float64
/VTKHDF/Offsets, Connectivity, Types   cells then facets, VTK node order (tet10 24, wedge18 32,
                          tri6 22, quad9 28; linear 10, 13, 5, 9)
/VTKHDF/CellData          CellEntityIds (boundary id on facets, 0 on cells), RegionIds (region id
                          on cells, 0 on facets), int32
/VTKHDF/FieldData         FacetNames, RegionNames ("id=name"), Boundaries (the boundary metadata
                          JSON), StageLog (JSON, when a log is given): variable-length ASCII strings,
                          the type VTK's own vtkHDFWriter uses (fixed-length strings crash 9.7's
                          reader); NumberOfVertices, ElementOrder (int32)
"""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import vtk

from vascfem.atomic import atomic_output
from vascfem.boundaries import mesh_boundaries, to_json
from vascfem.errors import BadInputError
from vascfem.model import VolumeMesh

from exporters.vtu.vtu import from_grid, name_strings, vtk_arrays

VERSION = (2, 0)


def write(path, mesh: VolumeMesh, *, log=None, boundaries=None) -> None:
    """Write `mesh` as a .vtkhdf file (module doc), with the `boundaries` metadata (default
    `mesh_boundaries(mesh)`) and the stage `log`."""
    boundaries = boundaries if boundaries is not None else mesh_boundaries(mesh)
    arrays = vtk_arrays(mesh)
    ascii_string = h5py.string_dtype("ascii")
    strings = {**name_strings(mesh), "Boundaries": [to_json(boundaries)]}
    if log is not None:
        strings["StageLog"] = [json.dumps(log, default=str)]
    with atomic_output(path) as tmp, h5py.File(tmp, "w") as h5:
        root = h5.create_group("VTKHDF")
        root.attrs["Version"] = np.array(VERSION, dtype=np.int64)
        root.attrs.create("Type", np.bytes_("UnstructuredGrid"))
        root["NumberOfPoints"] = np.array([len(mesh.points)], dtype=np.int64)
        root["NumberOfCells"] = np.array([len(arrays["types"])], dtype=np.int64)
        root["NumberOfConnectivityIds"] = np.array([len(arrays["connectivity"])], dtype=np.int64)
        root["Points"] = mesh.points
        root["Offsets"], root["Connectivity"], root["Types"] = arrays["offsets"], arrays["connectivity"], arrays["types"]
        cell_data = root.create_group("CellData")
        cell_data["CellEntityIds"], cell_data["RegionIds"] = arrays["CellEntityIds"], arrays["RegionIds"]
        root.create_group("PointData")
        field = root.create_group("FieldData")
        for name, values in strings.items():
            field.create_dataset(name, data=np.array([v.encode("ascii", "backslashreplace") for v in values],
                                                     dtype=object), dtype=ascii_string)
        field["NumberOfVertices"] = np.array([mesh.n_vertices], dtype=np.int32)
        field["ElementOrder"] = np.array([mesh.order], dtype=np.int32)


def read(path) -> VolumeMesh:
    """Return the volume mesh of a .vtkhdf unstructured grid (ours, or any with CellEntityIds),
    read by VTK's vtkHDFReader."""
    path = Path(path)
    if not path.is_file():
        raise BadInputError(f"cannot read {path}: no such file")
    with h5py.File(path, "r") as h5:
        kind = h5["VTKHDF"].attrs.get("Type") if "VTKHDF" in h5 else None
    if kind is None or bytes(kind).decode() != "UnstructuredGrid":
        raise BadInputError(f"{path} is not a VTKHDF unstructured grid (no /VTKHDF group with Type "
                            "'UnstructuredGrid'); write it with -o NAME.vtkhdf or VTK's vtkHDFWriter")
    reader = vtk.vtkHDFReader()
    reader.SetFileName(str(path))
    reader.Update()
    return from_grid(reader.GetOutput(), path)
