"""The TetGen core mesher: the tetrahedra inside a closed surface, the surface kept as it is.

TetGen (MeshPy's build of TetGen 1.6) runs in a child Python process, so a crash (segfault) or a
hang on a bad surface becomes a MeshingError and never takes the caller down. Switches:
`pq1.414/10o/165YT1e-8m` (radius-edge ratio 1.414, min dihedral 10°, max dihedral 165° in the
optimisation, surface kept: no Steiner points on it) with a size per surface point (`-m`, TetGen's
point metric) = volume_factor × the mean length of its surface edges. TetGen splits a tetrahedron
whose circumradius exceeds the size at one of its vertices and gives each point it inserts the size
interpolated from the tetrahedron it falls in, so the core follows the local wall size and grades
between walls of different sizes; the size bounds the circumradius, it is not an edge length.
Measured on the five shared models (benchmarks/README.md, volume), a core tet's mean edge is a
median 1.26 × the size at the nearest surface point (p10–p90 1.12–1.39), the same near the wall
and further in: with the default 0.8 the core edges match the wall edges. No global volume bound
is added: every inserted point's size is a convex combination of surface sizes.
(The `tetgen` package, TetGen 1.6.0 behind pyvista's wrapper, only takes the sizes as a background
mesh, and that path segfaults in its "Interpolating mesh size" step on every shared model, even
with a single background tetrahedron around the surface; pyvista/tetgen issue 65.)
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from vascfem.errors import MeshingError
from vascfem.geometry.topology import unique_edges
from vascfem.model import Surface
from vascfem.options import Param, ParamGroup
from vascfem.volume.boundary_layer import check_no_self_intersections
from vascfem.volume.measures import face_keys, tet_volumes

PARAMS = ParamGroup("volume", "Core", (
    Param("volume_factor", float, 0.8, "TetGen size per surface point = factor × its mean surface edge length "
          "(core edges come out ≈ 1.27 × the size: at 0.8 they match the wall)", low=0, low_open=True, metavar="F"),
))

TETGEN_SWITCHES = "pq1.414/10o/165YT1e-8m"


TETGEN_TIMEOUT = 900.0
"""Seconds before a TetGen run counts as hung."""


def tetrahedralize(surface: Surface, volume_factor: float = PARAMS["volume_factor"].default, timeout: float = TETGEN_TIMEOUT,
                   switches: str = TETGEN_SWITCHES, check: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Return (nodes, tets) of TetGen on the closed surface: nodes[:k] are the k used surface points
    in increasing id order, tets positive; the boundary faces are exactly the input triangles.

    Each surface point gets the size volume_factor × the mean length of its surface edges (used by
    the `m` switch). Raises BadInputError when the surface self-intersects (tested unless `check` is
    False because the caller has just tested it), MeshingError when TetGen fails, crashes or exceeds
    `timeout` s.
    """
    if check:
        check_no_self_intersections(surface)
    used, local = np.unique(surface.triangles, return_inverse=True)
    tri = local.reshape(-1, 3).astype(np.int32)
    pts = np.ascontiguousarray(surface.points[used])
    edges, _ = unique_edges(tri)
    h = np.linalg.norm(pts[edges[:, 0]] - pts[edges[:, 1]], axis=1)
    local_h = np.bincount(edges.ravel(), np.repeat(h, 2), len(pts)) / np.bincount(edges.ravel(), minlength=len(pts))
    nodes, tets, faces = run_tetgen(pts, tri, switches, timeout, sizes=volume_factor * local_h)
    if len(nodes) < len(pts) or not np.array_equal(nodes[:len(pts)], pts):
        raise MeshingError("TetGen changed the surface points (merged or moved them); "
                           "check the surface for duplicate or nearly coincident points")
    if not np.array_equal(face_keys(faces), face_keys(tri)):
        raise MeshingError(f"TetGen did not keep the surface: {len(faces)} boundary faces for {len(tri)} "
                           "input triangles; check the surface for self-intersections and slivers")
    vol = tet_volumes(nodes, tets)
    if (vol < 0).all():
        tets, vol = tets[:, [0, 2, 1, 3]], -vol
    if (vol <= 0).any():
        raise MeshingError(f"TetGen produced {int((vol <= 0).sum())} non-positive tetrahedra")
    return nodes, tets.astype(np.int64)


def run_tetgen(points: np.ndarray, triangles: np.ndarray, switches: str, timeout: float,
               sizes: np.ndarray | None = None):
    """Return (nodes, tets, boundary faces) of TetGen run in a child Python process.

    `sizes`: one per point, TetGen's point metrics (the `m` switch uses them). The arrays travel
    through .npz files in a temporary folder (also the child's working folder, where TetGen may dump
    files); a crash, a hang past `timeout` or a TetGen exception in the child becomes a
    MeshingError here, naming where TetGen found the surface crossing itself.
    """
    with tempfile.TemporaryDirectory(prefix="vascfem-tetgen-") as folder:
        source, result, log = Path(folder) / "in.npz", Path(folder) / "out.npz", Path(folder) / "tetgen.log"
        arrays = {} if sizes is None else {"sizes": np.asarray(sizes, dtype=np.float64)}
        np.savez(source, points=points, triangles=triangles.astype(np.int32), switches=switches, **arrays)
        command = [sys.executable, "-m", "vascfem.volume.tetgen_child", folder]
        package_root = str(Path(__file__).resolve().parents[2])
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [package_root, os.environ.get("PYTHONPATH")]))}
        try:
            with open(log, "wb") as out:
                done = subprocess.run(command, stdout=out, stderr=subprocess.PIPE, timeout=timeout, env=env,
                                      cwd=folder)
        except subprocess.TimeoutExpired:
            raise MeshingError(f"TetGen did not finish within {timeout:.0f} s on {len(triangles)} triangles; "
                               "the surface may be degenerate (check it with `vascfem info`)") from None
        if done.returncode != 0 or not result.is_file():
            tail = done.stderr.decode(errors="replace").strip().splitlines()[-1:] or [f"exit code {done.returncode}"]
            where = _tetgen_crossings(log.read_text(errors="replace"), points)
            raise MeshingError(f"TetGen failed on {len(triangles)} triangles ({tail[0]}){where}; check the "
                               "surface for self-intersections, duplicate points and slivers")
        with np.load(result) as out:
            return out["nodes"], out["tets"], out["faces"]


def _tetgen_crossings(log: str, points: np.ndarray) -> str:
    """Return ", k crossings reported, the first near (x, y, z)" from TetGen's log, or ""."""
    facets = re.findall(r"facet triangle: \[(\d+),(\d+),(\d+)\]", log)
    if not facets:
        return ""
    first = points[np.array(facets[0], dtype=np.int64)].mean(axis=0)
    return f", {len(facets)} crossing(s) reported, the first near {np.round(first, 4).tolist()}"
