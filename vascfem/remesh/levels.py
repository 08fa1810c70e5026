"""The remesher's levels and iterations: the working mesh taken from T0 (or from the subdivided
coarse level) to the target field by split / collapse / flip / relax iterations, each pass followed
by the projection of the points it moved onto T0.

One iteration (Botsch–Kobbelt): split edges longer than 1.4·L, collapse edges shorter than 0.8·L
(Botsch–Kobbelt's 4/3 and 4/5 leave the median edge at ≈ 0.94·L on our models; 1.4 centres it),
flip edges towards valence 6, relax vertices in their tangent plane and project them onto T0.
Split and collapse compare each edge with L/ρ̄, ρ̄ the local density (the mean edge/target over about
three rings, `_local_density`): any uniform edge/target inside the 0.8–1.4 band is stable, so without
ρ̄ a region keeps whatever its start gave it (0.90–1.14 × L inside a refinement sphere on the carotid,
0.98 outside it); with ρ̄ the band moves until the region's mean edge/target is 1 (0.99–1.00 inside).
Iterations stop when each kind of operation touches at most `settled_share` of the vertices
(the mesh has settled) or after `max_iterations`; then a few relaxation passes with angle flips, and at
the end the edges whose opposite angles sum to more than π are flipped (`delaunay_pass`).
Two levels (`coarse_factor` c = 2): the iterations first run from T0 to the target c·L, that mesh
gets one Loop subdivision (every new vertex has valence 6) and is projected onto T0, and the
iterations run again to L. Started from T0 directly, the collapses leave 5–7 dislocations that
flips cannot remove (≈ 76% valence 6); the subdivided coarse mesh keeps c⁻² of them (≈ 92%).
The parameters (`p`) are those of `vascfem.remesh.driver.PARAMS`.
"""

from __future__ import annotations

import numpy as np

from vascfem.base.jit import kernel
from vascfem.errors import MeshingError
from vascfem.geometry.locator import Locator
from vascfem.geometry.parallel import run_ranges
from vascfem.geometry.topology import frobenius_aspect_ratio, unique_edges
from vascfem.model import Surface
from vascfem.remesh.collapse import collapse_pass
from vascfem.remesh.flip import delaunay_pass, flip_pass
from vascfem.remesh.halfedge import FIXED
from vascfem.remesh.mesh import MeshProjector, WorkingMesh
from vascfem.remesh.relax import relaxed_points, turned_triangles
from vascfem.surface.subdivision import loop_subdivide

COARSE_MIN_SHARE, COARSE_MAX_F = 0.98, 2.0
"""A coarse-level mesh with f ≤ 1.2 for fewer triangles, or a larger max f, is not used as the start."""

DENSITY_STEPS = 10
"""Neighbour averagings of the local density ρ̄ (about 3 rings around each vertex): on the carotid with a
refinement sphere, 4 and 25 give the same edge/target inside and outside it to ±2%."""


def _coarse_start(reference, edge_length, corners, locator, projector, p, cos_turn) -> tuple[WorkingMesh | None, list[dict]]:
    """Return (the working mesh at L from the coarse level, its iterations), or (None, ...) when the
    coarse level is off or its mesh is poor (`COARSE_MIN_SHARE`, `COARSE_MAX_F`: the coarse target
    is too long for the vessel), in which case remeshing starts from T0."""
    if p["coarse_factor"] <= 1:
        return None, []
    coarse_length = p["coarse_factor"] * edge_length
    mesh = WorkingMesh.from_surface(reference, coarse_length, corners)
    history = _iterate(mesh, projector.at(coarse_length), p, cos_turn)
    coarse = mesh.surface()
    f = frobenius_aspect_ratio(coarse.points, coarse.triangles)
    if (f <= 1.2).mean() < COARSE_MIN_SHARE or f.max() > COARSE_MAX_F:
        return None, history
    start = loop_subdivide(coarse, 1)
    mesh = WorkingMesh.from_surface(start, start.point_data["TargetEdgeLength"] / p["coarse_factor"], corners)
    projector.project(mesh, mesh.VF[: mesh.nv] != FIXED)
    return mesh, history


def _iterate(mesh: WorkingMesh, projector: MeshProjector, p: dict, cos_turn: float) -> list[dict]:
    """Run split / collapse / flip / relax iterations until settled, then the final relaxations;
    return the operation counts of each iteration."""
    flip_pass(*mesh.flip_args(), cos_turn, p["max_dihedral_change"], True, 1000)
    history = []
    for iteration in range(p["max_iterations"]):
        density = _local_density(mesh)
        ops = dict(split=mesh.split(p["split_ratio"], density))
        projector.project(mesh, mesh.VNEW[: mesh.nv].astype(bool))
        ops["collapse"] = collapse_pass(*mesh.collapse_args(density), p["collapse_ratio"],
                                        p["split_ratio"], cos_turn, p["min_valence"], p["max_valence"],
                                        p["valence_collapse_ratio"])
        mesh.compact()
        ops["flip"] = _flip_until_settled(mesh, cos_turn, p["max_dihedral_change"], p["flip_sweeps"])
        ops["flip"] += flip_pass(*mesh.flip_args(), cos_turn, p["max_dihedral_change"], True, 0)
        _relax(mesh, projector, p["relax_step"], cos_turn)
        history.append(ops)
        if iteration >= 2 and max(ops.values()) <= p["settled_share"] * mesh.nv:
            break
    for _ in range(p["final_relaxations"]):
        flip_pass(*mesh.flip_args(), cos_turn, p["max_dihedral_change"], True, 0)
        _relax(mesh, projector, p["relax_step"], cos_turn)
    return history


def run_levels(reference: Surface, edge_length: np.ndarray, corners: np.ndarray, locator: Locator, p: dict,
               cos_turn: float) -> tuple[WorkingMesh, list[dict], list[dict], bool, MeshProjector]:
    """Return (the working mesh remeshed from T0 to the field, its iterations, the coarse level's, whether
    the coarse level was the start, its projector)."""
    projector = MeshProjector(reference, edge_length, locator)
    mesh, coarse_history = _coarse_start(reference, edge_length, corners, locator, projector, p, cos_turn)
    coarse_used = mesh is not None
    if not coarse_used:
        mesh = WorkingMesh.from_surface(reference, edge_length, corners)
    history = _iterate(mesh, projector, p, cos_turn)
    history[-1]["delaunay_flip"] = _delaunay_flips(mesh, projector, p, cos_turn)
    return mesh, history, coarse_history, coarse_used, projector


def _local_density(mesh: WorkingMesh) -> np.ndarray:
    """Return ρ̄ per vertex of the compact mesh, clipped to [0.7, 1.4]: the mean
    edge / target r_e = |e| / ((L_a + L_b)/2) of its edges, then `DENSITY_STEPS` times
    ρ̄_v ← (ρ̄_v + Σ_neighbours ρ̄_w) / (1 + valence_v) (`_averaged`)."""
    rho, valence, start, neighbour = _density_terms(_edges(mesh), mesh.P, mesh.L, mesh.nv)
    new = np.empty_like(rho)
    for _ in range(DENSITY_STEPS):  # each vertex reads only the step before: ranges on all cores, the same sums
        run_ranges(lambda lo, hi: _averaged(rho, valence, start, neighbour, lo, hi, new), len(rho))
        rho, new = new, rho
    return np.clip(rho, 0.7, 1.4)


@kernel()
def _density_terms(edges, P, L, nv):
    """Return (the mean edge / target ρ per vertex, valences, the CSR start and neighbour lists) from the
    sorted edges (a < b): each sum in the order of the edges, each neighbour list ascending."""
    m = len(edges)
    valence = np.zeros(nv, np.int64)
    rho = np.zeros(nv)
    for e in range(m):
        a, b = edges[e, 0], edges[e, 1]
        d0, d1, d2 = P[a, 0] - P[b, 0], P[a, 1] - P[b, 1], P[a, 2] - P[b, 2]
        r = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2) / ((L[a] + L[b]) / 2.0)
        rho[a] += r
        rho[b] += r
        valence[a] += 1
        valence[b] += 1
    start = np.zeros(nv + 1, np.int64)
    for v in range(nv):
        rho[v] /= max(valence[v], 1)
        start[v + 1] = start[v] + valence[v]
    fill = start[:-1].copy()
    neighbour = np.empty(2 * m, np.int64)
    for e in range(m):  # sorted edges: each vertex meets its smaller neighbours first, each list ascends
        a, b = edges[e, 0], edges[e, 1]
        neighbour[fill[a]] = b
        fill[a] += 1
        neighbour[fill[b]] = a
        fill[b] += 1
    return rho, valence, start, neighbour


@kernel(nogil=True)
def _averaged(rho, valence, start, neighbour, lo, hi, new):
    """Write one averaging of ρ̄ at the vertices lo..hi to new: (ρ̄_v + Σ_neighbours ρ̄_w) / (1 + valence_v),
    the neighbours summed by index."""
    for v in range(lo, hi):
        total = 0.0
        for i in range(start[v], start[v + 1]):
            total += rho[neighbour[i]]
        new[v] = (rho[v] + total) / (1.0 + valence[v])


def _edges(mesh: WorkingMesh) -> np.ndarray:
    """Return the edges (a < b) of mesh.T[:nt] sorted by (a, b), as `unique_edges` gives them: on a compact mesh
    each edge is read off its half-edge h < O[h] and the keys are sorted (half the keys, no inverse)."""
    nt = mesh.nt
    if not mesh.TA[:nt].all():
        return unique_edges(mesh.T[:nt])[0]
    T, O = mesh.T[:nt], mesh.O[: 3 * nt]
    h = np.flatnonzero(np.arange(3 * nt) < O)
    a, b = T[h // 3, h % 3], T[h // 3, (h % 3 + 1) % 3]
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    n = int(hi.max()) + 1 if len(hi) else 1
    key = np.sort(lo * n + hi)
    return np.stack([key // n, key % n], axis=1)


def _flip_until_settled(mesh: WorkingMesh, cos_turn: float, max_dihedral_change: float, sweeps: int) -> int:
    """Run valence flip passes until one flips nothing (at most `sweeps`); return the number of flips.
    After the first, each pass judges only the edges the one before touched (`flip_pass`: the same flips)."""
    total, todo = 0, None
    for _ in range(sweeps):
        touched = np.zeros(3 * mesh.nt, dtype=np.bool_)
        flips = flip_pass(*mesh.flip_args(), cos_turn, max_dihedral_change, False, 0, todo, touched)
        total += flips
        if flips == 0:
            break
        todo = touched
    return total


def _delaunay_flips(mesh: WorkingMesh, projector: MeshProjector, p: dict, cos_turn: float) -> int:
    """Flip the edges whose opposite angles sum to more than π (`delaunay_pass`), relax the corners of the
    flipped pairs (only those: the rest of the mesh stays as it is) and flip again; return the flips.
    The relaxation evens out the pairs the flips made (cerebral_aneurysm: its pair at f 1.42 and 1.11 became
    1.03 and 1.38 by the flip; relaxed, the surface's largest f is 1.35)."""
    moved = np.zeros(mesh.nv, dtype=np.bool_)
    flips = delaunay_pass(*mesh.flip_args(), cos_turn, p["max_dihedral_change"], moved)
    if flips:
        _relax(mesh, projector, p["relax_step"], cos_turn, only=moved)
        flips += delaunay_pass(*mesh.flip_args(), cos_turn, p["max_dihedral_change"], moved)
    return flips


def _relax(mesh: WorkingMesh, projector: MeshProjector, step: float, cos_turn: float,
           only: np.ndarray | None = None) -> None:
    """Relax all vertices (or those `only` marks) tangentially, project them, and undo moves that turn a
    triangle too far."""
    old = mesh.P[: mesh.nv].copy()
    old_L = mesh.L[: mesh.nv].copy()
    relaxed = relaxed_points(*mesh.relax_args(), step)
    moving = mesh.VF[: mesh.nv] != FIXED
    if only is not None:
        relaxed[~only] = old[~only]
        moving &= only
    mesh.P[: mesh.nv] = relaxed
    projector.project(mesh, moving)
    while True:  # each round restores at least one more vertex, so this ends
        bad = turned_triangles(old, mesh.P, mesh.T, mesh.TA, mesh.nv_nt, cos_turn)
        back = np.unique(mesh.T[: mesh.nt][bad])
        back = back[(mesh.P[back] != old[back]).any(axis=1)]
        if len(back) == 0:
            if bad.any():
                raise MeshingError("relaxation turned a triangle that no undo restores (internal error of the remesher)")
            return
        mesh.P[back], mesh.L[back] = old[back], old_L[back]
