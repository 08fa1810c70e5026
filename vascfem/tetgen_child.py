"""The child-process side of `vascfem.volume.run_tetgen`: `python -m vascfem.tetgen_child FOLDER`.

Reads FOLDER/in.npz (points, triangles, switches), runs TetGen, writes FOLDER/out.npz (nodes, tets,
boundary faces). Imports only numpy and tetgen, so the child starts fast; a crash here cannot
reach the caller.
"""

import sys
from pathlib import Path

import numpy as np


def main(folder: str) -> None:
    """Run TetGen on folder/in.npz and write folder/out.npz."""
    from tetgen import _tetgen

    with np.load(Path(folder) / "in.npz") as data:
        points, triangles, switches = data["points"], data["triangles"], str(data["switches"])
    tg = _tetgen.PyTetgen()
    tg.load_mesh(points, triangles)
    tg.tetrahedralize(switches_str=switches)
    if not tg.n_nodes or not tg.n_cells:
        raise RuntimeError("TetGen generated no tetrahedra")
    np.savez(Path(folder) / "out.npz", nodes=tg.return_nodes(), tets=tg.return_tets(), faces=tg.return_trifaces())


if __name__ == "__main__":
    main(sys.argv[1])
