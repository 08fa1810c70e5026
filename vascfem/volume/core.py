"""The core mesher: tetrahedra filling the inner surface, the surface kept exactly, sized by it.

Two meshers behind one interface (`tetrahedralize`): Gmsh's HXT (`vascfem.volume.hxt`, the default)
and TetGen (`vascfem.volume.tetgen`), each in a child process (`vascfem.volume.child`). Both get
the same size per surface point, volume_factor × the mean length of its surface edges, and their
output gets the same checks: the surface points first and unchanged, the boundary faces exactly
the input triangles, every tet positive.

Why HXT is the default (benchmarks/README.md, core mesher; the five shared models' inner
surfaces, 2026-12-17): no tet under 10° of dihedral angle on any model (least 14.4–15.2°, least
radius ratio 0.25–0.30), where TetGen, which may not touch the surface (`-Y`), keeps 16–196
slivers per model (least 6.5–7.9°, radius ratio 0.15–0.17); 3.4× fewer CPU seconds on
cerebral_arteries (6.2 against 21.3), alike on the small models; the same tet counts within 4 %
and median edge / size (1.29–1.30 against 1.26); no failure with either. TetGen's bulk is a little
rounder (median radius ratio 0.89 against 0.81).

An external size field (`CoreSize`: h(x), a target edge length, e.g. `--size-field` or `vascfem adapt`'s)
sizes the core inside too: HXT's background grid nodes get volume_factor × h(node) (`min`: the smaller
of that and their nearest surface point's size; `replace`: that alone), graded at the gradation limit
over the grid; TetGen gets h as the point metric of every node of a first mesh and refines it (`-r`).
"""

from __future__ import annotations

import warnings
from typing import Callable, NamedTuple

import numpy as np

from vascfem.errors import MeshingError
from vascfem.geometry.topology import unique_edges
from vascfem.model import CellBlock, Surface
from vascfem.options import Param, ParamGroup
from vascfem.volume import hxt, tetgen
from vascfem.volume.child import Child, MesherCrashed
from vascfem.volume.boundary_layer import check_no_self_intersections
from vascfem.volume.measures import boundary_faces, face_keys, tet_volumes

PARAMS = ParamGroup("volume", "Core", (
    Param("core_mesher", str, "hxt", "the core tetrahedra: hxt (Gmsh's Delaunay mesher: no dihedral angle under 10° "
          "on the shared models) or tetgen (TetGen 1.6, MeshPy: slivers of 6-8° at the wall); both keep the inner "
          "surface exactly; if HXT's child crashes (a signal or an error in it, not a hang or the timeout), TetGen "
          "meshes the core and a warning names the fallback", choices=("hxt", "tetgen")),
    Param("core_threads", int, None, "HXT's threads (0: every core); by default 1 up to 200 000 inner-surface "
          "triangles and every core above (R_el 0.1 on cerebral_arteries: 30% faster); the same mesh every run for "
          "a given thread count (Gmsh's Mesh.Reproducible on several threads); TetGen has one", low=0,
          none="automatic"),
    Param("volume_factor", float, 0.8, "core size per surface point = factor × its mean surface edge length "
          "(core edges come out ≈ 1.27 × the size: at 0.8 they match the wall)", low=0, low_open=True, metavar="F"),
))

CORE_TIMEOUT = 900.0
"""Seconds before a core mesher run counts as hung."""

NAMES = {"tetgen": "TetGen", "hxt": "HXT"}


class CoreSize(NamedTuple):
    """A target edge length h(x) for the core: `h` takes (n, 3) points and gives n lengths, NaN where it
    has none (there the surface sizes the core); `mode` min or replace (see the module docstring);
    `gradation` the largest growth of the size per unit length (None: not limited)."""

    h: Callable[[np.ndarray], np.ndarray]
    mode: str = "min"
    gradation: float | None = None


def tetrahedralize(surface: Surface, volume_factor: float = PARAMS["volume_factor"].default,
                   core_mesher: str = PARAMS["core_mesher"].default, timeout: float = CORE_TIMEOUT,
                   check: bool = True, check_faces: bool = True,
                   core_size: CoreSize | None = None,
                   core_threads: int | None = PARAMS["core_threads"].default, child: Child | None = None,
                   meanwhile: Callable[[], None] | None = None,
                   warn: Callable[[str], None] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Return (nodes, tets) of the core mesher on the closed surface: nodes[:k] are the k used
    surface points in increasing id order, tets positive (int32 as HXT's child hands them back, else int64);
    the boundary faces are exactly the input triangles.

    Each surface point gets the size volume_factor × the mean length of its surface edges; with
    `core_size` the inside follows volume_factor × h(x) too (see the module docstring). Raises
    BadInputError when the surface self-intersects (tested unless `check` is False because the
    caller has just tested it), MeshingError when the mesher fails, crashes, exceeds `timeout` s,
    moves the surface points, does not keep the triangles (`check_kept_surface`) or makes a tet that
    is not positive. With `check_faces` False the caller checks a mesh that holds these tets, its
    boundary and every cell's sign, as `vascfem.volume.build` does: neither is tested here, and the
    orientation is read off the first tet (a mesher orients all its tets alike; a tet of the other
    sign fails the caller's check), so the tets' volumes are computed once, there (0.7 CPU s at R_el
    0.1 on cerebral_arteries). `core_threads`: HXT's threads (`vascfem.volume.hxt.hxt_threads`);
    `child`: the mesher's child started early (`start_child`; closed here); `meanwhile()`: work to run
    here while the mesher runs (before it with TetGen).

    A vessel is not refused for HXT's crash (its child killed by a signal or failing with an error,
    `MesherCrashed`; not its timeout, nor the run's --timeout): TetGen meshes the core instead and
    `warn(message)` (default: warnings.warn) says so.
    """
    PARAMS.check(volume_factor=volume_factor, core_mesher=core_mesher, core_threads=core_threads)
    if check:
        check_no_self_intersections(surface)
    used, local = np.unique(surface.triangles, return_inverse=True)
    tri = local.reshape(-1, 3).astype(np.int32)
    pts = np.ascontiguousarray(surface.points[used])
    name, sizes, faces = NAMES[core_mesher], volume_factor * mean_edge_lengths(pts, tri), None
    if core_mesher == "tetgen":
        if meanwhile is not None:
            meanwhile()
        nodes, tets, faces = tetgen.run_tetgen(pts, tri, tetgen.TETGEN_SWITCHES, timeout, sizes=sizes,
                                               size_at=_scaled(core_size, volume_factor))
    else:
        ran: list[bool] = []

        def once():  # `meanwhile` runs once, also when HXT crashed before it and TetGen meshes
            if meanwhile is not None and not ran:
                ran.append(True)
                meanwhile()

        try:
            nodes, tets = hxt.run_hxt(pts, tri, hxt.HXT_SIZE_SCALE * sizes, timeout, threads=core_threads,
                                      size_at=_scaled(core_size, volume_factor * hxt.HXT_SIZE_SCALE), child=child,
                                      meanwhile=once)
        except MesherCrashed as crash:
            (warn or _warn)(f"{crash}; the core was meshed with TetGen instead (its slivers: least dihedral "
                            "angle 6-8° at the wall, where HXT keeps 14°)")
            name, core_mesher = NAMES["tetgen"], "tetgen"
            once()
            try:
                nodes, tets, faces = tetgen.run_tetgen(pts, tri, tetgen.TETGEN_SWITCHES, timeout, sizes=sizes,
                                                       size_at=_scaled(core_size, volume_factor))
            except MeshingError as second:
                raise MeshingError(f"{second}; HXT had failed before it: {crash}") from None
    if len(nodes) < len(pts) or not np.array_equal(nodes[:len(pts)], pts):
        raise MeshingError(f"{name} changed the surface points (merged or moved them); "
                           "check the surface for duplicate or nearly coincident points")
    if not check_faces:
        if len(tets) and tet_volumes(nodes, tets[:1])[0] < 0:
            tets = tets[:, [0, 2, 1, 3]]
        return nodes, tets if tets.dtype == np.int32 else tets.astype(np.int64)
    check_kept_surface(core_mesher, tets, tri, faces)
    vol = tet_volumes(nodes, tets)
    if (vol < 0).all():
        tets, vol = tets[:, [0, 2, 1, 3]], -vol
    if (vol <= 0).any():
        raise MeshingError(f"{name} produced {int((vol <= 0).sum())} non-positive tetrahedra")
    return nodes, tets if tets.dtype == np.int32 else tets.astype(np.int64)


def _warn(message: str) -> None:
    warnings.warn(message, stacklevel=3)


def start_child(core_mesher: str = PARAMS["core_mesher"].default) -> Child | None:
    """Return the core mesher's child started now, for `tetrahedralize` (HXT's; None for TetGen, whose
    child starts with its run)."""
    return hxt.start_child() if core_mesher == "hxt" else None


def _scaled(core_size: CoreSize | None, factor: float):
    """Return None, or (x -> factor × h(x), mode, gradation × factor): the mesher's size from the target edge."""
    if core_size is None:
        return None
    gradation = None if core_size.gradation is None else factor * core_size.gradation
    return (lambda x: factor * np.asarray(core_size.h(x), dtype=np.float64).reshape(-1)), core_size.mode, gradation


def check_kept_surface(core_mesher: str, tets: np.ndarray, triangles: np.ndarray, faces: np.ndarray | None = None) -> None:
    """Raise MeshingError naming the core mesher unless the boundary faces of `tets` (`faces`, or read
    off the tets when None) are exactly `triangles`."""
    if faces is None:
        faces = boundary_faces([CellBlock("tetra", tets, np.zeros(len(tets), dtype=np.int32))])[0]["triangle"]
    if not np.array_equal(face_keys(faces), face_keys(triangles)):
        raise MeshingError(f"{NAMES[core_mesher]} did not keep the surface: {len(faces)} boundary faces for "
                           f"{len(triangles)} input triangles; check the surface for self-intersections and slivers")


def mean_edge_lengths(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Return per point the mean length of its surface edges."""
    edges, _ = unique_edges(triangles)
    h = np.linalg.norm(points[edges[:, 0]] - points[edges[:, 1]], axis=1)
    return np.bincount(edges.ravel(), np.repeat(h, 2), len(points)) / np.bincount(edges.ravel(), minlength=len(points))
