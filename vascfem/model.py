"""The plain data that travels from stage to stage: surfaces, openings, the volume mesh, the stage log.

Like meshio's `Mesh`, these are arrays you can inspect; the stages are functions in their own
modules, and `MeshModel` only holds their results and the log of what ran.
"""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from vascfem.base.memory import span

WALL_ID = 1
"""Facet id of the vessel wall; caps get 2, 3, ... (VMTK-compatible)."""

CORE_ID = 1
"""Cell region id of the core tetrahedra."""

LAYER_ID = 2
"""Cell region id of the boundary-layer cells."""

CELL_REGION_NAMES = {CORE_ID: "core", LAYER_ID: "boundary_layer"}


@dataclass
class Surface:
    """A triangle surface: points (n, 3), triangles (m, 3), one entity id per triangle."""

    points: np.ndarray
    triangles: np.ndarray
    ids: np.ndarray | None = None
    point_data: dict[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self):
        self.points = np.ascontiguousarray(self.points, dtype=np.float64).reshape(-1, 3)
        self.triangles = np.ascontiguousarray(self.triangles, dtype=np.int64).reshape(-1, 3)
        if self.ids is None:
            self.ids = np.full(len(self.triangles), WALL_ID, dtype=np.int32)
        self.ids = np.ascontiguousarray(self.ids, dtype=np.int32)

    @property
    def n_points(self) -> int:
        return len(self.points)

    @property
    def n_triangles(self) -> int:
        return len(self.triangles)

    def copy(self) -> "Surface":
        return Surface(
            self.points.copy(),
            self.triangles.copy(),
            self.ids.copy(),
            {k: v.copy() for k, v in self.point_data.items()},
        )


@dataclass
class Opening:
    """An open end of the vessel: its rim loop on the wall and the flat cap that closes it."""

    rim: np.ndarray
    """Vertex ids of the boundary loop, in order."""
    center: np.ndarray
    normal: np.ndarray
    """Unit normal pointing out of the vessel."""
    radius: float
    """Mean distance of the rim points to the centre."""
    area: float
    """Area of the flat disc spanned by the rim."""
    cap_id: int = 0
    """Facet id of the cap: 2, 3, ... (0 until capped)."""
    role: str = "outlet"
    """"inlet" or "outlet"."""

    @property
    def name(self) -> str:
        return "inlet" if self.role == "inlet" else f"outlet_{self.cap_id - 2}"


@dataclass
class CellBlock:
    """Cells of one type (meshio names: tetra, wedge, tetra10, wedge18, triangle, quad, triangle6,
    quad9) in the internal node order of `vascfem.elements`, with one tag per cell (region id for
    volume cells, boundary id for facets).

    `data` is int64, or int32 when given as int32 (half the memory: a stage whose node count fits may
    hand over int32 connectivity); every writer and reader of a block takes either, and the files
    are the same."""

    type: str
    data: np.ndarray
    tags: np.ndarray

    def __post_init__(self):
        data = np.asarray(self.data)
        self.data = np.ascontiguousarray(data, dtype=np.int32 if data.dtype == np.int32 else np.int64)
        self.tags = np.ascontiguousarray(self.tags, dtype=np.int32)


@dataclass
class VolumeMesh:
    """A linear or quadratic mixed volume mesh with tagged boundary facets.

    For order 2 the first `n_vertices` points are the corner vertices, so the P1 mesh of a
    P2-P1 pair is those points with the corner columns of each cell.
    """

    points: np.ndarray
    cells: list[CellBlock]
    facets: list[CellBlock]
    order: int = 1
    n_vertices: int | None = None
    facet_names: dict[int, str] = field(default_factory=dict)
    cell_names: dict[int, str] = field(default_factory=lambda: dict(CELL_REGION_NAMES))

    def __post_init__(self):
        self.points = np.ascontiguousarray(self.points, dtype=np.float64)
        if self.n_vertices is None:
            self.n_vertices = len(self.points)

    def block(self, cell_type: str) -> CellBlock | None:
        """Return the cell or facet block of this type, or None."""
        for b in self.cells + self.facets:
            if b.type == cell_type:
                return b
        return None

    def corner_mesh(self) -> "VolumeMesh":
        """Return the order-1 mesh of the corner vertices (the P1 mesh of a P2-P1 pair: straight edges)."""
        from vascfem.elements import LINEAR, N_CORNERS

        def corners(b: CellBlock) -> CellBlock:
            linear = LINEAR.get(b.type, b.type)
            return CellBlock(linear, b.data[:, :N_CORNERS[linear]], b.tags)

        return VolumeMesh(self.points[:self.n_vertices], [corners(b) for b in self.cells],
                          [corners(b) for b in self.facets], order=1, n_vertices=self.n_vertices,
                          facet_names=dict(self.facet_names), cell_names=dict(self.cell_names))


@dataclass
class StageRecord:
    """One entry of the stage log."""

    name: str
    params: dict[str, Any]
    seconds: float
    counts: dict[str, Any]
    peak_mb: float | None = None
    """The peak resident set of this process during the stage (`vascfem.base.memory`), MB."""


@dataclass
class MeshModel:
    """The state of one vessel through the pipeline.

    `reference` is T0 as prepared (read, scaled, merged, checked, its ends opened or cut, optionally
    Loop-subdivided, flow extensions grown); no stage after that modifies it. `capped` is T0 closed by flat caps; `surface` is the working surface T with entity
    ids (wall 1, caps 2, ...), remeshed by the remeshing stage. Later stages fill `centerlines`,
    `sizing` (target edge length per point of `capped`) and `volume`; each stage's record of what it
    found or made (`check`, `remesh_stats`) is kept beside its result.
    """

    reference: Surface
    surface: Surface
    openings: list[Opening] = field(default_factory=list)
    capped: Surface | None = None
    """T0 closed with its flat caps (ids 1, 2, ...): what the remesher and the quadratic upgrade
    project onto, and where the sizing field lives (one value per point)."""
    centerlines: Any = None
    """`vascfem.centerlines.compute.Centerlines`, or None (constant sizing needs none)."""
    sizing: np.ndarray | None = None
    """Target edge length per point of `capped`."""
    size_field: Any = None
    """The external size field h(x) the sizing stage read (`--size-field`, `vascfem adapt`), or None;
    the core follows it inside."""
    volume: VolumeMesh | None = None
    check: Any = None
    """`vascfem.surface.check.CheckReport` of T0: repairs, notes, counts."""
    remesh_stats: Any = None
    """`vascfem.remesh.driver.RemeshStats` of the remeshed surface."""
    features: Any = None
    """`vascfem.geometry.features.Patches` of `capped`: the feature-line patches the remesher kept
    (the quadratic upgrade puts the nodes of edges along them onto their polylines)."""
    ahead: Any = None
    """`vascfem.centerlines.ahead.Ahead`: the child computing the centerlines beside the check and the ends
    stage, until the centerlines stage takes them (None otherwise)."""
    core_child: Any = None
    """`vascfem.volume.child.Child`: the core mesher's child, started before the centerlines stage so that its
    imports run beside them (`vascfem.pipeline.run_pipeline`), until the volume stage takes it (None otherwise)."""
    curving: Any = None
    """`vascfem.highorder.curving.WallCurving` of `volume`'s layer: the volume stage computes it while the
    core is meshed, the quadratic stage uses it (and drops it)."""
    ends: list = field(default_factory=list)
    """`vascfem.surface.ends.EndCut` per vessel end the ends stage opened or cut."""
    extensions: list = field(default_factory=list)
    """`vascfem.surface.extensions.Extension` per vessel end given a flow extension."""
    source: str | None = None
    scale: float = 1.0
    warnings: list[str] = field(default_factory=list)
    log: list[StageRecord] = field(default_factory=list)

    @property
    def facet_names(self) -> dict[int, str]:
        """Boundary id -> name: wall, inlet, outlet_1, ..."""
        names = {WALL_ID: "wall"}
        names.update({o.cap_id: o.name for o in self.openings if o.cap_id})
        return names

    @contextmanager
    def stage(self, name: str, **params):
        """Time a stage, measure its peak memory and append it to the log; the body fills the yielded `counts` dict."""
        counts: dict[str, Any] = {}
        with span() as spent:
            yield counts
        self.log.append(StageRecord(name, params, spent["seconds"], counts, spent["peak_mb"]))

    def warn(self, message: str) -> None:
        """Keep a warning for the summary and the report."""
        self.warnings.append(message)


# The names of cell-region and boundary ids as every writer spells them.

def default_facet_name(facet_id: int) -> str:
    """Return the name of a boundary id by the cap-id convention: 1 wall, 2 inlet, k >= 3 outlet_<k-2>."""
    return {WALL_ID: "wall", 2: "inlet"}.get(facet_id, f"outlet_{facet_id - 2}" if facet_id > 2 else f"boundary_{facet_id}")


def facet_names(mesh: VolumeMesh) -> dict[int, str]:
    """Return boundary id -> name for every facet id used: mesh.facet_names, else the default."""
    used = np.unique(np.concatenate([b.tags for b in mesh.facets])) if mesh.facets else []
    return {int(i): mesh.facet_names.get(int(i), default_facet_name(int(i))) for i in used}


def cell_names(mesh: VolumeMesh) -> dict[int, str]:
    """Return region id -> name for every cell region id used (core, boundary_layer; else region_<id>)."""
    used = np.unique(np.concatenate([b.tags for b in mesh.cells]))
    return {int(i): mesh.cell_names.get(int(i), f"region_{int(i)}") for i in used}
