"""Closed, outward test surfaces with wall id 1 and flat disc caps 2, 3, ... meshed by gmsh OCC."""

from __future__ import annotations

import gmsh
import numpy as np

from vascfem.model import Surface
from vascfem.geometry.topology import signed_volume


def _occ_surface(build, size: float, size_at=None) -> Surface:
    """Return the boundary of the OCC volume made by build(): planar faces are caps (ids 2, 3, ... in
    face order), all other faces the wall (id 1); triangles oriented outward. Edge length `size`, or
    size_at(x, y, z) when given."""
    gmsh.initialize(["-noenv"])
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add("fixture")
        build(gmsh.model.occ)
        gmsh.model.occ.synchronize()
        if size_at is None:
            gmsh.option.setNumber("Mesh.MeshSizeMin", size)
            gmsh.option.setNumber("Mesh.MeshSizeMax", size)
        else:
            gmsh.option.setNumber("Mesh.MeshSizeFromPoints", 0)
            gmsh.option.setNumber("Mesh.MeshSizeExtendFromBoundary", 0)
            gmsh.model.mesh.setSizeCallback(lambda dim, tag, x, y, z, lc: size_at(x, y, z))
        gmsh.option.setNumber("Mesh.Algorithm", 6)
        gmsh.model.mesh.generate(2)
        tags, coords, _ = gmsh.model.mesh.getNodes()
        index = np.zeros(int(tags.max()) + 1, dtype=np.int64)
        index[tags.astype(np.int64)] = np.arange(len(tags))
        tris, ids, cap = [], [], 2
        volume = gmsh.model.getEntities(3)
        for _, tag in gmsh.model.getBoundary(volume, oriented=True):
            types, _, nodes = gmsh.model.mesh.getElements(2, abs(tag))
            t = index[np.asarray(nodes[0], dtype=np.int64)].reshape(-1, 3)
            tris.append(t if tag > 0 else t[:, ::-1])
            if gmsh.model.getType(2, abs(tag)) == "Plane":
                ids.append(np.full(len(t), cap))
                cap += 1
            else:
                ids.append(np.ones(len(t)))
        points = coords.reshape(-1, 3)
    finally:
        gmsh.finalize()
    tri = np.concatenate(_orient_pieces(tris))
    used, local = np.unique(tri, return_inverse=True)
    surface = Surface(points[used], local.reshape(-1, 3), np.concatenate(ids))
    if signed_volume(surface.points, surface.triangles) < 0:
        surface.triangles = surface.triangles[:, ::-1].copy()
    return surface


def _orient_pieces(pieces: list[np.ndarray]) -> list[np.ndarray]:
    """Return the triangle pieces flipped so that every edge shared by two pieces runs both ways."""
    def directed(t):
        return {tuple(e) for e in np.stack([t, np.roll(t, -1, axis=1)], axis=2).reshape(-1, 2).tolist()}

    done, todo = {0: pieces[0]}, [0]
    while todo:
        i = todo.pop()
        edges_i = directed(done[i])
        for j, t in enumerate(pieces):
            if j in done:
                continue
            edges_j = directed(t)
            if edges_i & edges_j:
                done[j] = t[:, ::-1]
            elif {e[::-1] for e in edges_i} & edges_j:
                done[j] = t
            else:
                continue
            todo.append(j)
    return [done[i] for i in range(len(pieces))]


def cylinder(radius: float = 1.0, length: float = 4.0, size: float = 0.25) -> Surface:
    """Return a capped straight tube along z."""
    return _occ_surface(lambda occ: occ.addCylinder(0, 0, 0, 0, 0, length, radius), size)


def graded_cylinder(radius: float = 1.0, length: float = 4.0, fine: float = 0.12, coarse: float = 0.36) -> Surface:
    """Return a capped tube along z whose edge length grows linearly from `fine` at z = 0 to `coarse`
    at z = length."""
    return _occ_surface(lambda occ: occ.addCylinder(0, 0, 0, 0, 0, length, radius), fine,
                        lambda x, y, z: fine + (coarse - fine) * min(max(z / length, 0.0), 1.0))


def bent_tube(radius: float = 0.5, bend: float = 2.0, size: float = 0.15) -> Surface:
    """Return a capped quarter torus (a bent tube) of tube radius `radius` and bend radius `bend`."""
    return _occ_surface(lambda occ: occ.addTorus(0, 0, 0, bend, radius, angle=np.pi / 2), size)


def bifurcation(radius: float = 1.0, branch: float = 0.7, size: float = 0.2) -> Surface:
    """Return a capped Y: a parent tube along z, a junction ball, two branches at ±34°."""
    def build(occ):
        parent = occ.addCylinder(0, 0, -4, 0, 0, 4, radius)
        ball = occ.addSphere(0, 0, 0, 1.1 * radius)
        kids = [occ.addCylinder(0, 0, 0, s * 4 * np.sin(0.6), 0, 4 * np.cos(0.6), branch) for s in (1, -1)]
        occ.fuse([(3, parent)], [(3, ball)] + [(3, k) for k in kids])
    return _occ_surface(build, size)


def pymeshlab_capped(path, scale: float, edge_factor: float) -> Surface:
    """Return the surface in `path` remeshed isotropically by pymeshlab (target edge = edge_factor ×
    its mean edge), capped by vascfem.surface.capping and oriented outward: a stand-in for our own remesher."""
    import pymeshlab

    from vascfem.surface.capping import cap_openings
    from vascfem.surface.openings import assign_caps, find_openings
    from vascfem.surface.io import read_surface
    from vascfem.geometry.topology import unique_edges

    s = read_surface(path, scale=scale)
    e, _ = unique_edges(s.triangles)
    length = edge_factor * np.linalg.norm(s.points[e[:, 0]] - s.points[e[:, 1]], axis=1).mean()
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(s.points, s.triangles))
    ms.meshing_isotropic_explicit_remeshing(targetlen=pymeshlab.PureValue(length), iterations=6)
    r = Surface(ms.current_mesh().vertex_matrix(), ms.current_mesh().face_matrix())
    capped = cap_openings(r, assign_caps(find_openings(r)), warn=lambda message: None)
    if signed_volume(capped.points, capped.triangles) < 0:
        capped = Surface(capped.points, capped.triangles[:, ::-1], capped.ids)
    return capped
