"""The child-process side of `vascfem.volume.tetgen.run_tetgen`: `python -m vascfem.volume.tetgen_child FOLDER`.

Reads FOLDER/in.npz (points, triangles, switches, optional per-point sizes, optional tets: then a
mesh to refine, `-r`, its boundary faces the triangles), hands them to TetGen (MeshPy's build of
TetGen 1.6) as the files it reads itself — FOLDER/plc.node, plc.smesh (or mesh.node, .ele, .face)
and, with sizes, .mtr: TetGen's point metrics for `-m` — runs it, and hands back nodes, tets and
boundary faces (`vascfem.volume.child.hand_back`). Imports only numpy, meshpy, `vascfem.geometry.delaunay`
and `vascfem.volume.child`, so the child starts fast; a crash here cannot reach the caller.
"""

import sys
from pathlib import Path

import numpy as np

from vascfem.geometry.delaunay import meshpy_array
from vascfem.volume.child import hand_back


def main(folder: str) -> None:
    """Run TetGen on folder/in.npz and hand its nodes, tets and boundary faces back (the process ends there)."""
    from meshpy.tet import MeshInfo, Options, tetrahedralize

    with np.load(Path(folder) / "in.npz") as data:
        points, triangles, switches = data["points"], data["triangles"], str(data["switches"])
        sizes = data["sizes"] if "sizes" in data.files else None
        tets = data["tets"] if "tets" in data.files else None
    plc = MeshInfo()
    if tets is None:
        base = str(Path(folder) / "plc")
        write_plc(base, points, triangles, sizes)
        plc.load_poly(base)
    else:  # refine a mesh of these points (`-r`), its boundary faces `triangles`
        base = str(Path(folder) / "mesh")
        write_mesh(base, points, tets, triangles, sizes)
        plc.load_tetmesh(base, 0)
    if sizes is not None:
        plc.load_mtr(base)
    out = tetrahedralize(plc, Options(switches))
    if not len(out.points) or not len(out.elements):
        raise RuntimeError("TetGen generated no tetrahedra")
    hand_back(folder, nodes=meshpy_array(out.points, np.float64, 3), tets=meshpy_array(out.elements, np.int64, 4),
              faces=meshpy_array(out.faces, np.int64, 3))


def write_plc(base: str, points: np.ndarray, triangles: np.ndarray, sizes: np.ndarray | None) -> None:
    """Write base.node (points, ids from 0), base.smesh (the triangles) and, with sizes, base.mtr."""
    ids = np.arange(len(points))
    np.savetxt(base + ".node", np.column_stack([ids, points]), fmt=["%d"] + ["%.17g"] * 3,
               header=f"{len(points)} 3 0 0", comments="")
    np.savetxt(base + ".smesh", np.column_stack([np.full(len(triangles), 3), triangles]), fmt="%d",
               header=f"0 3 0 0\n{len(triangles)} 0", footer="0\n0", comments="")
    if sizes is not None:
        np.savetxt(base + ".mtr", sizes, fmt="%.17g", header=f"{len(points)} 1", comments="")


def write_mesh(base: str, points: np.ndarray, tets: np.ndarray, faces: np.ndarray, sizes: np.ndarray | None) -> None:
    """Write base.node, base.ele (the tets), base.face (the boundary faces, marker 1) and, with sizes, base.mtr."""
    ids = np.arange(len(points))
    np.savetxt(base + ".node", np.column_stack([ids, points]), fmt=["%d"] + ["%.17g"] * 3,
               header=f"{len(points)} 3 0 0", comments="")
    np.savetxt(base + ".ele", np.column_stack([np.arange(len(tets)), tets]), fmt="%d", header=f"{len(tets)} 4 0",
               comments="")
    np.savetxt(base + ".face", np.column_stack([np.arange(len(faces)), faces, np.ones(len(faces), dtype=np.int64)]),
               fmt="%d", header=f"{len(faces)} 1", comments="")
    if sizes is not None:
        np.savetxt(base + ".mtr", sizes, fmt="%.17g", header=f"{len(points)} 1", comments="")


if __name__ == "__main__":
    main(sys.argv[1])
