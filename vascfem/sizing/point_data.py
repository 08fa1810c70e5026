"""Point data read from a file: the points, one named array on them, and the linear tetrahedra of the
volume cells when the file holds a volume mesh (a point cloud holds none), and every node of each
volume cell (the patches of the Hessian recovery, `vascfem.sizing.recovery`).

Formats, by suffix: `.vtu` / `.vtk` / `.vtp` (VTK's XML and legacy readers), `.vtkhdf` (VTK's HDF5
reader), `.xdmf` (XDMF 3 with HDF5 or XML data items: the grid the array lives on, the last time
step of a temporal collection, as DOLFINx's `XDMFFile.write_function` writes it), `.h5` (vascfem's
native layout, `/points` with the array as `/point_data/NAME`). Quadratic and mixed cells give their
corner tetrahedra (a wedge three, a hexahedron five, a pyramid two): enough to locate a point and
interpolate linearly from the corners; they need not be conforming.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vascfem.errors import BadInputError

SUFFIXES = (".vtu", ".vtk", ".vtp", ".vtkhdf", ".xdmf", ".h5")

CORNER_TETS = {
    4: np.array([[0, 1, 2, 3]]),
    5: np.array([[0, 1, 2, 4], [0, 2, 3, 4]]),
    6: np.array([[0, 1, 2, 3], [1, 2, 3, 4], [2, 3, 4, 5]]),
    8: np.array([[0, 1, 3, 4], [1, 2, 3, 6], [1, 4, 5, 6], [3, 4, 6, 7], [1, 3, 4, 6]]),
}
"""Corner count of a volume cell (VTK and Gmsh corner order) -> the tetrahedra of its corners."""

VTK_CORNERS = {10: 4, 24: 4, 71: 4, 14: 5, 27: 5, 74: 5, 13: 6, 26: 6, 32: 6, 73: 6, 12: 8, 25: 8, 29: 8, 72: 8}
"""VTK cell type id of a volume cell -> its corner count (tetra, pyramid, wedge, hexahedron; linear, quadratic
and Lagrange: the corners come first in each)."""

XDMF_CORNERS = {"tetrahedron": 4, "tetrahedron_10": 4, "tet_10": 4, "pyramid": 5, "wedge": 6, "wedge_15": 6,
                "wedge_18": 6, "hexahedron": 8, "hexahedron_20": 8, "hexahedron_27": 8}


@dataclass(frozen=True)
class PointField:
    """One array on points: values (n,) or (n, k), the corner tetrahedra (m, 4) of the volume cells (None: a point
    cloud), and the volume cells' nodes, one (m_i, k_i) array per cell type (corners and edge/face nodes, any order)."""

    points: np.ndarray
    values: np.ndarray
    tets: np.ndarray | None
    source: str = "field"
    cells: tuple = ()


def read_point_field(path, name: str) -> PointField:
    """Return the point array `name` of the file and the file's points and corner tetrahedra; BadInputError
    when the file is missing or unreadable, the array is not there (the ones that are named), or not on the points."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in SUFFIXES:
        raise BadInputError(f"{path}: cannot read point data from '{path.suffix}' files; use one of {', '.join(SUFFIXES)}")
    if not path.is_file():
        raise BadInputError(f"{path}: no such file")
    reader = {".xdmf": _read_xdmf, ".h5": _read_native}.get(suffix, _read_vtk)
    try:
        points, arrays, tets, cells = reader(path, name)
    except (OSError, KeyError, ValueError, ET.ParseError, AttributeError) as err:
        raise BadInputError(f"{path}: cannot read it as a {suffix} file with point data ({err})") from None
    if name not in arrays:
        raise BadInputError(f"{path}: no point data named '{name}'; it has {', '.join(sorted(arrays)) or 'none'}")
    values = np.asarray(arrays[name], dtype=np.float64)
    if len(values) != len(points):
        raise BadInputError(f"{path}: '{name}' has {len(values)} values for {len(points)} points; it must be point data")
    return PointField(np.asarray(points, dtype=np.float64).reshape(-1, 3), values, tets, f"{path} ({name})",
                      tuple(np.asarray(c, dtype=np.int64) for c in cells))


def corner_tets(cells: np.ndarray, corners: int) -> np.ndarray:
    """Return the corner tetrahedra of cells (m, ≥ corners) whose first `corners` columns are the corners."""
    return cells[:, :corners][:, CORNER_TETS[corners]].reshape(-1, 4)


def _read_vtk(path: Path, name: str):
    import vtk
    from vtk.util.numpy_support import vtk_to_numpy

    suffix = path.suffix.lower()
    reader = {".vtu": vtk.vtkXMLUnstructuredGridReader, ".vtp": vtk.vtkXMLPolyDataReader,
              ".vtkhdf": vtk.vtkHDFReader, ".vtk": vtk.vtkDataSetReader}[suffix]()
    reader.SetFileName(str(path))
    if suffix == ".vtk":
        reader.ReadAllScalarsOn()
        reader.ReadAllVectorsOn()
        reader.ReadAllFieldsOn()
    reader.Update()
    grid = reader.GetOutput()
    if grid is None or grid.GetPoints() is None or grid.GetNumberOfPoints() == 0:
        raise ValueError("no points")
    points = vtk_to_numpy(grid.GetPoints().GetData())
    pd = grid.GetPointData()
    arrays = {pd.GetArrayName(i): vtk_to_numpy(pd.GetArray(i)) for i in range(pd.GetNumberOfArrays())
              if pd.GetArray(i) is not None}
    tets, cells = None, []
    if isinstance(grid, vtk.vtkUnstructuredGrid) and grid.GetNumberOfCells():
        types = vtk_to_numpy(grid.GetCellTypes())
        offsets = vtk_to_numpy(grid.GetCells().GetOffsetsArray())
        conn = vtk_to_numpy(grid.GetCells().GetConnectivityArray())
        sizes = np.diff(offsets)
        blocks = [corner_tets(conn[offsets[:-1][types == code][:, None] + np.arange(VTK_CORNERS[code])],
                              VTK_CORNERS[code]) for code in np.unique(types) if int(code) in VTK_CORNERS]
        tets = np.concatenate(blocks) if blocks else None
        volume = np.isin(types, list(VTK_CORNERS))
        cells = [conn[offsets[:-1][volume & (sizes == k)][:, None] + np.arange(k)] for k in np.unique(sizes[volume])]
    return points, arrays, tets, cells


def _read_native(path: Path, name: str):
    import h5py

    with h5py.File(path, "r") as f:
        points = f["points"][()]
        arrays = {k: f["point_data"][k][()] for k in f["point_data"]} if "point_data" in f else {}
        blocks, cells = [], []
        for kind in f["cells"] if "cells" in f else ():
            conn = f["cells"][kind]["connectivity"][()]
            corners = {"tetra": 4, "tetra10": 4, "wedge": 6, "wedge18": 6, "pyramid": 5, "hexahedron": 8}.get(kind)
            if corners:
                blocks.append(corner_tets(conn, corners))
                cells.append(conn)
    return points, arrays, np.concatenate(blocks) if blocks else None, cells


def _read_xdmf(path: Path, name: str):
    root = ET.parse(path).getroot()
    for e in root.iter():  # drop namespaces (xi:include, XDMF 3's)
        e.tag = e.tag.rpartition("}")[2]
    grids = [g for g in root.iter("Grid") if g.get("GridType", "Uniform") == "Uniform"]
    geometry = {id(g): g.find("Geometry") for g in grids}
    first_geometry = next((geo for geo in geometry.values() if geo is not None and geo.find("DataItem") is not None), None)
    arrays, where = {}, {}
    for g in grids:  # later time steps overwrite earlier ones
        for a in g.findall("Attribute"):
            if a.get("Center", "Node") == "Node" and a.find("DataItem") is not None:
                arrays[a.get("Name")], where[a.get("Name")] = a.find("DataItem"), g
    if first_geometry is None:
        raise ValueError("no Geometry with data")
    grid = where.get(name)
    geo = geometry.get(id(grid)) if grid is not None else None
    geo = geo if geo is not None and geo.find("DataItem") is not None else first_geometry
    points = _xdmf_data(geo.find("DataItem"), path.parent).reshape(-1, 3)
    topology = (grid.find("Topology") if grid is not None else None)
    if topology is None or topology.find("DataItem") is None:
        topology = next((g.find("Topology") for g in grids if g.find("Topology") is not None
                         and g.find("Topology").find("DataItem") is not None), None)
    tets, cells = None, []
    if topology is not None:
        kind = (topology.get("TopologyType") or topology.get("Type") or "").lower()
        if kind in XDMF_CORNERS:
            corners = XDMF_CORNERS[kind]
            conn = _xdmf_data(topology.find("DataItem"), path.parent).astype(np.int64)
            n_nodes = int(topology.get("NodesPerElement") or (conn.shape[-1] if conn.ndim == 2 else corners))
            cells = [conn.reshape(-1, n_nodes)]
            tets = corner_tets(cells[0], corners)
    values = {k: _xdmf_data(v, path.parent) for k, v in arrays.items() if k == name}
    return points, {**{k: None for k in arrays}, **values}, tets, cells


def _xdmf_data(item: ET.Element, folder: Path) -> np.ndarray:
    """Return the array of an XDMF DataItem (HDF "file.h5:/path" or XML text), shaped by its Dimensions."""
    dims = [int(d) for d in (item.get("Dimensions") or "").split()]
    text = (item.text or "").strip()
    if item.get("Format", "XML").upper() == "HDF":
        import h5py

        file, _, dataset = text.partition(":")
        with h5py.File(folder / file, "r") as f:
            data = f[dataset][()]
    else:
        data = np.array(text.split(), dtype=np.float64)
    return data.reshape(dims) if dims and int(np.prod(dims)) == data.size else data
