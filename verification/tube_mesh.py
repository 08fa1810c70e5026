"""A quadratic straight-tube mesh with exactly known geometry, for the exporter and Stokes checks.

The core is Gmsh's tet10 mesh of an OCC cylinder of radius R - T (`setOrder(2)` puts the lateral
edge nodes on the cylinder); the boundary layer is `n_layers` wedge18 rings grown radially from
the core's lateral tri6 faces to the wall at radius R: every wedge18 node is a lateral tri6 node
scaled to a radius r_k, (r_k + r_k+1)/2 or r_k+1, so wall, layer interfaces and face nodes lie on
exact cylinders. Ids: core 1, boundary_layer 2; wall 1, inlet 2 (z = 0), outlet_1 3 (z = L).
"""

from __future__ import annotations

import gmsh
import numpy as np

from vascfem.base.gmsh_session import gmsh_model, gmsh_options
from vascfem.volume.blocks import vertices_first
from vascfem.elements import EDGES, FACES, LINEAR, N_CORNERS
from vascfem.model import CORE_ID, LAYER_ID, WALL_ID, CellBlock, VolumeMesh

_WEDGE_FROM_TRI6 = np.array([(0, 0), (1, 0), (2, 0), (0, 2), (1, 2), (2, 2), (3, 0), (5, 0), (0, 1),
                             (4, 0), (1, 1), (2, 1), (3, 2), (5, 2), (4, 2), (3, 1), (5, 1), (4, 1)])
"""wedge18 node (internal order) = (tri6 node, half-level offset 0 bottom / 1 middle / 2 top)."""

_QUAD_FLIP = np.array([0, 3, 2, 1, 7, 6, 5, 4, 8])


def _core(radius: float, length: float, edge: float):
    """Return (points, tet10, lateral tri6, cap tri6 (n,6), cap ids) of Gmsh's curved P2 cylinder."""
    options = {"Mesh.MeshSizeMin": edge, "Mesh.MeshSizeMax": edge, "Mesh.MeshSizeFromCurvature": 0,
               "Mesh.MeshSizeExtendFromBoundary": 0, "General.NumThreads": 1}
    with gmsh_model("tube"), gmsh_options(**options):
        gmsh.model.occ.addCylinder(0, 0, 0, 0, 0, length, radius)
        gmsh.model.occ.synchronize()
        gmsh.model.mesh.generate(3)
        gmsh.model.mesh.setOrder(2)
        tags, coords, _ = gmsh.model.mesh.getNodes()
        row = np.zeros(int(tags.max()) + 1, np.int64)
        row[tags] = np.arange(len(tags))
        tets = row[gmsh.model.mesh.getElementsByType(11)[1]].reshape(-1, 10)
        lateral, caps, cap_ids = [], [], []
        for _, s in gmsh.model.getEntities(2):
            tri = row[gmsh.model.mesh.getElementsByType(9, s)[1]].reshape(-1, 6)
            z = gmsh.model.occ.getCenterOfMass(2, s)[2]
            if abs(z) < 1e-9 * length:
                caps.append(tri), cap_ids.append(np.full(len(tri), 2))
            elif abs(z - length) < 1e-9 * length:
                caps.append(tri), cap_ids.append(np.full(len(tri), 3))
            else:
                lateral.append(tri)
    return coords.reshape(-1, 3), tets, np.concatenate(lateral), np.concatenate(caps), np.concatenate(cap_ids)


def _outward(points, tri6, direction):
    """Return tri6 reordered so the right-hand normal of (0, 1, 2) points along `direction` (n, 3)."""
    p = points[tri6[:, :3]]
    flip = np.einsum("ij,ij->i", np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), direction) < 0
    out = tri6.copy()
    out[flip] = tri6[flip][:, [0, 2, 1, 5, 4, 3]]
    return out


def quadratic_tube(radius: float = 1.0, length: float = 2.0, edge: float = 0.3, n_layers: int = 0,
                   thickness: float = 0.25, curved: bool = True) -> VolumeMesh:
    """Return a P2 tube mesh (tet10 core + `n_layers` wedge18 rings of total `thickness`·edge).

    `curved=False` gives the same mesh with every edge and face node at its straight position."""
    inner = radius - (thickness * edge if n_layers else 0.0)
    points, tets, lateral, caps, cap_ids = _core(inner, length, edge)
    centroid = points[lateral[:, :3]].mean(axis=1)
    lateral = _outward(points, lateral, centroid * [1, 1, 0])
    caps = _outward(points, caps, np.outer(cap_ids - 2.5, [0, 0, 1]))
    cells = [CellBlock("tetra10", tets, np.full(len(tets), CORE_ID))]
    facets = [CellBlock("triangle6", caps, cap_ids)]
    if n_layers:
        nodes, local = np.unique(lateral, return_inverse=True)
        local = local.reshape(lateral.shape)
        levels = inner + (radius - inner) * np.arange(1, 2 * n_layers + 1) / (2 * n_layers)
        xy_radius = np.linalg.norm(points[nodes, :2], axis=1)
        grown = np.repeat(points[nodes][None], len(levels), axis=0)
        grown[:, :, :2] *= (levels[:, None] / xy_radius[None, :])[:, :, None]
        index = np.vstack([nodes, len(points) + np.arange(len(levels) * len(nodes)).reshape(len(levels), -1)])
        points = np.vstack([points, grown.reshape(-1, 3)])
        tri, lev = _WEDGE_FROM_TRI6.T
        wedges = np.concatenate([index[2 * k + lev[None, :], local[:, tri]] for k in range(n_layers)])
        cells.append(CellBlock("wedge18", wedges, np.full(len(wedges), LAYER_ID)))
        facets.append(CellBlock("triangle6", index[2 * n_layers, local], np.full(len(local), WALL_ID)))
        facets.append(_cap_quads(points, wedges, length))
    else:
        facets.append(CellBlock("triangle6", lateral, np.full(len(lateral), WALL_ID)))
    points, (cells, facets), n_vertices = vertices_first(points, [cells, facets])
    mesh = VolumeMesh(points, cells, facets, order=2, n_vertices=n_vertices,
                      facet_names={WALL_ID: "wall", 2: "inlet", 3: "outlet_1"})
    return mesh if curved else straighten(mesh)


def _cap_quads(points, wedges, length) -> CellBlock:
    """Return the quad9 faces of the wedges that lie in the cap planes z = 0 / z = L, outward."""
    face_nodes = {(0, 1, 4, 3): (6, 10, 12, 8, 15), (1, 2, 5, 4): (9, 11, 14, 10, 17),
                  (0, 3, 5, 2): (8, 13, 11, 7, 16)}
    quads = np.concatenate([wedges[:, list(c) + list(e)] for c, e in face_nodes.items()])
    z = points[quads[:, :4], 2]
    on_cap = np.all(np.abs(z) < 1e-9 * length, axis=1) | np.all(np.abs(z - length) < 1e-9 * length, axis=1)
    quads = quads[on_cap]
    ids = np.where(points[quads[:, 0], 2] < 0.5 * length, 2, 3)
    c = points[quads[:, :4]]
    normal_z = np.cross(c[:, 2] - c[:, 0], c[:, 3] - c[:, 1])[:, 2]
    flip = normal_z * (ids - 2.5) < 0
    quads[flip] = quads[flip][:, _QUAD_FLIP]
    return CellBlock("quad9", quads, ids)


def straighten(mesh: VolumeMesh) -> VolumeMesh:
    """Return a copy of a P2 mesh with edge nodes at edge midpoints and face nodes at corner averages."""
    points = mesh.points.copy()
    for b in mesh.cells + mesh.facets:
        linear = LINEAR[b.type]
        n = N_CORNERS[linear]
        corners = mesh.points[b.data[:, :n]]
        edges = EDGES[linear]
        points[b.data[:, n:n + len(edges)]] = 0.5 * (corners[:, edges[:, 0]] + corners[:, edges[:, 1]])
        for k, face in enumerate(FACES.get(linear, [])):
            points[b.data[:, n + len(edges) + k]] = corners[:, face].mean(axis=1)
    return VolumeMesh(points, mesh.cells, mesh.facets, mesh.order, mesh.n_vertices,
                      dict(mesh.facet_names), dict(mesh.cell_names))
