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
areas, centroids, normals, flow splits) and the stage log (if given) are JSON in attributes of the
.h5 root and, in the one-file layout, in <Information> elements of the Domain.

Layouts (option `layout`):
- "one" (default): NAME.xdmf holds both grids, NAME.h5 their data; one `XDMFFile` gives DOLFINx
  `read_mesh(name="mesh")` and `read_meshtags(mesh, name="facet_tags")`.
- "split": NAME.xdmf (grid "mesh", data in NAME.h5) and NAME_facets.xdmf (grid "facet_tags", data
  in NAME_facets.h5, the points repeated), the two-file layout of meshio-based FEniCS scripts.
  meshio 5.3.5 reads an XDMF file only when its Domain holds exactly one element, a Grid, so each
  Domain holds its Grid alone; the names go in the Grid as meshio's field data (an <Information>
  of <map key="wall" dim="2">1</map> entries), the rest stays in the .h5 attributes. Each file
  has its own .h5 because DOLFINx reads the datasets of X.xdmf from X.h5 whatever file its
  DataItems name (XDMFFile opens `get_hdf5_filename(X.xdmf)`, then reads only the dataset path).

HDF5 datasets: /mesh/geometry (n, 3) float64, /mesh/topology, /mesh/cell_tags,
/facets/topology, /facets/facet_tags (split: /mesh/geometry and /facets/... in NAME_facets.h5).
"""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Callable, NamedTuple
from xml.sax.saxutils import escape

import h5py
import numpy as np

from vascfem.base.atomic import atomic_output
from vascfem.boundaries import mesh_boundaries
from vascfem.elements import N_NODES, QUADRATIC
from vascfem.errors import BadInputError
from vascfem.base.jit import kernel
from vascfem.model import CellBlock, VolumeMesh, cell_names, facet_names

from vascfem.highorder import prism_split
from vascfem.volume.blocks import merge_by_type, vertices_first
from vascfem.base.node_order import from_format, to_format
from exporters.rows import write_flat, write_rows

XDMF_NAMES = {"tetra": "Tetrahedron", "tetra10": "Tetrahedron_10", "triangle": "Triangle",
              "triangle6": "Triangle_6"}
"""meshio cell type -> XDMF TopologyType (one type per grid, fenics profile)."""

XDMF_CODES = {"triangle": 4, "quad": 5, "tetra": 6, "wedge": 8,
              "triangle6": 36, "quad9": 35, "tetra10": 38, "wedge18": 41}
"""meshio cell type -> XDMF Mixed topology code (hybrid profile)."""

PROFILES = ("fenics", "hybrid")

LAYOUTS = ("one", "split")

FACETS_SUFFIX = "_facets"
"""The split layout's facet file: NAME_facets.xdmf beside NAME.xdmf."""


def facets_path(path) -> Path:
    """Return the facet-tag file of the split layout beside `path` (NAME.xdmf -> NAME_facets.xdmf)."""
    path = Path(path)
    return path.with_name(path.stem + FACETS_SUFFIX + path.suffix)


def _merged(blocks: list[CellBlock]) -> CellBlock:
    """Return one block of all cells of a single type (fenics profile), or raise."""
    merged = blocks if len(blocks) == 1 else merge_by_type(blocks)
    if len(merged) != 1:
        raise BadInputError(f"the fenics XDMF profile needs one cell type per grid, got "
                            f"{[b.type for b in merged]}; use split_prisms=True or profile='hybrid'")
    return merged[0]


class Topology(NamedTuple):
    """A grid's topology table, written piece by piece (`exporters.rows`): its shape, and its rows as
    `exporters.rows.write_flat` pieces (one table, or the Mixed [code, nodes...] rows of each block)."""

    shape: tuple[int, ...]
    pieces: list[tuple[int, int, Callable[[int, int], np.ndarray]]]

    def write(self, h5, path: str) -> None:
        if len(self.shape) == 2:
            (_, _, rows), = self.pieces
            write_rows(h5, path, self.shape, np.int64, rows)
        else:
            write_flat(h5, path, np.int64, self.pieces)


def _uniform(b: CellBlock) -> Topology:
    """Return the (cells, nodes) topology of one block in VTK order."""
    return Topology(b.data.shape, [(len(b.data), b.data.shape[1],
                                    lambda i, j: to_format(b.data[i:j], b.type, "vtk"))])


def _mixed(blocks: list[CellBlock]) -> tuple[Topology, int, np.ndarray]:
    """Return (flat Mixed topology [code, nodes...]*, number of cells, tags) in VTK order."""
    def rows(b):
        return lambda i, j: np.hstack([np.full((j - i, 1), XDMF_CODES[b.type]), to_format(b.data[i:j], b.type, "vtk")])

    pieces = [(len(b.data), 1 + b.data.shape[1], rows(b)) for b in blocks]
    return (Topology((sum(n * w for n, w, _ in pieces),), pieces), sum(len(b.data) for b in blocks),
            np.concatenate([b.tags for b in blocks]))


def _grid(domain, name, h5name, n_points, topology_attrib, topology_path, topology_shape, tags_path, n_cells):
    """Append a uniform Grid (topology, the shared geometry, one cell attribute) to `domain`; return it."""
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
    return grid


def _meshio_names(grid, names: dict[int, str], dim: int) -> None:
    """Append the names to `grid` as meshio's XDMF field data ({name: [id, dim]}, as from Gmsh)."""
    entries = "".join(f'<map key="{escape(v, {chr(34): "&quot;"})}" dim="{dim}">{k}</map>' for k, v in names.items())
    ET.SubElement(grid, "Information", Name="Information", Value=str(len(names))).text = f"<main>{entries}</main>"


def _topologies(mesh: VolumeMesh, profile: str) -> dict[str, tuple]:
    """Return {"mesh" | "facets": (topology array, Topology attributes, tags)} in VTK order."""
    out = {}
    for group, blocks in (("mesh", mesh.cells), ("facets", mesh.facets)):
        if profile == "fenics":
            b = _merged(blocks)
            topology = _uniform(b)
            attrib = {"TopologyType": XDMF_NAMES[b.type], "NumberOfElements": str(len(b.data)),
                      "NodesPerElement": str(N_NODES[b.type])}
            tags = b.tags
        else:
            topology, n_cells, tags = _mixed(blocks)
            attrib = {"TopologyType": "Mixed", "NumberOfElements": str(n_cells)}
        out[group] = (topology, attrib, tags.astype(np.int32))
    return out


def _write_file(tmp: Path, final: Path, mesh: VolumeMesh, topologies: dict, groups, info: dict, log, one: bool):
    """Write the .xdmf `tmp` and its .h5 (named after `final`) with the grids of `groups`
    ("mesh" -> grid "mesh", "facets" -> grid "facet_tags"); the info as Domain <Information>
    when `one` (one-file layout), else the names as meshio field data in each Grid."""
    h5name = final.with_suffix(".h5").name
    root = ET.Element("Xdmf", Version="3.0")
    domain = ET.SubElement(root, "Domain")
    with h5py.File(tmp.with_suffix(".h5"), "w") as h5:
        h5["/mesh/geometry"] = mesh.points
        for group in groups:
            topology, attrib, tags = topologies[group]
            grid_name, tags_name = ("mesh", "cell_tags") if group == "mesh" else ("facet_tags", "facet_tags")
            topology.write(h5, f"/{group}/topology")
            h5[f"/{group}/{tags_name}"] = tags
            grid = _grid(domain, grid_name, h5name, len(mesh.points), attrib, f"/{group}/topology",
                         topology.shape, f"/{group}/{tags_name}", len(tags))
            if not one:
                _meshio_names(grid, info["cell_names"] if group == "mesh" else info["facet_names"],
                              3 if group == "mesh" else 2)
        for key, value in info.items():
            h5.attrs[key] = json.dumps(value)
        if log is not None:
            h5.attrs["stage_log"] = json.dumps(log, default=str)
    if one:
        for key, value in info.items():
            ET.SubElement(domain, "Information", Name=key, Value=json.dumps(value))
        if log is not None:
            ET.SubElement(domain, "Information", Name="stage_log").text = json.dumps(log, default=str)
    ET.indent(root)
    tmp.write_text('<?xml version="1.0"?>\n' + ET.tostring(root, encoding="unicode") + "\n")


def write(path, mesh: VolumeMesh, *, profile: str | None = None, split_prisms: bool = False, layout: str = "one",
          log=None, boundaries=None) -> None:
    """Write `mesh` as .xdmf + .h5 in the "fenics" or "hybrid" profile and the "one" or "split"
    layout (see the module doc), with the `boundaries` metadata (default `mesh_boundaries(mesh)`,
    taken before any prism split). Split: on any failure neither file pair is left."""
    path = Path(path)
    if layout not in LAYOUTS:
        raise BadInputError(f"unknown XDMF layout {layout!r}; choose one of {LAYOUTS}")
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
    info = {"facet_names": facet_names(mesh), "cell_names": cell_names(mesh), "n_vertices": mesh.n_vertices,
            "order": mesh.order, "profile": profile, "node_order": "vtk",
            "boundaries": boundaries}
    topologies = _topologies(mesh, profile)
    if layout == "one":
        with atomic_output(path, extra_suffixes=(".h5",)) as tmp:
            _write_file(tmp, path, mesh, topologies, ("mesh", "facets"), info, log, one=True)
        return
    facets, facets_written = facets_path(path), False
    try:
        with atomic_output(path, extra_suffixes=(".h5",)) as tmp:
            with atomic_output(facets, extra_suffixes=(".h5",)) as facets_tmp:
                _write_file(tmp, path, mesh, topologies, ("mesh",), info, log, one=False)
                _write_file(facets_tmp, facets, mesh, topologies, ("facets",), info, None, one=False)
            facets_written = True
    except BaseException:
        if facets_written:
            for stray in (facets, facets.with_suffix(".h5")):
                stray.unlink(missing_ok=True)
        raise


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


def _h5_info(grid, folder: Path) -> dict:
    """Return our metadata (names, n_vertices) from the attributes of the .h5 root that a Grid's
    geometry names (where the split layout keeps it); {} for an XDMF of another tool."""
    item = grid.find("Geometry").find("DataItem")
    if item.get("Format") != "HDF":
        return {}
    with h5py.File(folder / item.text.strip().split(":", 1)[0], "r") as h5:
        return {k: json.loads(h5.attrs[k]) for k in ("facet_names", "cell_names", "n_vertices") if k in h5.attrs}


def read(path) -> VolumeMesh:
    """Return the volume mesh of an .xdmf we wrote (either profile, either layout: the split
    layout's facets are read from NAME_facets.xdmf beside), or of any XDMF with a grid "mesh"
    (and optionally "facet_tags") in the cell types we write."""
    path = Path(path)
    if not path.is_file():
        raise BadInputError(f"cannot read {path}: no such file")
    try:
        domain = ET.parse(path).getroot().find("Domain")
        grids = {g.get("Name"): g for g in domain.findall("Grid")}
        if "mesh" not in grids and path.stem.endswith(FACETS_SUFFIX):
            raise BadInputError(f"{path} holds only the facet tags of a split XDMF; read "
                                f"{path.with_name(path.stem[:-len(FACETS_SUFFIX)] + path.suffix)} instead")
        info = {i.get("Name"): json.loads(i.get("Value")) for i in domain.findall("Information") if i.get("Value")}
        if not info:
            info = _h5_info(grids["mesh"], path.parent)
        points = _data(grids["mesh"].find("Geometry").find("DataItem"), path.parent).reshape(-1, 3)
        cells = _blocks(grids["mesh"], path.parent)
        facets = []
        if "facet_tags" in grids:
            facets = _blocks(grids["facet_tags"], path.parent)
        elif facets_path(path).is_file():
            facet_grids = ET.parse(facets_path(path)).getroot().find("Domain").findall("Grid")
            facets = _blocks(next(g for g in facet_grids if g.get("Name") == "facet_tags"), path.parent)
    except (ET.ParseError, KeyError, OSError, AttributeError, StopIteration) as exc:
        raise BadInputError(f"cannot read {path} as XDMF with a grid named 'mesh': {exc!r}") from exc
    order = 2 if any(b.type in QUADRATIC.values() for b in cells) else 1
    n_vertices = info.get("n_vertices")
    if n_vertices is None:
        points, (cells, facets), n_vertices = vertices_first(points, [cells, facets])
    names = [{int(k): v for k, v in info.get(key, {}).items()} for key in ("facet_names", "cell_names")]
    return VolumeMesh(points.astype(np.float64), cells, facets, order=order, n_vertices=int(n_vertices),
                      facet_names=names[0], cell_names=names[1] or {1: "core", 2: "boundary_layer"})
