"""svMultiPhysics' `mesh-complete` folder (SimVascular's layout), written with VTK's XML writers.

    DIR/mesh-complete/mesh-complete.mesh.vtu       the volume: tet10 (VTK 24) or tet4 (10), prisms split
    DIR/mesh-complete/mesh-complete.exterior.vt?   every boundary facet
    DIR/mesh-complete/walls_combined.vt?           the wall facets
    DIR/mesh-complete/mesh-surfaces/NAME.vt?       one file per boundary id: wall, inlet, outlet_1, ...

`.vtu` when the faces are quadratic (tri6, VTK 22: polydata cannot hold them), `.vtp` when they are linear
triangles. Arrays as svMultiPhysics reads them (Code/Source/solver/vtk_xml_parser.cpp, load_msh.cpp):
`GlobalNodeID` Int32 point data, 1-based, on the volume and on every face (a face point's id is the
volume point it copies); `GlobalElementID` Int32 cell data, 1-based, on the volume and on every face (a
face cell's id is the volume element that owns it). svMultiPhysics matches face points to volume points
by their coordinates printed to 16 significant digits (load_msh.cpp), so face coordinates are the
volume's float64 values copied, never recomputed. SimVascular's `ModelRegionID` (volume) and
`ModelFaceID` (faces: our boundary id) are added as Int32 cell data; the solver ignores them.

svMultiPhysics takes one element type per mesh and no quadratic prism, so a boundary layer is split
(`vascfem.highorder.prism_split.split_prisms`: 3 tets per prism, each certified det J > 0, quad cap
facets into 2 triangles; the wall and the volume are unchanged).

The folder is written whole into a hidden temporary folder beside it and renamed into place: on any
error nothing is left at the path; an existing folder there is replaced only when it is a mesh-complete
folder (it holds mesh-complete.mesh.vtu) or empty.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import vtk
from vtk.util.numpy_support import numpy_to_vtk, numpy_to_vtkIdTypeArray

from vascfem.base.atomic import TEMP_PREFIX, _running
from vascfem.errors import BadInputError
from vascfem.highorder.prism_split import split_prisms
from vascfem.model import WALL_ID, VolumeMesh, facet_names
from vascfem.base.node_order import to_format

FOLDER = "mesh-complete"
"""The name svMultiPhysics' examples and SimVascular give the folder (and the stem of its files)."""

VTK_TYPES = {"triangle": vtk.VTK_TRIANGLE, "triangle6": vtk.VTK_QUADRATIC_TRIANGLE,
             "tetra": vtk.VTK_TETRA, "tetra10": vtk.VTK_QUADRATIC_TETRA}

TET_FACES = np.array([(0, 1, 2), (0, 1, 3), (0, 2, 3), (1, 2, 3)])
"""Corner triples of a tet's faces (any order: only the sorted triple is matched)."""


def tetrahedral(mesh: VolumeMesh) -> VolumeMesh:
    """Return `mesh` with one cell type, tetra10 (order 2) or tetra (order 1): prisms split, quad facets cut."""
    if any(b.type.startswith("wedge") for b in mesh.cells) or any(b.type.startswith("quad") for b in mesh.facets):
        mesh = split_prisms(mesh)
    types = {b.type for b in mesh.cells}
    if len(types) != 1 or not types <= {"tetra", "tetra10"}:
        raise BadInputError(f"svMultiPhysics takes one element type per mesh, tetra or tetra10; this mesh has {sorted(types)}")
    return mesh


def owners(tets: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Return for each triangle (its first 3 columns: corner ids) the index of the tet that has it as a face."""
    n = np.int64(tets[:, :4].max() + 1)
    key = lambda t: (t[:, 0] * n + t[:, 1]) * n + t[:, 2]  # noqa: E731
    faces = np.sort(tets[:, TET_FACES], axis=2).reshape(-1, 3).astype(np.int64)
    face_keys = key(faces)
    order = np.argsort(face_keys)
    wanted = key(np.sort(triangles[:, :3], axis=1).astype(np.int64))
    pos = np.minimum(np.searchsorted(face_keys[order], wanted), len(order) - 1)
    found = order[pos]
    missing = np.flatnonzero(face_keys[found] != wanted)
    if len(missing):
        raise BadInputError(f"{len(missing)} boundary facets are not faces of the volume's tetrahedra "
                            f"(the first has corners {triangles[missing[0], :3].tolist()}); is the mesh conforming?")
    return found // len(TET_FACES)


def folder_contents(mesh: VolumeMesh, names: dict[int, str] | None = None) -> dict[str, dict]:
    """Return every file of the folder as arrays: relative path -> {points, cells (VTK order, local ids),
    type (VTK cell type), point_data, cell_data}. `names`: boundary id -> file stem (default: the mesh's)."""
    mesh = tetrahedral(mesh)
    if not mesh.facets:
        raise BadInputError("svMultiPhysics needs the boundary faces (wall, inlet, outlets) and this mesh has no "
                            "boundary facets; mesh the capped surface with vascfem mesh")
    block = mesh.cells[0]
    used, local = np.unique(block.data, return_inverse=True)
    tets = local.reshape(block.data.shape)
    points = mesh.points[used]
    global_node = np.arange(1, len(used) + 1, dtype=np.int32)
    renumber = np.full(len(mesh.points), -1, dtype=np.int64)
    renumber[used] = np.arange(len(used))
    names = names or facet_names(mesh)
    facets = [(b.type, renumber[b.data], b.tags) for b in mesh.facets]
    face_type = facets[0][0]
    ext = ".vtu" if face_type == "triangle6" else ".vtp"
    files = {f"{FOLDER}.mesh.vtu": {
        "points": points, "cells": to_format(tets, block.type, "vtk"), "type": VTK_TYPES[block.type],
        "point_data": {"GlobalNodeID": global_node},
        "cell_data": {"GlobalElementID": np.arange(1, len(tets) + 1, dtype=np.int32),
                      "ModelRegionID": block.tags.astype(np.int32)}}}
    triangles = np.concatenate([f[1] for f in facets])
    ids = np.concatenate([f[2] for f in facets]).astype(np.int32)
    owner = owners(tets, triangles).astype(np.int32) + 1

    def face_file(select):
        tri = triangles[select]
        nodes, tri_local = np.unique(tri, return_inverse=True)
        return {"points": points[nodes], "cells": to_format(tri_local.reshape(tri.shape), face_type, "vtk"),
                "type": VTK_TYPES[face_type], "point_data": {"GlobalNodeID": global_node[nodes]},
                "cell_data": {"GlobalElementID": owner[select], "ModelFaceID": ids[select]}}

    files[f"{FOLDER}.exterior{ext}"] = face_file(np.ones(len(ids), bool))
    files[f"walls_combined{ext}"] = face_file(ids == WALL_ID)
    for i in np.unique(ids):
        files[f"mesh-surfaces/{names[int(i)]}{ext}"] = face_file(ids == i)
    return files


def _dataset(item: dict):
    """Return the vtkUnstructuredGrid (or vtkPolyData for linear triangles) of one file's arrays."""
    cells = np.ascontiguousarray(item["cells"], dtype=np.int64)
    offsets = np.arange(0, cells.size + 1, cells.shape[1], dtype=np.int64)
    cell_array = vtk.vtkCellArray()
    cell_array.SetData(numpy_to_vtkIdTypeArray(offsets, deep=1), numpy_to_vtkIdTypeArray(cells.ravel(), deep=1))
    points = vtk.vtkPoints()
    points.SetData(numpy_to_vtk(np.ascontiguousarray(item["points"], dtype=np.float64), deep=1))
    if item["type"] == vtk.VTK_TRIANGLE:
        data = vtk.vtkPolyData()
        data.SetPolys(cell_array)
    else:
        data = vtk.vtkUnstructuredGrid()
        data.SetCells(item["type"], cell_array)
    data.SetPoints(points)
    for target, arrays in ((data.GetPointData(), item["point_data"]), (data.GetCellData(), item["cell_data"])):
        for name, values in arrays.items():
            arr = numpy_to_vtk(np.ascontiguousarray(values, dtype=np.int32), deep=1)
            arr.SetName(name)
            target.AddArray(arr)
    return data


def _write_file(path: Path, item: dict) -> None:
    data = _dataset(item)
    writer = vtk.vtkXMLPolyDataWriter() if isinstance(data, vtk.vtkPolyData) else vtk.vtkXMLUnstructuredGridWriter()
    writer.SetFileName(str(path))
    writer.SetInputData(data)
    writer.SetDataModeToAppended()
    writer.SetCompressorTypeToZLib()
    if not writer.Write():
        raise BadInputError(f"VTK could not write {path}; check free space and permissions")


def write(path, mesh: VolumeMesh, *, boundaries: dict | None = None) -> None:
    """Write `mesh` as svMultiPhysics' mesh-complete folder at `path` (a path named mesh-complete);
    file stems of the faces from `boundaries` (vascfem.boundaries metadata) or the mesh's facet names."""
    path = Path(path)
    if path.name != FOLDER:
        raise BadInputError(f"cannot write {path}: an svMultiPhysics folder must be named {FOLDER}; "
                            f"use {path.parent / FOLDER}")
    names = {b["id"]: b["name"] for b in boundaries["boundaries"]} if boundaries else None
    files = folder_contents(mesh, names)
    with atomic_folder(path) as tmp:
        (tmp / "mesh-surfaces").mkdir()
        for name, item in files.items():
            _write_file(tmp / name, item)


@contextmanager
def atomic_folder(path: Path):
    """Yield a hidden temporary folder beside `path` (`.mesh-complete.vascfem-PID-XXXX`); put it at `path`
    on success, replacing a previous mesh-complete folder there; on any error remove it."""
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise BadInputError(f"cannot write {path}: folder {parent} does not exist; create it or choose another path")
    if path.exists() and not (path.is_dir() and (not any(path.iterdir()) or (path / f"{FOLDER}.mesh.vtu").is_file())):
        raise BadInputError(f"cannot write {path}: it exists and is not an svMultiPhysics mesh-complete folder "
                            "(no mesh-complete.mesh.vtu in it); move it away or choose another folder")
    prefix = TEMP_PREFIX.format(stem=path.name)
    for stray in parent.glob(f"{prefix}*"):
        pid = stray.name[len(prefix):].split("-", 1)[0]
        if stray.is_dir() and pid.isdigit() and not _running(int(pid)):
            shutil.rmtree(stray, ignore_errors=True)
    tmp = Path(tempfile.mkdtemp(prefix=f"{prefix}{os.getpid()}-", dir=parent))
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o777 & ~umask)  # mkdtemp's 0700 would outlive the rename
    old = None
    try:
        yield tmp
        if path.exists():
            old = Path(tempfile.mkdtemp(prefix=f"{prefix}{os.getpid()}-old-", dir=parent))
            os.replace(path, old / FOLDER)
        try:
            os.replace(tmp, path)
        except BaseException:
            if old is not None:
                os.replace(old / FOLDER, path)
            raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
