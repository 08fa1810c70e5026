"""The child-process side of `vascfem.volume.hxt.run_hxt`: `python -m vascfem.volume.hxt_child FOLDER`.

Reads FOLDER/in.npz (points, triangles, the size grid's axes and node values, Gmsh options),
gives the triangles to Gmsh as one discrete surface (node tags 1..n in point order) and the
volume inside it (a `geo` surface loop + volume: Gmsh does not mesh a bare discrete volume),
sizes it by the grid (built by `vascfem.volume.hxt.size_grid`, evaluated by the compiled callback of
`vascfem.volume.hxt_size`), meshes it with HXT (`Mesh.Algorithm3D = 10`) and
hands back (`vascfem.volume.child.hand_back`) nodes (the input points first, then the points HXT
inserted) and tets (0-based, int32 below 2^31 nodes) while Gmsh still holds its mesh, and the process
ends: Gmsh's teardown is left to the kernel. Imports numpy, numba and gmsh only; a crash here cannot
reach the caller.

Memory: the tets are fetched once, by type, as Gmsh's own buffer (no copy), and renumbered in it,
into int32 over its first half (`renumbered`), and the nodes are a view of Gmsh's coordinates: at
R_el 0.1 on cerebral_arteries (13 M tets) no table besides Gmsh's two buffers, where a uint64 -> int64
copy and an int64 result would take 430 MB each.
"""

import sys
from pathlib import Path

import numpy as np

from vascfem.base.gmsh_session import gmsh_model, gmsh_options
from vascfem.volume import hxt_size
from vascfem.volume.child import hand_back


def main(folder: str) -> None:
    """Run HXT on folder/in.npz and hand its nodes and tets back (the process ends there)."""
    with np.load(Path(folder) / "in.npz") as data:
        points, triangles = data["points"], data["triangles"]
        axes, values = [data[f"grid_axis_{k}"] for k in range(3)], data["grid_values"]
        options = {str(k): float(v) for k, v in zip(data["option_names"], data["option_values"])}
    n = len(points)
    with gmsh_model("vascfem-core") as gmsh:
        gmsh.model.addDiscreteEntity(2, 1)
        gmsh.model.mesh.addNodes(2, 1, np.arange(1, n + 1), points.ravel())
        gmsh.model.mesh.addElementsByType(1, 2, [], (triangles.astype(np.int64) + 1).ravel())
        volume = gmsh.model.geo.addVolume([gmsh.model.geo.addSurfaceLoop([1])])
        gmsh.model.geo.synchronize()
        grid = hxt_size.packed(axes, values)  # read by the callback while Gmsh meshes
        hxt_size.use(gmsh, grid)
        with gmsh_options(**options):
            gmsh.model.mesh.generate(3)
        gmsh.model.mesh.removeSizeCallback()
        tags, coords, _ = gmsh.model.mesh.getNodes(returnParametricCoord=False)
        _, tet_nodes = gmsh.model.mesh.getElementsByType(4, volume)
        if not len(tet_nodes):
            raise RuntimeError("HXT generated no tetrahedra")
        nodes, tets = renumbered(n, tags, coords, tet_nodes)
        hand_back(folder, nodes=nodes, tets=tets)


def renumbered(n: int, tags: np.ndarray, coords: np.ndarray, tet_nodes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return (nodes, tets) from Gmsh's node tags, coordinates and tets' node tags: the nodes tagged 1..n
    (the input points) first, then the others by tag; the tets 0-based in that order (int32 below 2^31 nodes).

    Gmsh hands HXT's nodes back tagged 1..N in order, and then the nodes are its coordinates and the
    tets the tags − 1 (one pass: the general renumbering took 3.8 CPU s of the child at R_el 0.1 on
    cerebral_arteries), written over `tet_nodes` itself (int32 over its first half, in passes front to
    back: a pass never writes where a later one reads)."""
    index = np.int32 if len(tags) < 2 ** 31 else np.int64
    tet_tags = tet_nodes.view(np.int64)  # the tags are below 2^63: the same bits
    if len(tags) >= n and tags[0] == 1 and tags[-1] == len(tags) and (np.diff(tags) == 1).all():
        tets = tet_nodes.view(index)[:len(tet_tags)]
        for lo in range(0, len(tet_tags), NARROW_PASS):  # numpy copies the first pass's overlapping input
            np.subtract(tet_tags[lo:lo + NARROW_PASS], 1, out=tets[lo:lo + NARROW_PASS], casting="unsafe")
        return coords.reshape(-1, 3), tets.reshape(-1, 4)
    tet_tags = tet_tags.reshape(-1, 4)
    tags = tags.astype(np.int64)
    order = np.concatenate([np.arange(1, n + 1), np.setdiff1d(tags, np.arange(1, n + 1))])
    row = np.zeros(int(tags.max()) + 1, dtype=np.int64)
    row[tags] = np.arange(len(tags))
    nodes = coords.reshape(-1, 3)[row[order]]
    del coords, row, tags
    rank = np.zeros(int(order.max()) + 1, dtype=index)
    rank[order] = np.arange(len(order), dtype=index)
    return nodes, rank[tet_tags]


NARROW_PASS = 1 << 20
"""Tags per pass of the in-place renumbering (a pass copies at most this many of its input)."""


if __name__ == "__main__":
    main(sys.argv[1])
