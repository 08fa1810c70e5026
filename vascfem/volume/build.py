"""The linear volume mesh: prism boundary layer + core tetrahedra, with the checks that make it trusted.

`build_volume` grows the layer (`vascfem.volume.boundary_layer`), fills the inner surface with the
core mesher (`vascfem.volume.core`: TetGen or HXT), assembles the tagged cells and facets and checks the result:
every cell positive, the mesh conforming, its boundary exactly the facets, its volume the enclosed one.

That check also proves that the core kept the inner surface, so the core's own test of it (all its
faces hashed once more: 2.7 of 17 CPU s of checks at R_el 0.15) runs only when the check fails, to
name the core mesher as the cause. Why it is implied: cells that are all positive, share no face
three ways, have the facets as their boundary and the enclosed volume as theirs tile the domain
once; the wedges (built here) fill the layer, whose inner side is the inner surface, so the
tets fill the rest and their boundary faces are the inner surface. Without a layer the inner
surface is the surface and the two checks are the same.
"""


from __future__ import annotations

import threading
import time
from typing import Callable, Iterator

import numba
import numpy as np

from vascfem.errors import MeshingError
from vascfem.geometry.topology import index_dtype, signed_volume
from vascfem.model import CORE_ID, LAYER_ID, WALL_ID, CellBlock, Surface, VolumeMesh
from vascfem.options import Param, ParamGroup
from vascfem.volume.blocks import merge_by_type
from vascfem.volume import boundary_layer as layer_stage
from vascfem.volume import core
from vascfem.volume.child import Child
from vascfem.volume.boundary_layer import check_closed, check_no_self_intersections, grow_boundary_layer
from vascfem.volume.measures import (bezier_lower_bound, boundary_faces, face_keys,
                                     tet_volumes_and_min_dihedral_angles, wedge_edge_jacobians,
                                     wedge_volumes_from_jacobians)
from vascfem.volume.prism_split import split_quads, split_wedges
from vascfem.volume.core import CORE_TIMEOUT, tetrahedralize

PARAMS = ParamGroup("volume", "Layer cells", (
    Param("tetrahedralize_bl", bool, False, "split the prisms into tetrahedra, conformingly"),
))

CHECK_CHUNK = 1 << 16
"""Cells per pass of the per-cell measures in `check_volume_mesh`: their (cells, 6) and (cells, 3, 3)
tables took 0.5 GB at once at R_el 0.15 (the volumes are kept whole, so their sum is the same)."""

QUADRATIC_GROWTH = 16
"""Bound on the quadratic nodes per linear vertex: vertices + edges (~7 per vertex in a tet mesh) + quad
faces; cerebral_arteries at R_el 0.1 has 8.0."""

VOLUME_TOLERANCE = 1e-6
"""Relative volume mismatch that fails the mesh: with planar caps it is round-off (~1e-14); a cap
that is not flat shifts it by about its out-of-plane offset × the layer thickness × the rim length."""


def build_volume(surface: Surface, boundary_layer: int = layer_stage.PARAMS["boundary_layer"].default,
                 bl_thickness: float = layer_stage.PARAMS["bl_thickness"].default,
                 bl_ratio: float = layer_stage.PARAMS["bl_ratio"].default,
                 layer_coverage_min: float | None = layer_stage.PARAMS["layer_coverage_min"].default,
                 volume_factor: float = core.PARAMS["volume_factor"].default,
                 core_mesher: str = core.PARAMS["core_mesher"].default,
                 core_threads: int | None = core.PARAMS["core_threads"].default,
                 tetrahedralize_bl: bool = PARAMS["tetrahedralize_bl"].default,
                 timeout: float = CORE_TIMEOUT, core_size: core.CoreSize | None = None,
                 layer_work: Callable[[VolumeMesh], Iterator] | None = None,
                 child: Child | None = None) -> tuple[VolumeMesh, dict]:
    """Return (linear VolumeMesh, report) of the closed outward surface (wall 1, flat caps 2, ...).

    Cells: `tetra` (core, tag 1) and `wedge` (layer, tag 2; split into tetra tagged 2 when
    `tetrahedralize_bl`); facets: `triangle` (wall = the input wall triangles, caps) and `quad`
    (layer sidewalls in the caps), tagged with the surface ids, oriented outward; all int32 when the
    quadratic mesh's nodes will fit (`index_type`), else int64.
    Parameters: the `PARAMS` of `boundary_layer`, `core` and this module; `core_size`: an external
    size for the core inside (`vascfem.volume.core.CoreSize`). The report's `core_fallback`: the
    warning when HXT crashed and TetGen meshed the core (`vascfem.volume.core.tetrahedralize`).
    `layer_work(layer)`: a generator of work on the layer mesh (the wedge block, if any, and the facets,
    on the layer's points: the mesh's first points; ids of `index_type` of those points), its steps run
    on a thread of their own while the core mesher runs and the steps left after it here
    (`BackgroundSteps`; the quadratic upgrade's wall curving, `vascfem.highorder.curving`); the report's
    `layer_work_seconds` (from its start to its end) and `layer_work_after_core_seconds` (the part after
    the core) count in `volume_seconds`. `child`: the core mesher's child started earlier by the caller
    (`vascfem.volume.core.start_child(core_mesher)`; closed here), else one is started here.
    """
    layer_stage.PARAMS.check(boundary_layer=boundary_layer, bl_thickness=bl_thickness, bl_ratio=bl_ratio,
                             layer_coverage_min=layer_coverage_min)
    core.PARAMS.check(volume_factor=volume_factor, core_mesher=core_mesher, core_threads=core_threads)
    PARAMS.check(tetrahedralize_bl=tetrahedralize_bl)
    t0 = time.perf_counter()
    if child is None:
        child = core.start_child(core_mesher)  # its imports run beside the layer's growth
    try:
        return _build(surface, boundary_layer, bl_thickness, bl_ratio, layer_coverage_min, volume_factor, core_mesher,
                      core_threads, tetrahedralize_bl, timeout, core_size, child, t0, layer_work)
    finally:
        if child is not None:
            child.close()


def _build(surface, boundary_layer, bl_thickness, bl_ratio, layer_coverage_min, volume_factor, core_mesher,
           core_threads, tetrahedralize_bl, timeout, core_size, child, t0, layer_work) -> tuple[VolumeMesh, dict]:
    """`build_volume` with the core mesher's `child` started at t0."""
    report: dict = {}
    if boundary_layer:
        layer = grow_boundary_layer(surface, boundary_layer, bl_thickness, bl_ratio, layer_coverage_min)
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
    # the layer's blocks in the type of the layer's points: that of the whole mesh too unless the core's
    # nodes widen it (the layer work's kernels then see the types of the quadratic stage's)
    layer_index = index_type(len(points))
    layer_cells = [CellBlock("wedge", wedges.astype(layer_index), np.full(len(wedges), LAYER_ID))] \
        if len(wedges) else []
    tri_facets, tri_ids = [wall_tri, cap_tri], [np.full(len(wall_tri), WALL_ID), cap_ids]
    if len(wedges) and tetrahedralize_bl:
        layer_cells = [CellBlock("tetra", split_wedges(wedges).astype(layer_index),
                                 np.full(3 * len(wedges), LAYER_ID))]
        tri_facets.append(split_quads(quads))
        tri_ids.append(np.repeat(quad_ids, 2))
    facets = [CellBlock("triangle", np.concatenate(tri_facets).astype(layer_index), np.concatenate(tri_ids))]
    if len(quads) and not tetrahedralize_bl:
        facets.append(CellBlock("quad", quads.astype(layer_index), quad_ids))
    early: dict = {}

    def meanwhile():  # what needs no core tets, while the core mesher runs (the same values as later)
        if layer_work is not None:
            early["work"] = BackgroundSteps(layer_work(VolumeMesh(points, [b for b in layer_cells if b.type == "wedge"],
                                                                  facets)))
        # the layer's first points are the surface's (moved where the wall was unfolded, caps in plane)
        early["enclosed"] = signed_volume(points[:surface.n_points], surface.triangles)
        if len(wedges) and not tetrahedralize_bl:
            early["layer"] = cell_measures(points, CellBlock("wedge", wedges, np.full(len(wedges), LAYER_ID)))

    try:
        nodes, tets = tetrahedralize(inner, volume_factor, core_mesher, timeout=timeout, check=False,
                                     check_faces=False, core_size=core_size, core_threads=core_threads, child=child,
                                     meanwhile=meanwhile, warn=lambda message: report.update(core_fallback=message))
    except BaseException:
        if "work" in early:
            early["work"].cancel()
        raise
    t2 = time.perf_counter()
    if "work" in early:
        report["layer_work_seconds"], report["layer_work_after_core_seconds"] = early.pop("work").finish()
    used = np.unique(inner.triangles)
    index = index_type(len(points) + len(nodes) - len(used))
    # renumbered in place (mode="clip": unbuffered; every id is in range), not beside a second table
    tets = tets.astype(index, copy=not tets.flags.writeable)
    np.take(np.concatenate([used, len(points) + np.arange(len(nodes) - len(used))]).astype(index), tets, out=tets,
            mode="clip")
    points = np.concatenate([points, nodes[len(used):]])
    del nodes
    cells = [CellBlock("tetra", tets, np.full(len(tets), CORE_ID))]
    cells += [CellBlock(b.type, b.data.astype(index, copy=False), b.tags) for b in layer_cells]
    if len({b.type for b in cells}) < len(cells):  # merging copies: only when a type has two blocks
        cells = merge_by_type(cells)
    facets = [CellBlock(b.type, b.data.astype(index, copy=False), b.tags) for b in facets]
    mesh = VolumeMesh(points, cells, facets)
    try:
        report.update(check_volume_mesh(mesh, early["enclosed"], early.get("layer")))
    except MeshingError:
        core.check_kept_surface(core_mesher, tets, inner.triangles)
        raise
    report.update(layer_seconds=round(t1 - t0, 3), core_seconds=round(t2 - t1, 3),
                  volume_seconds=round(time.perf_counter() - t0, 3))
    return mesh, report


class BackgroundSteps:
    """Runs the steps of a generator (each `next` one step) on a thread of its own with one numba
    thread (the core mesher keeps the other core), until `finish` runs the rest on the calling thread
    with every numba thread.

    Not at a lower priority: a niced Python thread holds the GIL while it waits for a core, and on a
    machine others load the caller then waits for it (a niced thread, nice 10, at load 8: 25 s after
    the core on cerebral_arteries' defaults; at normal priority 0 s)."""

    def __init__(self, steps: Iterator):
        self._steps, self._lock = steps, threading.Lock()
        self._handed, self._done, self._error = False, False, None
        self._start = self._end = time.perf_counter()
        self._thread = threading.Thread(target=self._run, name="layer-work", daemon=True)
        self._thread.start()

    def _step(self) -> bool:
        """Run one step unless all have run; return whether one ran."""
        if self._done:
            return False
        try:
            next(self._steps)
            return True
        except StopIteration:
            self._done, self._end = True, time.perf_counter()
            return False

    def _run(self) -> None:
        try:
            numba.set_num_threads(1)
            while not self._handed:
                with self._lock:
                    if self._handed or not self._step():
                        return
        except BaseException as error:  # noqa: BLE001 - raised again on the caller's thread by finish
            self._error = error

    def cancel(self) -> None:
        """Let the thread stop after its current step (the core failed: the work is not needed)."""
        self._handed = True

    def finish(self) -> tuple[float, float]:
        """Return (seconds from the start to the last step, seconds of the steps run here) after running
        the steps left on this thread; an exception of a step is raised here."""
        t = time.perf_counter()
        self._handed = True
        with self._lock:
            if self._error is not None:
                raise self._error
            while self._step():
                pass
        self._thread.join()
        return self._end - self._start, max(self._end - t, 0.0)


def index_type(n_points: int):
    """Return the connectivity type of a linear mesh of `n_points` points: int32 (half the memory of the
    cells here and in the quadratic stage, which keeps it) when the quadratic mesh's nodes fit too,
    at most QUADRATIC_GROWTH × n_points, else int64."""
    return index_dtype(QUADRATIC_GROWTH * n_points)


def check_volume_mesh(mesh: VolumeMesh, enclosed_volume: float, layer: tuple | None = None) -> dict:
    """Return the quality summary of a linear mesh; raise MeshingError when a cell is not positive,
    the mesh is not conforming, the boundary is not the facets, or the volume is not the enclosed one.
    `layer`: the `cell_measures` of the mesh's wedge block, measured already (`build_volume` measures
    them while the core is meshed)."""
    vol, lower, report = 0.0, np.inf, {}
    for b in mesh.cells:
        volume, least, measures = layer if layer is not None and b.type == "wedge" else cell_measures(mesh.points, b)
        lower = min(lower, least)
        report.update(measures)
        vol += volume
        report[f"n_{b.type}"] = report.get(f"n_{b.type}", 0) + len(b.data)
    if lower <= 0:
        raise MeshingError(f"volume mesh has non-positive cells (min det J {lower:.3g})")
    bnd, over = boundary_faces(mesh.cells)
    if over:
        raise MeshingError(f"volume mesh is not conforming: {over} faces shared by more than two cells")
    for face_type, faces in bnd.items():
        block = mesh.block(face_type)
        facets = block.data if block is not None else faces[:0]
        if not np.array_equal(face_keys(faces), face_keys(facets)):
            raise MeshingError(f"volume mesh boundary ({len(faces)} {face_type} faces) is not the "
                               f"{len(facets)} {face_type} facets: the mesh is not conforming or has holes")
    rel = abs(vol - enclosed_volume) / enclosed_volume
    report.update(n_points=len(mesh.points), volume=vol, volume_rel_error=float(rel))
    if rel > VOLUME_TOLERANCE:
        raise MeshingError(f"mesh volume {vol:.9g} differs from the enclosed volume {enclosed_volume:.9g} "
                           f"(relative {rel:.2e}); the caps may not be planar")
    return report


def cell_measures(points: np.ndarray, block: CellBlock) -> tuple[float, float, dict]:
    """Return (the cells' volume, a lower bound of det J over them, their quality report) of one cell
    block of `check_volume_mesh`: tets' least dihedral angles per tag (core, layer), prisms' least
    scaled Jacobian."""
    report = {}
    if block.type == "tetra":
        v, dihedral = tet_volumes_and_min_dihedral_angles(points, block.data)
        lower = v.min() if len(v) else np.inf
        for tag, name in ((CORE_ID, "core"), (LAYER_ID, "layer")):
            angles = dihedral[block.tags == tag]
            if len(angles):
                report[f"{name}_tet_min_dihedral_deg"] = round(float(angles.min()), 3)
                report[f"{name}_tets_below_10deg"] = int((angles < 10).sum())
        return float(v.sum()), lower, report
    v, lower, shape = np.empty(len(block.data)), np.inf, np.inf
    for s in range(0, len(block.data), CHECK_CHUNK):
        f = wedge_edge_jacobians(points, block.data[s:s + CHECK_CHUNK])
        v[s:s + CHECK_CHUNK] = wedge_volumes_from_jacobians(f)
        lower = min(lower, bezier_lower_bound(f).min())
        corners = f[:, [0, 2]].reshape(len(f), -1)
        shape = min(shape, (corners.min(axis=1) / corners.max(axis=1)).min())
    report["prism_min_scaled_jacobian"] = round(float(shape), 4)
    return float(v.sum()), lower, report
