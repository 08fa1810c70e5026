"""XDMF 3 writer and reader; heavy data in an .h5 beside the .xdmf (h5py), written atomically together.

Profiles (option `profile`):
- "fenics": one cell type per grid, as DOLFINx's XDMFFile reads it. Grid "mesh": `Tetrahedron_10`
  (or `Tetrahedron`) in VTK node order with a cell attribute "cell_tags" (region ids); grid
  "facet_tags": `Triangle_6` (or `Triangle`) boundary facets on the same geometry with the cell
  attribute "facet_tags" (boundary ids), so `read_meshtags(mesh, name="facet_tags")` works. A mesh
  with wedges is refused unless `split_prisms=True` (`vascfem.highorder.prism_split`: exact boundary).
- "hybrid": `Mixed` topologies for ParaView: tet10 + wedge18 (XDMF codes 38, 41) in grid "mesh",
  tri6 + quad9 (36, 35) in grid "facet_tags" (linear: 6, 8 / 4, 5).
Default "fenics"; a mesh with wedges is then refused (the message names split_prisms=True and
profile='hybrid'), never silently changed. Id names, the boundary metadata (`vascfem.boundaries`:
areas, centroids, normals, flow splits) and the stage log (if given) are JSON in <Information>
elements of the Domain and in attributes of the .h5 root.

HDF5 datasets: /mesh/geometry (n, 3) float64, /mesh/topology, /mesh/cell_tags,
/facets/topology, /facets/facet_tags.
"""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from pathlib import Path

import h5py
import numpy as np

from vascfem.atomic import atomic_output
from vascfem.boundaries import mesh_boundaries
from vascfem.elements import N_NODES, QUADRATIC
from vascfem.errors import BadInputError
from vascfem.jit import kernel
from vascfem.model import CellBlock, VolumeMesh

from vascfem.highorder import prism_split
from vascfem.volume.blocks import merge_by_type, vertices_first
from vascfem.names import cell_names, facet_names
from vascfem.node_order import from_format, to_format

XDMF_NAMES = {"tetra": "Tetrahedron", "tetra10": "Tetrahedron_10", "triangle": "Triangle",
              "triangle6": "Triangle_6"}
"""meshio cell type -> XDMF TopologyType (one type per grid, fenics profile)."""

XDMF_CODES = {"triangle": 4, "quad": 5, "tetra": 6, "wedge": 8,
              "triangle6": 36, "quad9": 35, "tetra10": 38, "wedge18": 41}
"""meshio cell type -> XDMF Mixed topology code (hybrid profile)."""

PROFILES = ("fenics", "hybrid")


def _merged(blocks: list[CellBlock]) -> CellBlock:
    """Return one block of all cells of a single type (fenics profile), or raise."""
    merged = merge_by_type(blocks)
    if len(merged) != 1:
        raise BadInputError(f"the fenics XDMF profile needs one cell type per grid, got "
                            f"{[b.type for b in merged]}; use split_prisms=True or profile='hybrid'")
    return merged[0]


def _mixed(blocks: list[CellBlock]) -> tuple[np.ndarray, int, np.ndarray]:
    """Return (flat Mixed topology [code, nodes...]*, number of cells, tags) in VTK order."""
    parts = [np.hstack([np.full((len(b.data), 1), XDMF_CODES[b.type]), to_format(b.data, b.type, "vtk")]).ravel()
             for b in blocks]
    return np.concatenate(parts), sum(len(b.data) for b in blocks), np.concatenate([b.tags for b in blocks])


def _grid(domain, name, h5name, n_points, topology_attrib, topology_path, topology_shape, tags_path, n_cells):
    """Append a uniform Grid (topology, the shared geometry, one cell attribute) to `domain`."""
    grid = ET.SubElement(domain, "Grid", Name=name, GridType="Uniform")
    topo = ET.SubElement(grid, "Topology", **topology_attrib)
    ET.SubElement(topo, "DataItem", Dimensions=" ".join(map(str, topology_shape)), NumberType="Int",
                  Precision="8", Format="HDF").text = f"{h5name}:{topology_path}"
    geo = ET.SubElement(grid, "Geometry", GeometryType="XYZ")
    ET.SubElement(geo, "DataItem", Dimensions=f"{n_points} 3", NumberType="Float", Precision="8",
                  Format="HDF").text = f"{h5name}:/mesh/geometry"
    attr = ET.SubElement(grid, "Attribute", Name=tags_path.rsplit("/", 1)[1], AttributeType="Scalar", Center="Cell")
    ET.SubElement(attr, "DataItem", Dimensions=str(n_cells), NumberType="Int", Precision="4",
                  Format="HDF").text = f"{h5name}:{tags_path}"


def write(path, mesh: VolumeMesh, *, profile: str | None = None, split_prisms: bool = False, log=None,
          boundaries=None) -> None:
    """Write `mesh` as .xdmf + .h5 in the "fenics" or "hybrid" profile (see the module doc), with the
    `boundaries` metadata (default `mesh_boundaries(mesh)`, taken before any prism split)."""
    path = Path(path)
    boundaries = boundaries if boundaries is not None else mesh_boundaries(mesh)
    has_wedges = any(b.type in ("wedge", "wedge18") for b in mesh.cells)
    if profile not in (None,) + PROFILES:
        raise BadInputError(f"unknown XDMF profile {profile!r}; choose one of {PROFILES}")
    if profile is None and has_wedges and not split_prisms:
        raise BadInputError(
            f"{path}: the mesh has prism (wedge) cells, which DOLFINx cannot read from XDMF; pass "
            "split_prisms=True (all-tetrahedral FEniCS file, prisms cut into 3 tets each) or "
            "profile='hybrid' (Mixed tet + wedge for ParaView), or write a .msh")
    profile = profile or "fenics"
    if profile == "fenics" and has_wedges:
        if not split_prisms:
            raise BadInputError(f"{path}: profile='fenics' needs an all-tetrahedral mesh; pass split_prisms=True")
        mesh = prism_split.split_prisms(mesh)
    h5name = path.with_suffix(".h5").name
    root = ET.Element("Xdmf", Version="3.0")
    domain = ET.SubElement(root, "Domain")
    info = {"facet_names": facet_names(mesh), "cell_names": cell_names(mesh), "n_vertices": mesh.n_vertices,
            "order": mesh.order, "profile": profile, "node_order": "vtk",
            "boundaries": boundaries}
    with atomic_output(path, extra_suffixes=(".h5",)) as tmp:
        with h5py.File(tmp.with_suffix(".h5"), "w") as h5:
            h5["/mesh/geometry"] = mesh.points
            for group, name, blocks in (("mesh", "cell_tags", mesh.cells), ("facets", "facet_tags", mesh.facets)):
                grid_name = "mesh" if group == "mesh" else "facet_tags"
                if profile == "fenics":
                    b = _merged(blocks)
                    topology = to_format(b.data, b.type, "vtk")
                    attrib = {"TopologyType": XDMF_NAMES[b.type], "NumberOfElements": str(len(topology)),
                              "NodesPerElement": str(N_NODES[b.type])}
                    n_cells, tags = len(topology), b.tags
                else:
                    topology, n_cells, tags = _mixed(blocks)
                    attrib = {"TopologyType": "Mixed", "NumberOfElements": str(n_cells)}
                h5[f"/{group}/topology"] = topology.astype(np.int64)
                h5[f"/{group}/{name}"] = tags.astype(np.int32)
                _grid(domain, grid_name, h5name, len(mesh.points), attrib, f"/{group}/topology",
                      topology.shape, f"/{group}/{name}", n_cells)
            for key, value in info.items():
                h5.attrs[key] = json.dumps(value)
            if log is not None:
                h5.attrs["stage_log"] = json.dumps(log, default=str)
        for key, value in info.items():
            ET.SubElement(domain, "Information", Name=key, Value=json.dumps(value))
        if log is not None:
            ET.SubElement(domain, "Information", Name="stage_log").text = json.dumps(log, default=str)
        ET.indent(root)
        tmp.write_text('<?xml version="1.0"?>\n' + ET.tostring(root, encoding="unicode") + "\n")


@kernel()
def _mixed_starts(flat: np.ndarray, nodes_of_code: np.ndarray) -> np.ndarray:
    """Return the start of each record [code, nodes...] of a flat XDMF Mixed topology (a sequential
    walk: each record's length depends on its code)."""
    starts = np.empty(len(flat), np.int64)
    i, k = 0, 0
    while i < len(flat):
        starts[k] = i
        i += 1 + nodes_of_code[min(flat[i], len(nodes_of_code) - 1)]
        k += 1
    return starts[:k]


def _data(item, folder: Path) -> np.ndarray:
    """Return the array of an XDMF DataItem (Format HDF "file.h5:/path", or XML text)."""
    text = item.text.strip()
    if item.get("Format", "XML") != "HDF":
        return np.array(text.split(), dtype=float if item.get("NumberType") == "Float" else np.int64)
    file, dataset = text.split(":", 1)
    with h5py.File(folder / file, "r") as h5:
        return h5[dataset][()]


def _blocks(grid, folder: Path) -> list[CellBlock]:
    """Return the cell blocks (internal order, tags from the grid's first Attribute) of a Grid."""
    topology = grid.find("Topology")
    flat = _data(topology.find("DataItem"), folder)
    tags = _data(grid.find("Attribute").find("DataItem"), folder).astype(np.int32).ravel()
    kind = topology.get("TopologyType")
    if kind != "Mixed":
        names = {v: k for k, v in XDMF_NAMES.items()}
        if kind not in names:
            raise BadInputError(f"XDMF topology {kind!r} is not one we read ({sorted(names)} or Mixed)")
        data = flat.reshape(len(tags), N_NODES[names[kind]])
        return [CellBlock(names[kind], from_format(data, names[kind], "vtk"), tags)]
    types = {v: k for k, v in XDMF_CODES.items()}
    nodes_of_code = np.zeros(max(types) + 1, np.int64)
    nodes_of_code[list(types)] = [N_NODES[t] for t in types.values()]
    flat = flat.astype(np.int64).ravel()
    starts = _mixed_starts(flat, nodes_of_code)
    codes = flat[starts]
    if (nodes_of_code[np.minimum(codes, len(nodes_of_code) - 1)] == 0).any() or codes.max() >= len(nodes_of_code):
        raise BadInputError(f"XDMF Mixed topology with cell codes {sorted(set(codes.tolist()) - set(types))} "
                            f"that we do not read (we read {sorted(types)})")
    out = []
    for code in np.unique(codes):
        kind = types[int(code)]
        sel = codes == code
        data = flat[starts[sel][:, None] + 1 + np.arange(N_NODES[kind])]
        out.append(CellBlock(kind, from_format(data, kind, "vtk"), tags[sel]))
    return out


def read(path) -> VolumeMesh:
    """Return the volume mesh of an .xdmf we wrote (either profile), or of any XDMF with a grid
    "mesh" (and optionally "facet_tags") in the cell types we write."""
    path = Path(path)
    if not path.is_file():
        raise BadInputError(f"cannot read {path}: no such file")
    try:
        domain = ET.parse(path).getroot().find("Domain")
        grids = {g.get("Name"): g for g in domain.findall("Grid")}
        info = {i.get("Name"): json.loads(i.get("Value")) for i in domain.findall("Information") if i.get("Value")}
        points = _data(grids["mesh"].find("Geometry").find("DataItem"), path.parent).reshape(-1, 3)
        cells = _blocks(grids["mesh"], path.parent)
        facets = _blocks(grids["facet_tags"], path.parent) if "facet_tags" in grids else []
    except (ET.ParseError, KeyError, OSError, AttributeError) as exc:
        raise BadInputError(f"cannot read {path} as XDMF with a grid named 'mesh': {exc!r}") from exc
    order = 2 if any(b.type in QUADRATIC.values() for b in cells) else 1
    n_vertices = info.get("n_vertices")
    if n_vertices is None:
        points, (cells, facets), n_vertices = vertices_first(points, [cells, facets])
    names = [{int(k): v for k, v in info.get(key, {}).items()} for key in ("facet_names", "cell_names")]
    return VolumeMesh(points.astype(np.float64), cells, facets, order=order, n_vertices=int(n_vertices),
                      facet_names=names[0], cell_names=names[1] or {1: "core", 2: "boundary_layer"})
