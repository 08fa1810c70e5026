"""Reading and writing centerlines.

Formats, by suffix:
- ``.vtp`` (VTK XML) and ``.vtk`` (legacy VTK) polydata, as VMTK writes them: one polyline cell per
  inlet -> outlet path, point array ``MaximumInscribedSphereRadius``. Read with VTK's own readers.
- ``.npz``: arrays ``points`` (n, 3), ``radius`` (n,), ``line`` (n,) = line id per point; each line's
  points in order.
- ``.csv``: a header ``x,y,z,radius,line`` then one row per point, same meaning.

Reading scales points and radii by `scale` (the surface's --scale). Writing is atomic.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vascfem.base.atomic import atomic_output
from vascfem.centerlines.compute import Centerlines
from vascfem.errors import BadInputError, VascfemError
from vascfem.options import Param, ParamGroup
from vascfem.surface import io as surface_io

PARAMS = ParamGroup("centerlines", "Centerlines", (
    Param("centerlines", str, None, "use these centerlines (VMTK .vtp/.vtk, .npz, .csv) instead of computing them",
          none="computed from the surface", path=True, metavar="CL"),
))

RADIUS_ARRAY = "MaximumInscribedSphereRadius"
SUFFIXES = (".vtp", ".vtk", ".npz", ".csv")
CSV_HEADER = "x,y,z,radius,line"


def read_centerlines(path, scale: float = 1.0) -> Centerlines:
    """Return the centerlines in `path` (.vtp .vtk .npz .csv), points and radii multiplied by `scale`."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in SUFFIXES:
        raise BadInputError(f"{path}: unknown centerline format '{suffix}'; use one of {', '.join(SUFFIXES)}")
    if not path.is_file():
        raise BadInputError(f"{path}: no such file; check the path")
    scale = surface_io.PARAMS["scale"].checked(scale)
    reader = _read_vtk if suffix in (".vtp", ".vtk") else _read_table
    points, radius, lines = reader(path)
    lines = [line for line in lines if len(line) >= 2]
    if not lines:
        raise BadInputError(f"{path}: no polyline with two or more points; centerlines are polylines "
                            "(VMTK writes one per inlet -> outlet path)")
    if not (np.isfinite(points).all() and np.isfinite(radius).all()):
        raise BadInputError(f"{path}: some centerline coordinates or radii are NaN or infinite")
    return Centerlines(points * scale, radius * scale, lines)


def _read_vtk(path: Path):
    import vtk
    from vtk.util.numpy_support import vtk_to_numpy

    reader = vtk.vtkXMLPolyDataReader() if path.suffix.lower() == ".vtp" else vtk.vtkPolyDataReader()
    reader.SetFileName(str(path))
    reader.Update()
    poly = reader.GetOutput()
    if poly is None or poly.GetNumberOfPoints() == 0:
        raise BadInputError(f"{path}: not readable as VTK polydata, or it has no points")
    array = poly.GetPointData().GetArray(RADIUS_ARRAY)
    if array is None:
        pd = poly.GetPointData()
        names = [pd.GetArrayName(i) for i in range(pd.GetNumberOfArrays())]
        raise BadInputError(f"{path}: no point array '{RADIUS_ARRAY}' (found: {', '.join(names) or 'none'}); "
                            "the radius of the inscribed spheres is needed — compute the centerlines with VMTK "
                            "or `vascfem centerlines`")
    points = vtk_to_numpy(poly.GetPoints().GetData()).astype(np.float64)
    radius = vtk_to_numpy(array).astype(np.float64).ravel()
    cells = poly.GetLines()
    offsets = vtk_to_numpy(cells.GetOffsetsArray()).astype(np.int64)
    conn = vtk_to_numpy(cells.GetConnectivityArray()).astype(np.int64)
    lines = [conn[a:b] for a, b in zip(offsets[:-1], offsets[1:])]
    return points, radius, lines


def _read_table(path: Path):
    if path.suffix.lower() == ".npz":
        try:
            data = np.load(path)
            points, radius, line_id = data["points"], data["radius"], data["line"]
        except KeyError as err:
            raise BadInputError(f"{path}: missing array {err}; an .npz needs points (n,3), radius (n,), "
                                "line (n,)") from None
        except VascfemError:  # the --timeout
            raise
        except Exception as err:
            raise BadInputError(f"{path}: not a readable .npz file ({err})") from None
    else:
        with open(path) as f:
            header = f.readline().strip().replace(" ", "").lower()
        if header != CSV_HEADER:
            raise BadInputError(f"{path}: the first line must be '{CSV_HEADER}', found '{header}'"
                                + ("; the radius column is missing" if "radius" not in header else ""))
        try:
            table = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
        except ValueError as err:
            raise BadInputError(f"{path}: not a table of numbers ({err})") from None
        points, radius, line_id = table[:, :3], table[:, 3], table[:, 4]
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    radius = np.asarray(radius, dtype=np.float64).ravel()
    line_id = np.asarray(line_id).astype(np.int64).ravel()
    if not len(points) == len(radius) == len(line_id):
        raise BadInputError(f"{path}: points ({len(points)}), radius ({len(radius)}) and line ({len(line_id)}) "
                            "must have one entry per point")
    lines = [np.flatnonzero(line_id == k) for k in np.unique(line_id)]
    return points, radius, lines


def write_centerlines(path, cl: Centerlines) -> None:
    """Write `cl` atomically: VMTK-compatible .vtp/.vtk (one polyline per line), or .npz/.csv tables."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in SUFFIXES:
        raise BadInputError(f"{path}: cannot write centerlines as '{suffix}'; use one of {', '.join(SUFFIXES)}")
    with atomic_output(path) as tmp:
        if suffix in (".vtp", ".vtk"):
            _write_vtk(tmp, cl)
        else:
            order = np.concatenate(cl.lines)
            line_id = np.concatenate([np.full(len(line), k) for k, line in enumerate(cl.lines)])
            points, radius = cl.points[order], cl.radius[order]
            if suffix == ".npz":
                with open(tmp, "wb") as f:
                    np.savez(f, points=points, radius=radius, line=line_id)
            else:
                np.savetxt(tmp, np.column_stack([points, radius, line_id]), delimiter=",", header=CSV_HEADER,
                           comments="", fmt=["%.17g"] * 4 + ["%d"])


def _write_vtk(path: Path, cl: Centerlines) -> None:
    import vtk
    from vtk.util.numpy_support import numpy_to_vtk, numpy_to_vtkIdTypeArray

    poly = vtk.vtkPolyData()
    points = vtk.vtkPoints()
    points.SetData(numpy_to_vtk(cl.points, deep=True))
    poly.SetPoints(points)
    offsets = np.concatenate([[0], np.cumsum([len(line) for line in cl.lines])]).astype(np.int64)
    cells = vtk.vtkCellArray()
    cells.SetData(numpy_to_vtkIdTypeArray(offsets, deep=True),
                  numpy_to_vtkIdTypeArray(np.concatenate(cl.lines).astype(np.int64), deep=True))
    poly.SetLines(cells)
    radius = numpy_to_vtk(cl.radius, deep=True)
    radius.SetName(RADIUS_ARRAY)
    poly.GetPointData().AddArray(radius)
    if path.suffix.lower() == ".vtp":
        writer = vtk.vtkXMLPolyDataWriter()
        writer.SetDataModeToBinary()
    else:
        writer = vtk.vtkPolyDataWriter()
        writer.SetFileTypeToBinary()
    writer.SetFileName(str(path))
    writer.SetInputData(poly)
    if not writer.Write():
        raise BadInputError(f"{path}: VTK could not write the file")
