"""Gmsh MSH 4.1 writer and reader, through Gmsh's own API (so Gmsh's file format is Gmsh's).

The internal node order is Gmsh's, so no permutation is applied. Each cell region id becomes one
discrete volume entity and one physical volume (tag = id, name = core / boundary_layer / ...);
each boundary id one discrete surface and one physical surface (wall, inlet, outlet_1, ...).
"""

from __future__ import annotations

from pathlib import Path

import gmsh
import numpy as np

from vascfem.atomic import atomic_output
from vascfem.elements import QUADRATIC
from vascfem.errors import BadInputError
from vascfem.model import CellBlock, VolumeMesh

from vascfem.names import cell_names, facet_names
from vascfem.volume.blocks import vertices_first
from vascfem.gmsh_session import gmsh_model, gmsh_options

GMSH_TYPES = {"triangle": 2, "quad": 3, "tetra": 4, "wedge": 6,
              "triangle6": 9, "quad9": 10, "tetra10": 11, "wedge18": 13}
"""meshio cell type name -> Gmsh element type id."""

MESHIO_TYPES = {v: k for k, v in GMSH_TYPES.items()}


def write(path, mesh: VolumeMesh, *, binary: bool = False) -> None:
    """Write `mesh` as Gmsh MSH 4.1 (ASCII, or binary if `binary`), physical groups named."""
    blocks = mesh.cells + mesh.facets
    if any((b.tags <= 0).any() for b in blocks):
        raise BadInputError(f"cannot write {path}: Gmsh physical groups need ids > 0; "
                            "give every cell a region id and every facet a boundary id >= 1")
    options = {"Mesh.MshFileVersion": 4.1, "Mesh.Binary": int(binary), "Mesh.SaveAll": 0}
    with atomic_output(path) as tmp, gmsh_model("vascfem_export"), gmsh_options(**options):
        regions, boundaries = cell_names(mesh), facet_names(mesh)
        volume_of = {rid: k for k, rid in enumerate(regions, 1)}
        surface_of = {fid: k for k, fid in enumerate(boundaries, 1)}
        for k in volume_of.values():
            gmsh.model.addDiscreteEntity(3, k)
        for k in surface_of.values():
            gmsh.model.addDiscreteEntity(2, k)
        gmsh.model.mesh.addNodes(3, 1, np.arange(1, len(mesh.points) + 1), mesh.points.ravel())
        next_tag = 1
        for dim, entity_of, group in ((3, volume_of, mesh.cells), (2, surface_of, mesh.facets)):
            for b in group:
                for tag, entity in entity_of.items():
                    sel = b.tags == tag
                    n = int(sel.sum())
                    if n:
                        gmsh.model.mesh.addElementsByType(entity, GMSH_TYPES[b.type],
                                                          np.arange(next_tag, next_tag + n),
                                                          (b.data[sel] + 1).ravel())
                        next_tag += n
        for tag, name in regions.items():
            gmsh.model.addPhysicalGroup(3, [volume_of[tag]], tag, name)
        for tag, name in boundaries.items():
            gmsh.model.addPhysicalGroup(2, [surface_of[tag]], tag, name)
        gmsh.write(str(tmp))


def read(path) -> VolumeMesh:
    """Return the volume mesh in a .msh file (any version Gmsh reads), corner vertices first.

    Cells and facets take the tag of their entity's first physical group (the entity tag when it
    has none); names come from the physical names."""
    if not Path(path).is_file():
        raise BadInputError(f"cannot read {path}: no such file")
    with gmsh_model("vascfem_import"):
        try:
            gmsh.merge(str(path))
        except Exception as exc:
            raise BadInputError(f"cannot read {path} with Gmsh: {exc}") from exc
        node_tags, coords, _ = gmsh.model.mesh.getNodes()
        row = np.zeros(int(node_tags.max()) + 1, np.int64)
        row[node_tags] = np.arange(len(node_tags))
        points = coords.reshape(-1, 3)
        groups, names = [], []
        for dim in (3, 2):
            found: dict[str, list] = {}
            named: dict[int, str] = {}
            for _, entity in gmsh.model.getEntities(dim):
                physical = gmsh.model.getPhysicalGroupsForEntity(dim, entity)
                tag = int(physical[0]) if len(physical) else entity
                if len(physical):
                    named[tag] = gmsh.model.getPhysicalName(dim, tag) or named.get(tag, "")
                types, _, nodes = gmsh.model.mesh.getElements(dim, entity)
                for t, n in zip(types, nodes):
                    if t not in MESHIO_TYPES:
                        continue
                    data = row[np.asarray(n, np.int64)].reshape(-1, gmsh.model.mesh.getElementProperties(t)[3])
                    found.setdefault(MESHIO_TYPES[t], []).append((data, np.full(len(data), tag)))
            groups.append([CellBlock(k, np.concatenate([d for d, _ in v]), np.concatenate([t for _, t in v]))
                           for k, v in found.items()])
            names.append({k: v for k, v in named.items() if v})
    if not groups[0]:
        raise BadInputError(f"{path} holds no volume cells (tetra/wedge, linear or quadratic)")
    points, (cells, facets), n_vertices = vertices_first(points, groups)
    order = 2 if any(b.type in QUADRATIC.values() for b in cells) else 1
    return VolumeMesh(points, cells, facets, order=order, n_vertices=n_vertices,
                      facet_names=names[1], cell_names=names[0])
