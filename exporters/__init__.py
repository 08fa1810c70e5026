"""Solver exports: one folder per format, chosen by the output suffix from one registry.

    write("out.msh", mesh)                      Gmsh MSH 4.1 (binary=True for binary; version="2.2": MSH 2.2 ASCII)
    write("out.xdmf", mesh, split_prisms=True)  XDMF + .h5, FEniCS profile (or profile="hybrid");
                                                layout="split": out.xdmf + out_facets.xdmf, as meshio reads them
    write("out.h5", mesh, log=model.log)        native HDF5 layout (README)
    write("out.vtu", mesh)                      VTU with CellEntityIds
    write("out.vtkhdf", mesh)                   VTKHDF (VTK's HDF5 layout), profile "fenics" (DOLFINx) or "hybrid" (the .vtu's grid)
    write("DIR/mesh-complete", mesh)            svMultiPhysics mesh-complete folder (tets; the layer split)
    write_model("out.msh", model)               a MeshModel's volume, its stage log, and NAME.boundaries.json beside
    read("out.msh" | ".xdmf" | ".h5" | ".vtu" | ".vtkhdf")  back to a VolumeMesh (corner vertices first)

Every write is atomic (vascfem.base.atomic): on any error nothing is left at the path.
"""

from __future__ import annotations

import dataclasses
import importlib
import inspect
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from vascfem.boundaries import model_boundaries, sidecar_path, write_boundaries
from vascfem.errors import BadInputError
from vascfem.model import VolumeMesh


@dataclass(frozen=True)
class Format:
    """A file format: its writer, its reader (None if we do not read it back) and a description.
    A writer or reader named "package.function" is imported from `exporters` when it is first used:
    vtk and h5py (4 of the 6 s of `import exporters` at load 7) load only for the formats that need them."""

    write: Callable | str
    read: Callable | str | None
    description: str


FORMATS = {
    ".msh": Format("gmsh.write", "gmsh.read", "Gmsh MSH 4.1 or 2.2, physical groups named (options binary, version)"),
    ".xdmf": Format("xdmf.write", "xdmf.read", "XDMF 3 + .h5 (options profile='fenics'|'hybrid', split_prisms, layout='one'|'split')"),
    ".h5": Format("hdf5.write", "hdf5.read", "native HDF5 layout, P1 subset, units, stage log (option units)"),
    ".vtu": Format("vtu.write", "vtu.read", "VTK unstructured grid with CellEntityIds (option binary)"),
    ".vtkhdf": Format("vtkhdf.write", "vtkhdf.read",
                      "VTKHDF unstructured grid (VTK's HDF5 layout) (option profile='fenics'|'hybrid')"),
    "mesh-complete": Format("svmp.write", None, "svMultiPhysics mesh-complete folder: tet4/tet10 .vtu (prisms split), "
                            "a file per face, Int32 GlobalNodeID/GlobalElementID"),
}
"""Output suffix (or, for a folder format, the folder's name) -> format: the one registry."""


def _function(f: Callable | str) -> Callable:
    """Return a Format's writer or reader, importing it from its "package.function" name."""
    if not isinstance(f, str):
        return f
    package, name = f.rsplit(".", 1)
    return getattr(importlib.import_module(f"exporters.{package}"), name)


def _key(path) -> str:
    """Return the registry key of a path: the name of a folder format (mesh-complete), else its suffix."""
    return Path(path).name if Path(path).name in FORMATS else Path(path).suffix.lower()


def _format(path, action: str) -> Format:
    suffix = _key(path)
    if suffix not in FORMATS or (action == "read" and FORMATS[suffix].read is None):
        known = [s for s, f in FORMATS.items() if action == "write" or f.read]
        raise BadInputError(f"cannot {action} {path}: unknown mesh suffix {suffix or '(none)'!r}; "
                            f"use one of {', '.join(known)}")
    return FORMATS[suffix]


def _plain_log(log):
    """Return the stage log as JSON-ready dicts (StageRecord dataclasses are converted)."""
    return [dataclasses.asdict(r) if dataclasses.is_dataclass(r) else r for r in log]


def _parameters(path):
    """Return the parameters of the writer of `path`'s format."""
    return inspect.signature(_function(_format(path, "write").write)).parameters


def write(path, mesh: VolumeMesh, log=None, boundaries=None, **options) -> None:
    """Write `mesh` to `path` in the format named by its suffix; `log` (the stage log) and
    `boundaries` (`vascfem.boundaries` metadata; by default the writer computes it from the mesh) are stored where
    the format has room for them (log: .h5, .xdmf, .vtu, .vtkhdf; boundaries: .h5, .xdmf, .vtkhdf)."""
    writer = _function(_format(path, "write").write)
    accepted = _parameters(path)
    unknown = sorted(set(options) - set(accepted) - {"log", "boundaries"})
    if unknown:
        allowed = [p for p in accepted if p not in ("path", "mesh", "log", "boundaries")]
        raise BadInputError(f"option {', '.join(unknown)} does not apply to {_key(path)} output; "
                            f"its options are: {', '.join(allowed) or 'none'}")
    if "log" in accepted and log is not None:
        options["log"] = _plain_log(log)
    if "boundaries" in accepted and boundaries is not None:
        options["boundaries"] = boundaries
    writer(path, mesh, **options)


def write_model(path, model, boundaries: dict | None = None, probes: int = 0, **options) -> dict:
    """Write a MeshModel's volume mesh with its stage log (`write(path, model.volume, log=model.log)`)
    and its boundary metadata beside it as NAME.boundaries.json (`boundaries`, or
    `model_boundaries(model, probes)` when None); return that metadata. On failure neither file is left.

    A format that stores no metadata in its file (.msh, .vtu) is written while a second
    thread integrates the metadata (its facets only; numpy releases the GIL), the JSON then."""
    if model.volume is None:
        raise BadInputError("the model has no volume mesh yet; run vascfem.mesh_vessel or the volume stage first")
    sidecar = sidecar_path(path)
    if boundaries is None and "boundaries" not in _parameters(path):
        with ThreadPoolExecutor(1, thread_name_prefix="boundaries") as pool:
            metadata = pool.submit(model_boundaries, model, probes)
            write(path, model.volume, log=model.log, **options)
            try:
                write_boundaries(sidecar, metadata.result())
            except BaseException:
                Path(path).unlink()
                raise
        return metadata.result()
    metadata = boundaries if boundaries is not None else model_boundaries(model, probes)
    write_boundaries(sidecar, metadata)
    try:
        write(path, model.volume, log=model.log, boundaries=metadata, **options)
    except BaseException:
        sidecar.unlink(missing_ok=True)
        raise
    return metadata


def read(path) -> VolumeMesh:
    """Return the VolumeMesh in a .msh (any Gmsh mesh), .xdmf (grid "mesh" + "facet_tags"), .vtu
    or native .h5 file."""
    return _function(_format(path, "read").read)(path)
