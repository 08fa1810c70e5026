"""The linear volume mesh: prism boundary layer + TetGen core, with the checks that make it trusted.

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
import time
from pathlib import Path

import numpy as np

from .boundary_layer import (bezier_lower_bound, check_closed, check_no_self_intersections, grow_boundary_layer,
                             wedge_edge_jacobians)
from .elements import BOUNDARY_FACES
from .errors import BadInputError, MeshingError
from .model import CORE_ID, LAYER_ID, WALL_ID, CellBlock, Surface, VolumeMesh
from .prism_split import split_quads, split_wedges
from .topology import signed_volume, unique_edges

TETGEN_SWITCHES = "pq1.414/10o/165YT1e-8m"
VOLUME_TOLERANCE = 1e-6
"""Relative volume mismatch that fails the mesh: with planar caps it is round-off (~1e-14); a cap
that is not flat shifts it by about its out-of-plane offset × the layer thickness × the rim length."""

TETGEN_TIMEOUT = 900.0
"""Seconds before a TetGen run counts as hung."""


def build_volume(surface: Surface, n_layers: int = 3, thickness: float = 0.25, ratio: float = 0.75,
                 volume_factor: float = 0.8, tetrahedralize_bl: bool = False,
                 timeout: float = TETGEN_TIMEOUT) -> tuple[VolumeMesh, dict]:
    """Return (linear VolumeMesh, report) of the closed outward surface (wall 1, flat caps 2, ...).

    Cells: `tetra` (core, tag 1) and `wedge` (layer, tag 2; split into tetra tagged 2 when
    `tetrahedralize_bl`); facets: `triangle` (wall = the input wall triangles, caps) and `quad`
    (layer sidewalls in the caps), tagged with the surface ids, oriented outward.
    """
    if n_layers < 0:
        raise BadInputError(f"n_layers must be >= 0 (got {n_layers})")
    if volume_factor <= 0:
        raise BadInputError(f"volume_factor must be > 0 (got {volume_factor})")
    t0 = time.perf_counter()
    report: dict = {}
    if n_layers:
        layer = grow_boundary_layer(surface, n_layers, thickness, ratio)
        report.update(layer.report)
        points, inner, wedges = layer.points, layer.inner, layer.wedges
        wall_tri = layer.wall_triangles
        cap_tri, cap_ids, quads, quad_ids = layer.cap_triangles, layer.cap_ids, layer.quads, layer.quad_ids
    else:
        check_closed(surface)
        check_no_self_intersections(surface)
        points, inner, wedges = surface.points, surface, np.zeros((0, 6), dtype=np.int64)
        caps = surface.ids != WALL_ID
        wall_tri, cap_tri, cap_ids = surface.triangles[~caps], surface.triangles[caps], surface.ids[caps]
        quads, quad_ids = np.zeros((0, 4), dtype=np.int64), np.zeros(0, dtype=np.int32)
    t1 = time.perf_counter()
    nodes, tets = tetrahedralize(inner, volume_factor, timeout=timeout, check=False)
    t2 = time.perf_counter()
    used = np.unique(inner.triangles)
    tets = np.concatenate([used, len(points) + np.arange(len(nodes) - len(used))])[tets]
    points = np.concatenate([points, nodes[len(used):]])

    cells = [CellBlock("tetra", tets, np.full(len(tets), CORE_ID))]
    tri_facets = [wall_tri, cap_tri]
    tri_ids = [np.full(len(wall_tri), WALL_ID), cap_ids]
    if len(wedges):
        if tetrahedralize_bl:
            bl = split_wedges(wedges)
            cells.append(CellBlock("tetra", bl, np.full(len(bl), LAYER_ID)))
            tri_facets.append(split_quads(quads))
            tri_ids.append(np.repeat(quad_ids, 2))
        else:
            cells.append(CellBlock("wedge", wedges, np.full(len(wedges), LAYER_ID)))
    cells = _merge_blocks(cells)
    facets = [CellBlock("triangle", np.concatenate(tri_facets), np.concatenate(tri_ids))]
    if len(quads) and not tetrahedralize_bl:
        facets.append(CellBlock("quad", quads, quad_ids))
    mesh = VolumeMesh(points, cells, facets)
    report.update(check_volume_mesh(mesh, signed_volume(surface.points, surface.triangles)))
    report.update(layer_seconds=round(t1 - t0, 3), tetgen_seconds=round(t2 - t1, 3),
                  volume_seconds=round(time.perf_counter() - t0, 3))
    return mesh, report


def _merge_blocks(cells: list[CellBlock]) -> list[CellBlock]:
    """Return the blocks with those of the same type concatenated (tags kept)."""
    out: dict[str, CellBlock] = {}
    for b in cells:
        if b.type in out:
            out[b.type] = CellBlock(b.type, np.concatenate([out[b.type].data, b.data]),
                                    np.concatenate([out[b.type].tags, b.tags]))
        else:
            out[b.type] = b
    return list(out.values())


def tetrahedralize(surface: Surface, volume_factor: float = 0.8, timeout: float = TETGEN_TIMEOUT,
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
    if not np.array_equal(_face_keys(faces), _face_keys(tri)):
        raise MeshingError(f"TetGen did not keep the surface: {len(faces)} boundary faces for {len(tri)} "
                           "input triangles; check the surface for self-intersections and slivers")
    vol = tet_volumes(nodes, tets)
    if (vol < 0).all():
        tets, vol = tets[:, [0, 2, 1, 3]], -vol
    if (vol <= 0).any():
        raise MeshingError(f"TetGen produced {int((vol <= 0).sum())} non-positive tetrahedra")
    return nodes, tets.astype(np.int64)


def _face_keys(faces: np.ndarray) -> np.ndarray:
    """Return the sorted rows of the sorted faces (a canonical set for comparison)."""
    s = np.sort(np.asarray(faces, dtype=np.int64), axis=1)
    return s[np.lexsort(s.T[::-1])]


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
        command = [sys.executable, "-m", "vascfem.tetgen_child", folder]
        package_root = str(Path(__file__).resolve().parents[1])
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


def tet_volumes(points: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """Return the signed volumes det[x1 - x0, x2 - x0, x3 - x0] / 6."""
    p = points[tets]
    return np.einsum("ij,ij->i", np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), p[:, 3] - p[:, 0]) / 6.0


def wedge_volumes(points: np.ndarray, wedges: np.ndarray) -> np.ndarray:
    """Return the exact volumes of linear wedges: ∫ det J, Simpson in ζ, centroid in the triangle."""
    return _wedge_volumes(wedge_edge_jacobians(points, wedges))


def _wedge_volumes(f: np.ndarray) -> np.ndarray:
    """Return wedge volumes from det J at ζ ∈ {0, ½, 1} on the three vertical edges (w, 3, 3)."""
    f = f.mean(axis=2)
    return 0.5 * (f[:, 0] + 4 * f[:, 1] + f[:, 2]) / 6.0


def tet_min_dihedral(points: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """Return the smallest dihedral angle (degrees) per tet: π − angle between outward face normals."""
    p = points[tets]
    faces = [(1, 2, 3), (0, 3, 2), (0, 1, 3), (0, 2, 1)]
    n = np.stack([np.cross(p[:, b] - p[:, a], p[:, c] - p[:, a]) for a, b, c in faces], axis=1)
    n /= np.linalg.norm(n, axis=2, keepdims=True)
    cos = np.stack([np.einsum("ij,ij->i", n[:, i], n[:, j]) for i in range(4) for j in range(i + 1, 4)], axis=1)
    return np.degrees(np.pi - np.arccos(np.clip(cos, -1, 1))).min(axis=1)


def cell_faces(cells: list[CellBlock]) -> dict[str, np.ndarray]:
    """Return per face type ("triangle", "quad") every outward face of every cell, (f, k)."""
    out: dict[str, list[np.ndarray]] = {"triangle": [], "quad": []}
    for b in cells:
        for face_type, corners in BOUNDARY_FACES[b.type]:
            out[face_type].append(b.data[:, list(corners)])
    return {k: np.concatenate(v) if v else np.zeros((0, 3 if k == "triangle" else 4), dtype=np.int64)
            for k, v in out.items()}


def boundary_faces(cells: list[CellBlock]) -> tuple[dict[str, np.ndarray], int]:
    """Return (faces used by one cell per type, count of faces used by more than two cells)."""
    out, bad = {}, 0
    for face_type, faces in cell_faces(cells).items():
        count = _face_multiplicity(np.sort(faces, axis=1))
        out[face_type] = faces[count == 1]
        bad += int((count > 2).sum())
    return out, bad


def _face_multiplicity(keys: np.ndarray) -> np.ndarray:
    """Return per row how many rows of `keys` are equal to it (sorted by one packed int64 key per
    row, or lexsorted when the ids are too large to pack, then run lengths)."""
    if len(keys) == 0:
        return np.zeros(0, dtype=np.int64)
    bits = 63 // keys.shape[1]
    if keys.max() < 2 ** bits:
        packed = np.zeros(len(keys), dtype=np.int64)
        for column in keys.T:
            packed = (packed << bits) | column
        order = np.argsort(packed, kind="stable")
        ordered = packed[order]
        start = np.concatenate([[True], ordered[1:] != ordered[:-1]])
    else:
        order = np.lexsort(keys.T[::-1])
        ordered = keys[order]
        start = np.concatenate([[True], (ordered[1:] != ordered[:-1]).any(axis=1)])
    group = np.cumsum(start) - 1
    count = np.empty(len(keys), dtype=np.int64)
    count[order] = np.bincount(group)[group]
    return count


def check_volume_mesh(mesh: VolumeMesh, enclosed_volume: float) -> dict:
    """Return the quality summary of a linear mesh; raise MeshingError when a cell is not positive,
    the mesh is not conforming, the boundary is not the facets, or the volume is not the enclosed one."""
    vol, lower, report = 0.0, np.inf, {}
    for b in mesh.cells:
        if b.type == "tetra":
            v = tet_volumes(mesh.points, b.data)
            lower = min(lower, v.min() if len(v) else np.inf)
            dihedral = tet_min_dihedral(mesh.points, b.data)
            for tag, name in ((CORE_ID, "core"), (LAYER_ID, "layer")):
                if (b.tags == tag).any():
                    report[f"{name}_tet_min_dihedral_deg"] = round(float(dihedral[b.tags == tag].min()), 3)
                    report[f"{name}_tets_below_10deg"] = int((dihedral[b.tags == tag] < 10).sum())
        else:
            f = wedge_edge_jacobians(mesh.points, b.data)
            v = _wedge_volumes(f)
            lower = min(lower, bezier_lower_bound(f).min())
            corners = f[:, [0, 2]].reshape(len(b.data), -1)
            report["prism_min_scaled_jacobian"] = round(float((corners.min(axis=1) / corners.max(axis=1)).min()), 4)
        vol += float(v.sum())
        report[f"n_{b.type}"] = report.get(f"n_{b.type}", 0) + len(b.data)
    if lower <= 0:
        raise MeshingError(f"volume mesh has non-positive cells (min det J {lower:.3g})")
    bnd, over = boundary_faces(mesh.cells)
    if over:
        raise MeshingError(f"volume mesh is not conforming: {over} faces shared by more than two cells")
    for face_type, faces in bnd.items():
        block = mesh.block(face_type)
        facets = block.data if block is not None else faces[:0]
        if not np.array_equal(_face_keys(faces), _face_keys(facets)):
            raise MeshingError(f"volume mesh boundary ({len(faces)} {face_type} faces) is not the "
                               f"{len(facets)} {face_type} facets: the mesh is not conforming or has holes")
    rel = abs(vol - enclosed_volume) / enclosed_volume
    report.update(n_points=len(mesh.points), volume=vol, volume_rel_error=float(rel))
    if rel > VOLUME_TOLERANCE:
        raise MeshingError(f"mesh volume {vol:.9g} differs from the enclosed volume {enclosed_volume:.9g} "
                           f"(relative {rel:.2e}); the caps may not be planar")
    return report
