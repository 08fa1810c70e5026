"""Reading and writing triangle surfaces.

Formats, by suffix: STL (ASCII and binary), PLY, OBJ, OFF, VTU through meshio (quads and polygons
split into triangles fanned from their first vertex); VTP and legacy
VTK through VTK's own readers (meshio reads neither polydata flavour). On reading, coordinates
are scaled, duplicate vertices merged (tolerance 1e-6 × mean edge length) and unused vertices
dropped.
"""

from __future__ import annotations

import io
import warnings
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from vascfem.base.atomic import atomic_output
from vascfem.errors import BadInputError, VascfemError
from vascfem.model import Surface
from vascfem.options import Param, ParamGroup

PARAMS = ParamGroup("load", "Input", (
    Param("scale", float, 1.0, "multiply input coordinates by this (1000 for a surface in metres)",
          low=0, low_open=True, metavar="S"),
))

MESHIO_SUFFIXES = {".stl": "stl", ".ply": "ply", ".obj": "obj", ".off": "off", ".vtu": "vtu"}
VTK_SUFFIXES = {".vtp", ".vtk"}
READ_SUFFIXES = sorted(set(MESHIO_SUFFIXES) | VTK_SUFFIXES)
WRITE_SUFFIXES = [".vtp", ".stl", ".ply", ".vtu"]

MERGE_TOLERANCE = 1e-6
"""Vertices closer than this times the mean edge length are merged."""


def read_surface(path, scale: float = 1.0) -> Surface:
    """Return the triangle surface in `path`, scaled by `scale`, duplicates merged, unused dropped.

    Cell data named like entity ids (`CellEntityIds`, `ids`) is kept as the triangles' ids.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in MESHIO_SUFFIXES and suffix not in VTK_SUFFIXES:
        raise BadInputError(
            f"{path}: unknown surface format '{suffix}'; use one of {', '.join(READ_SUFFIXES)}"
        )
    if not path.is_file():
        raise BadInputError(f"{path}: no such file; check the path")
    if path.stat().st_size == 0:
        raise BadInputError(f"{path}: the file is empty")
    scale = PARAMS["scale"].checked(scale)
    found = _read_binary_stl(path) if suffix == ".stl" else None
    if found is None:
        reader = _read_vtk if suffix in VTK_SUFFIXES else _read_meshio
        found = reader(path)
    points, triangles, ids = found
    if len(triangles) == 0:
        raise BadInputError(f"{path}: the mesh has no triangles; vascfem needs a triangulated lumen surface")
    if not np.isfinite(points).all():
        raise BadInputError(f"{path}: some point coordinates are NaN or infinite")
    bad = np.flatnonzero((triangles < 0).any(axis=1) | (triangles >= len(points)).any(axis=1))
    if len(bad):
        raise BadInputError(f"{path}: {len(bad)} triangle(s) refer to points the file does not have (triangle "
                            f"{bad[0]}: {triangles[bad[0]].tolist()}, {len(points)} points); the file is corrupt")
    points, triangles = merge_duplicate_points(points * scale, triangles)
    keep = (triangles[:, 0] != triangles[:, 1]) & (triangles[:, 1] != triangles[:, 2]) & (triangles[:, 0] != triangles[:, 2])
    if not keep.any():
        raise BadInputError(f"{path}: all {len(triangles)} triangles are degenerate (their corners coincide); "
                            "the surface is unusable, export the lumen surface again")
    triangles, ids = triangles[keep], (ids[keep] if ids is not None else None)
    points, triangles = drop_unused_points(points, triangles)
    return Surface(points, triangles, ids)


def _read_meshio(path: Path):
    import meshio

    try:  # on corrupt input meshio warns, prints, raises many kinds, or calls sys.exit: keep it quiet
        with warnings.catch_warnings(), redirect_stdout(io.StringIO()), redirect_stderr(io.StringIO()):
            warnings.simplefilter("ignore")
            mesh = meshio.read(path, file_format=MESHIO_SUFFIXES[path.suffix.lower()])
    except VascfemError:  # e.g. the --timeout, raised from a signal handler while meshio reads
        raise
    except (Exception, SystemExit) as err:
        detail = "meshio could not parse it" if isinstance(err, SystemExit) else err
        raise BadInputError(f"{path}: not a readable {path.suffix} mesh ({detail})") from None
    blocks = [(i, c) for i, c in enumerate(mesh.cells) if c.type in ("triangle", "quad") or c.type.startswith("polygon")]
    if not blocks:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64), None
    fans = [fan_triangles(np.asarray(c.data), mesh.points) for _, c in blocks]
    triangles = np.concatenate(fans)
    ids = None
    for name in ("CellEntityIds", "ids", "gmsh:physical", "medit:ref"):
        if name in mesh.cell_data:
            ids = np.concatenate([np.repeat(mesh.cell_data[name][i], f.shape[0] // max(len(c.data), 1))
                                  for (i, c), f in zip(blocks, fans)]).astype(np.int32)
            break
    return np.asarray(mesh.points, dtype=np.float64), triangles, ids


STL_RECORD = np.dtype([("normal", "<f4", (3,)), ("facet", "<f4", (3, 3)), ("attributes", "<u2")])
"""One triangle of a binary STL: normal, three corners, attribute byte count (50 bytes)."""


def _read_binary_stl(path: Path):
    """Return (points, triangles, None) of a binary STL file (80-byte header, uint32 count, then the
    records, as the file's size says), else None (ASCII or malformed: meshio reads it). The same arrays
    as meshio's STL reader, in a third of its time: the corners that are equal (as floats: -0 = 0) are one
    point, the points numbered in the order of their first corner."""
    size = path.stat().st_size
    if size < 84 + STL_RECORD.itemsize:
        return None
    with open(path, "rb") as f:
        f.seek(80)
        count = int(np.frombuffer(f.read(4), dtype="<u4")[0])
        if 84 + count * STL_RECORD.itemsize != size:
            return None
        corners = np.fromfile(f, dtype=STL_RECORD, count=count)["facet"].reshape(-1, 3)
    order = np.lexsort(corners.T[::-1])  # stable: the first corner of each group of equal ones comes first
    ranked = corners[order]
    starts = np.r_[True, (ranked[1:] != ranked[:-1]).any(axis=1)]
    first = order[starts]
    by_first = np.argsort(first, kind="stable")
    number = np.empty(len(first), dtype=np.int64)
    number[by_first] = np.arange(len(first))
    point_of = np.empty(len(corners), dtype=np.int64)
    point_of[order] = number[np.cumsum(starts) - 1]
    return np.asarray(corners[first[by_first]], dtype=np.float64), point_of.reshape(-1, 3), None


def fan_triangles(polygons: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Return the triangles (0, k, k+1) of each polygon row (k vertices), polygon by polygon; a quad is
    split along its shorter diagonal (no slivers)."""
    k = polygons.shape[1]
    if k == 4:
        p = np.asarray(points, dtype=np.float64)[polygons]
        with np.errstate(invalid="ignore", over="ignore"):
            turn = np.linalg.norm(p[:, 1] - p[:, 3], axis=1) < np.linalg.norm(p[:, 0] - p[:, 2], axis=1)
        polygons = np.where(turn[:, None], np.roll(polygons, -1, axis=1), polygons)
    fans = np.stack([np.repeat(polygons[:, :1], k - 2, axis=1), polygons[:, 1:-1], polygons[:, 2:]], axis=2)
    return fans.reshape(-1, 3)


def _read_vtk(path: Path):
    import vtk
    from vtk.util.numpy_support import vtk_to_numpy

    if path.suffix.lower() == ".vtp":
        reader = vtk.vtkXMLPolyDataReader()
    else:
        reader = vtk.vtkGenericDataObjectReader()
    reader.SetFileName(str(path))
    shown = vtk.vtkObject.GetGlobalWarningDisplay()
    vtk.vtkObject.GlobalWarningDisplayOff()  # a corrupt file is reported by our own one-line error
    try:
        reader.Update()
    finally:
        vtk.vtkObject.SetGlobalWarningDisplay(shown)
    data = reader.GetOutput() if path.suffix.lower() == ".vtp" else reader.GetOutputDataObject(0)
    if not isinstance(data, vtk.vtkDataSet) or data.GetNumberOfPoints() == 0:
        raise BadInputError(f"{path}: not a readable {path.suffix} mesh (no points found)")
    tri = vtk.vtkTriangleFilter()
    surf = vtk.vtkDataSetSurfaceFilter()
    surf.SetInputData(data)
    tri.SetInputConnection(surf.GetOutputPort())
    tri.PassLinesOff()
    tri.PassVertsOff()
    tri.Update()
    out = tri.GetOutput()
    points = vtk_to_numpy(out.GetPoints().GetData()).astype(np.float64) if out.GetPoints() else np.zeros((0, 3))
    if out.GetNumberOfPolys() == 0:
        return points, np.zeros((0, 3), dtype=np.int64), None
    conn = vtk_to_numpy(out.GetPolys().GetConnectivityArray()).reshape(-1, 3).astype(np.int64)
    ids = None
    for name in ("CellEntityIds", "ids"):
        arr = out.GetCellData().GetArray(name)
        if arr is not None:
            ids = vtk_to_numpy(arr).astype(np.int32).ravel()
            break
    return points, conn, ids


def merge_duplicate_points(points: np.ndarray, triangles: np.ndarray, tolerance: float = MERGE_TOLERANCE):
    """Return (points, triangles) with the used points closer than tolerance × mean edge merged into one.

    Only points the triangles use take part, and exact copies are merged first (a file may carry
    thousands of unused or coincident points; pairing those would need memory quadratic in their number).
    """
    if len(triangles) == 0:
        return points, triangles
    p = points[triangles]
    mean_edge = np.linalg.norm(p - np.roll(p, -1, axis=1), axis=2).mean()
    used, local = np.unique(triangles, return_inverse=True)
    distinct, copy_of = np.unique(points[used], axis=0, return_inverse=True)
    pairs = cKDTree(distinct).query_pairs(tolerance * max(mean_edge, 1e-300), output_type="ndarray")
    label = np.arange(len(distinct))
    if len(pairs):
        import scipy.sparse as sp
        from scipy.sparse.csgraph import connected_components

        n = len(distinct)
        graph = sp.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
        _, label = connected_components(graph, directed=False)
    label = label[copy_of.reshape(-1)]
    first = np.full(label.max() + 1, len(points))
    np.minimum.at(first, label, used)  # each group is represented by its lowest point id
    return points, first[label][local.reshape(triangles.shape)]


def drop_unused_points(points: np.ndarray, triangles: np.ndarray):
    """Return (points, triangles) with points no triangle uses removed and ids renumbered."""
    used = np.zeros(len(points), dtype=bool)
    used[triangles.ravel()] = True
    new_id = np.cumsum(used) - 1
    return points[used], new_id[triangles]


def write_surface(path, surface: Surface) -> None:
    """Write `surface` atomically; entity ids go to cell data `CellEntityIds` where the format has it."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in WRITE_SUFFIXES:
        raise BadInputError(f"{path}: cannot write surfaces as '{suffix}'; use one of {', '.join(WRITE_SUFFIXES)}")
    with atomic_output(path) as tmp:
        if suffix == ".vtp":
            _write_vtp(tmp, surface)
        else:
            import meshio

            cell_data = {} if suffix == ".stl" else {"CellEntityIds": [surface.ids]}
            point_data = {} if suffix == ".stl" else dict(surface.point_data)
            fmt = {".stl": "stl", ".ply": "ply", ".vtu": "vtu"}[suffix]
            meshio.write(tmp, meshio.Mesh(surface.points, [("triangle", surface.triangles)],
                                          cell_data=cell_data, point_data=point_data),
                         file_format=fmt, **({"binary": True} if fmt == "stl" else {}))


def _write_vtp(path: Path, surface: Surface) -> None:
    import vtk
    from vtk.util.numpy_support import numpy_to_vtk, numpy_to_vtkIdTypeArray

    poly = vtk.vtkPolyData()
    pts = vtk.vtkPoints()
    pts.SetData(numpy_to_vtk(surface.points, deep=True))
    poly.SetPoints(pts)
    cells = vtk.vtkCellArray()
    offsets = numpy_to_vtkIdTypeArray(np.arange(0, 3 * surface.n_triangles + 1, 3, dtype=np.int64), deep=True)
    conn = numpy_to_vtkIdTypeArray(surface.triangles.ravel().astype(np.int64), deep=True)
    cells.SetData(offsets, conn)
    poly.SetPolys(cells)
    ids = numpy_to_vtk(surface.ids, deep=True)
    ids.SetName("CellEntityIds")
    poly.GetCellData().AddArray(ids)
    for name, values in surface.point_data.items():
        arr = numpy_to_vtk(np.ascontiguousarray(values), deep=True)
        arr.SetName(name)
        poly.GetPointData().AddArray(arr)
    writer = vtk.vtkXMLPolyDataWriter()
    writer.SetFileName(str(path))
    writer.SetInputData(poly)
    writer.SetDataModeToBinary()
    if not writer.Write():
        raise BadInputError(f"{path}: VTK could not write the file")
