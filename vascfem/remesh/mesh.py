"""The remesher's working mesh: the capacity-sized arrays of the array half-edge mesh
(`vascfem.remesh.halfedge`) that the kernels edit, and their Python side.

`WorkingMesh` is built from a closed, consistently oriented Surface (twins, valences and outgoing
half-edges from the triangles; each vertex's kind from the number of entity ids around it; T0's
feature-line corners put back and FIXED), grown before a split pass, compacted after the collapses,
and turned back into a Surface. `MeshProjector` moves its points onto T0 (free points onto their
entity's triangles, rim points onto their rim) and carries the target edge length along.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from vascfem.errors import BadInputError, MeshingError
from vascfem.geometry.locator import Locator
from vascfem.geometry.projection import Projector
from vascfem.geometry.topology import unique_edges
from vascfem.model import Surface
from vascfem.remesh.halfedge import FIXED, FREE, RIM, entity_range, twins
from vascfem.remesh.split import split_pass


class WorkingMesh:
    """The working surface as capacity-sized arrays for the kernels (`vascfem.remesh.halfedge`)."""

    def __init__(self, P, L, VF, T, TID):
        nv, nt = len(P), len(T)
        self.nv_nt = np.array([nv, nt], dtype=np.int64)
        self.P, self.L, self.VF = P, L, VF.astype(np.int8)
        self.T, self.TID = T, TID.astype(np.int32)
        self.VA = np.ones(nv, dtype=np.bool_)
        self.TA = np.ones(nt, dtype=np.bool_)
        self.VNEW = np.zeros(nv, dtype=np.int8)
        self.RT = np.full(nv, -1, dtype=np.int64)
        """Reference triangle each vertex was last projected onto (a search hint)."""
        self._connect()

    @property
    def nv(self):
        return int(self.nv_nt[0])

    @property
    def nt(self):
        return int(self.nv_nt[1])

    @classmethod
    def from_surface(cls, surface: Surface, edge_length: np.ndarray, corners: np.ndarray | None = None) -> "WorkingMesh":
        """Return the working mesh of a closed surface, vertex kinds from the number of ids at each vertex;
        the vertex nearest each of the `corners` (points of T0's feature lines, kept by every earlier
        pass, moved by a Loop subdivision) is put back there and FIXED."""
        points, kinds = surface.points.copy(), vertex_kinds(surface)
        if corners is not None and len(corners):
            nearest = cKDTree(points).query(corners)[1]
            points[nearest], kinds[nearest] = corners, FIXED
        return cls(points, edge_length.copy(), kinds, surface.triangles.copy(), surface.ids.copy())

    def _connect(self):
        """Compute twins O, valences VAL and outgoing half-edges VH from T (closed manifold required).

        The twin of half-edge a→b is the one b→a (`halfedge.twins`); when some has none or a copy (open,
        non-manifold or not consistently oriented) the edge table says which."""
        T = self.T[: self.nt]
        if len(T) and T.min() >= 0 and T.max() < len(self.P):
            O, self.VH, self.VAL, ok = twins(np.ascontiguousarray(T, dtype=np.int64), len(self.P))
            if ok:
                self.O = np.empty(3 * len(self.T), dtype=np.int64)
                self.O[: len(O)] = O
                return
        half = np.stack([T, np.roll(T, -1, axis=1)], axis=2).reshape(-1, 2)
        edges, inverse = unique_edges(T)
        count = np.bincount(inverse, minlength=len(edges))
        if (count != 2).any():
            e = edges[np.flatnonzero(count != 2)[0]]
            raise BadInputError(
                f"the surface to remesh must be closed and manifold; edge {tuple(e)} at "
                f"{tuple(np.round(self.P[e[0]], 4))} has {count[count != 2][0]} triangles (cap the openings first)")
        order = np.argsort(inverse, kind="stable")
        first, second = order[0::2], order[1::2]
        if (half[first, 0] == half[second, 0]).any():
            raise BadInputError("the surface to remesh is not consistently oriented; run the surface check first")
        self.O = np.empty(3 * len(self.T), dtype=np.int64)
        self.O[first], self.O[second] = second, first
        self.VH = np.empty(len(self.P), dtype=np.int64)
        self.VH[half[:, 0]] = np.arange(len(half))
        self.VAL = np.bincount(edges.ravel(), minlength=len(self.P)).astype(np.int64)

    def reserve(self, nv: int, nt: int):
        """Grow the arrays to hold at least nv vertices and nt triangles."""
        def grow(a, n, fill=0):
            if len(a) >= n:
                return a
            out = np.full((n,) + a.shape[1:], fill, dtype=a.dtype)
            out[: len(a)] = a
            return out

        nv, nt = max(nv, len(self.P)), max(nt, len(self.T))
        self.P, self.L, self.VF = grow(self.P, nv), grow(self.L, nv, 1.0), grow(self.VF, nv)
        self.VA, self.VNEW, self.VH, self.VAL = grow(self.VA, nv), grow(self.VNEW, nv), grow(self.VH, nv), grow(self.VAL, nv)
        self.RT = grow(self.RT, nv, -1)
        self.T, self.TID, self.TA, self.O = grow(self.T, nt), grow(self.TID, nt), grow(self.TA, nt), grow(self.O, 3 * nt)

    def split(self, ratio: float, density: np.ndarray | None = None) -> int:
        """Run the split pass at the targets L / density (growing the arrays as needed; no density: L);
        return the number of splits. The new vertices' L is set when they are projected."""
        self.VNEW[:] = 0
        total = 0
        while True:
            self.reserve(2 * self.nv + 16, 2 * self.nt + 32)
            n0 = self.nv
            true_L = self.L[:n0].copy()
            self.L[:n0] /= _padded(density, n0)
            done = split_pass(self.P, self.L, self.VF, self.VAL, self.VH, self.VA, self.VNEW, self.RT, self.T,
                              self.TID, self.TA, self.O, self.nv_nt, ratio)
            self.L[:n0] = true_L
            if done >= 0:
                return total + done
            total += -done - 1

    def collapse_args(self, density: np.ndarray | None = None):
        """Return the collapse pass's mesh arguments, at the targets L / density (no density: L)."""
        return (self.P, self.L[: self.nv] / _padded(density, self.nv), self.VF, self.VAL, self.VH, self.VA, self.T, self.TID, self.TA, self.O, self.nv_nt)

    def flip_args(self):
        return (self.P, self.VF, self.VAL, self.VH, self.T, self.TID, self.TA, self.O, self.nv_nt)

    def relax_args(self):
        return (self.P, self.L, self.VF, self.VH, self.VA, self.T, self.TID, self.O, self.nv_nt)

    def compact(self):
        """Drop dead vertices and triangles, renumbering everything (order preserved)."""
        nv, nt = self.nv, self.nt
        vkeep = np.flatnonzero(self.VA[:nv])
        tkeep = np.flatnonzero(self.TA[:nt])
        vmap = np.full(nv, -1, dtype=np.int64)
        vmap[vkeep] = np.arange(len(vkeep))
        tmap = np.full(nt, -1, dtype=np.int64)
        tmap[tkeep] = np.arange(len(tkeep))
        O = self.O[: 3 * nt].reshape(-1, 3).take(tkeep, axis=0).ravel()  # `take`: about twice as fast as indexing
        self.O = 3 * tmap.take(O // 3) + O % 3
        VH = self.VH.take(vkeep)
        self.VH = 3 * tmap.take(VH // 3) + VH % 3
        self.T = vmap.take(self.T.take(tkeep, axis=0))
        self.TID, self.TA = self.TID.take(tkeep), self.TA.take(tkeep)
        self.P, self.L, self.VF = self.P.take(vkeep, axis=0), self.L.take(vkeep), self.VF.take(vkeep)
        self.VA, self.VNEW, self.VAL, self.RT = (a.take(vkeep) for a in (self.VA, self.VNEW, self.VAL, self.RT))
        self.nv_nt[:] = len(vkeep), len(tkeep)

    def entity_of_vertices(self) -> tuple[np.ndarray, np.ndarray]:
        """Return the smallest and largest entity id of the triangles at each vertex."""
        return entity_range(self.T, self.TID, self.TA, self.nv_nt)

    def surface(self) -> Surface:
        """Return the compacted working mesh as a Surface with point data TargetEdgeLength."""
        self.compact()
        return Surface(self.P.copy(), self.T.copy(), self.TID.copy(), {"TargetEdgeLength": self.L.copy()})


def vertex_kinds(surface: Surface) -> np.ndarray:
    """Return FREE / RIM / FIXED per point: how many distinct entity ids its triangles have (1, 2, ≥ 3).

    A point whose smallest and largest id agree has one; the distinct ids are counted only at the others
    (the rims, a small share of the points)."""
    ids = surface.ids.astype(np.int64)
    corners = surface.triangles.astype(np.int64).ravel()
    corner_ids = np.repeat(ids, 3)
    lo = np.full(surface.n_points, np.iinfo(np.int64).max)
    hi = np.full(surface.n_points, np.iinfo(np.int64).min)
    np.minimum.at(lo, corners, corner_ids)
    np.maximum.at(hi, corners, corner_ids)
    mixed = np.flatnonzero(lo[corners] != hi[corners])
    count = np.ones(surface.n_points, dtype=np.int64)
    if len(mixed):
        span = int(ids.max() - ids.min()) + 1
        pairs = np.unique(corners[mixed] * span + corner_ids[mixed] - ids.min())
        count = np.where(lo == hi, 1, np.bincount(pairs // span, minlength=surface.n_points))
    return np.select([count <= 1, count == 2], [FREE, RIM], FIXED).astype(np.int8)


class MeshProjector:
    """Projection of the working mesh onto T0 (`vascfem.geometry.projection.Projector`), carrying the
    target edge length along: free points onto their entity's triangles, rim points onto their rim."""

    def __init__(self, reference: Surface, edge_length: np.ndarray, locator: Locator, projector: Projector | None = None):
        self.projector = projector or Projector(reference, locator)
        self.edge_length = edge_length

    def at(self, edge_length: np.ndarray) -> "MeshProjector":
        """Return the projector onto the same T0 that carries another target edge length along (its rims shared)."""
        return MeshProjector(self.projector.reference, edge_length, self.projector.locator, self.projector)

    def project(self, mesh: WorkingMesh, which: np.ndarray):
        """Move the vertices `which` of the mesh onto T0 and update their target edge length."""
        lo, hi = mesh.entity_of_vertices()
        kinds = mesh.VF[: mesh.nv]
        free = np.flatnonzero(which & (kinds == FREE))
        if len(free):
            c = self.projector.onto_entities(mesh.P.take(free, axis=0), lo.take(free), hint=mesh.RT.take(free))
            mesh.P[free], mesh.RT[free] = c.points, c.triangle
            mesh.L[free] = self.projector.locator.interpolate(self.edge_length, c)
        rim = np.flatnonzero(which & (kinds == RIM))
        if len(rim):
            try:
                c = self.projector.onto_rims(mesh.P[rim], lo[rim], hi[rim])
            except BadInputError:
                raise MeshingError("a rim vertex lost its rim (internal error of the remesher)") from None
            mesh.P[rim] = c.points
            mesh.L[rim] = c.interpolate(self.edge_length)


def _padded(density: np.ndarray | None, n: int) -> np.ndarray:
    """Return the density for n vertices, 1 for the vertices added since it was computed (all if None)."""
    density = np.zeros(0) if density is None else density
    return np.r_[density, np.ones(n - len(density))]
