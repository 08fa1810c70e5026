"""The tube function of a centerline: for each point, the nearest centerline sphere in power distance.

A centerline is a polyline of spheres (p_k, r_k), i.e. a line (x, y, z, i·r) in 4-D. For one segment
(p0, r0)–(p1, r1) and a point x (DESIGN.md, the seed's Eq. 7–8 with the square the print lacks):

    τ = [(p1−p0)·(x−p0) + r0·(r1−r0)] / [|p1−p0|² − (r1−r0)²],  clamped to [0, 1],
    c = p0 + τ·Δp,  r = r0 + τ·Δr,  F = |x − c|² − r².

F(τ) is a quadratic in τ with leading coefficient |Δp|² − Δr². When that is positive, the clamped τ is
the exact minimiser over the segment. When it is ≤ 0 (one sphere inside the next) F is concave or
linear and its minimum is at an endpoint: we evaluate both and keep the smaller (VMTK picks one
silently). The tube function is min F over all segments; D_c = |x − c*| and R_c = r* there.

Pruning: a ball (centre C, radius ρ) holding segments whose spheres have radius ≤ R bounds F from
below by max(0, |x−C|−ρ)² − R². Three levels of balls: each segment's, chunks of CHUNK consecutive
segments (of one line, so they are compact), groups of CHUNK chunks; a ball is opened only when
its bound is below the best F found so far. The first candidate is the segment whose midpoint is
nearest (KD-tree), so the bound is tight from the start. The kernel is one numba loop over points
(in parallel for large inputs), exact, not approximate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
from scipy.spatial import cKDTree

from vascfem.base.jit import kernel

CHUNK = 16
"""Consecutive segments per pruning chunk."""


@dataclass
class TubeResult:
    """Per query point: F, D_c, R_c, the minimising segment, its τ, and the centre c* there."""

    value: np.ndarray
    distance: np.ndarray
    radius: np.ndarray
    segment: np.ndarray
    tau: np.ndarray
    closest: np.ndarray


@kernel()
def _segment_power(x, p0, r0, p1, r1):
    """Return (F, τ): the minimum over τ ∈ [0, 1] of |x − c(τ)|² − r(τ)² on one segment."""
    d0, d1, d2 = p1[0] - p0[0], p1[1] - p0[1], p1[2] - p0[2]
    e0, e1, e2 = x[0] - p0[0], x[1] - p0[1], x[2] - p0[2]
    dr = r1 - r0
    denom = d0 * d0 + d1 * d1 + d2 * d2 - dr * dr
    if denom > 0.0:
        tau = (d0 * e0 + d1 * e1 + d2 * e2 + r0 * dr) / denom
        tau = min(max(tau, 0.0), 1.0)
    else:
        f0 = e0 * e0 + e1 * e1 + e2 * e2 - r0 * r0
        g0, g1, g2 = x[0] - p1[0], x[1] - p1[1], x[2] - p1[2]
        f1 = g0 * g0 + g1 * g1 + g2 * g2 - r1 * r1
        tau = 0.0 if f0 <= f1 else 1.0
    a0, a1, a2 = e0 - tau * d0, e1 - tau * d1, e2 - tau * d2
    r = r0 + tau * dr
    return a0 * a0 + a1 * a1 + a2 * a2 - r * r, tau


@kernel()
def _ball_bound(x, centre, rho, rmax):
    """Return the lower bound max(0, |x − C| − ρ)² − R² of F over a ball of segments."""
    d = np.sqrt((x[0] - centre[0]) ** 2 + (x[1] - centre[1]) ** 2 + (x[2] - centre[2]) ** 2) - rho
    d = max(d, 0.0)
    return d * d - rmax * rmax


@kernel()
def _tube_point(xi, s, p0, r0, p1, r1, seg_c, seg_rho, seg_rmax, chunk_c, chunk_rho, chunk_rmax,
                group_c, group_rho, group_rmax):
    """Return (F, segment, τ) at one point: the exact minimum over all segments, starting from segment s.

    (centre, radius, largest sphere radius) of three levels of bounding balls: segments, chunks of
    CHUNK segments, groups of CHUNK chunks; a ball is opened only when its bound is below the best F.
    """
    f, t = _segment_power(xi, p0[s], r0[s], p1[s], r1[s])
    for g in range(len(group_c)):
        if _ball_bound(xi, group_c[g], group_rho[g], group_rmax[g]) >= f:
            continue
        for c in range(g * CHUNK, min((g + 1) * CHUNK, len(chunk_c))):
            if _ball_bound(xi, chunk_c[c], chunk_rho[c], chunk_rmax[c]) >= f:
                continue
            for k in range(c * CHUNK, min((c + 1) * CHUNK, len(p0))):
                if _ball_bound(xi, seg_c[k], seg_rho[k], seg_rmax[k]) >= f:
                    continue
                fk, tk = _segment_power(xi, p0[k], r0[k], p1[k], r1[k])
                if fk < f:
                    f, t, s = fk, tk, k
    return f, s, t


@kernel(parallel=True)
def _tube_parallel(x, start, out_f, out_s, out_t, *geometry):
    """Fill (F, segment, τ) for every point, points in parallel."""
    for i in numba.prange(len(x)):
        out_f[i], out_s[i], out_t[i] = _tube_point(x[i], start[i], *geometry)


@kernel()
def _tube_serial(x, start, out_f, out_s, out_t, *geometry):
    """Fill (F, segment, τ) for every point, one after the other."""
    for i in range(len(x)):
        out_f[i], out_s[i], out_t[i] = _tube_point(x[i], start[i], *geometry)


PARALLEL_MIN_POINTS = 20000
"""Fewer query points run the serial kernel (a parallel launch costs more than it saves)."""


def centerline_segments(cl) -> np.ndarray:
    """Return the segments (s, 2) of all lines of `cl` as pairs of point indices, line by line."""
    pairs = [np.stack([line[:-1], line[1:]], axis=1) for line in cl.lines if len(line) > 1]
    return np.concatenate(pairs).astype(np.int64) if pairs else np.zeros((0, 2), dtype=np.int64)


def tube_function(points, cl) -> TubeResult:
    """Return the tube function of centerlines `cl` at `points`: F = min_segments |x−c(τ)|² − r(τ)², with D_c, R_c."""
    x = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    seg = centerline_segments(cl)
    if len(seg) == 0:
        raise ValueError("tube_function needs centerlines with at least one segment")
    cp = np.ascontiguousarray(cl.points, dtype=np.float64)
    cr = np.ascontiguousarray(cl.radius, dtype=np.float64)
    p0, p1, r0, r1 = cp[seg[:, 0]], cp[seg[:, 1]], cr[seg[:, 0]], cr[seg[:, 1]]
    segments = (0.5 * (p0 + p1), 0.5 * np.linalg.norm(p1 - p0, axis=1), np.maximum(r0, r1))
    chunks = _parent_balls(*segments)
    groups = _parent_balls(*chunks)
    start = cKDTree(segments[0]).query(x, k=1, workers=-1)[1].astype(np.int64) if len(x) else np.zeros(0, np.int64)
    f, s, t = np.empty(len(x)), np.empty(len(x), dtype=np.int64), np.empty(len(x))
    kernel = _tube_parallel if len(x) >= PARALLEL_MIN_POINTS else _tube_serial
    kernel(x, start, f, s, t, p0, r0, p1, r1, *segments, *chunks, *groups)
    c = p0[s] + t[:, None] * (p1[s] - p0[s])
    r = r0[s] + t * (r1[s] - r0[s])
    return TubeResult(value=f, distance=np.linalg.norm(x - c, axis=1), radius=r, segment=s, tau=t, closest=c)


def _parent_balls(centre, rho, rmax):
    """Return (centres, radii, largest sphere radius) of balls holding each run of CHUNK consecutive balls."""
    group = np.arange(len(centre)) // CHUNK
    starts = np.arange(0, len(centre), CHUNK)
    parent = np.add.reduceat(centre, starts) / np.bincount(group)[:, None]
    reach = np.linalg.norm(centre - parent[group], axis=1) + rho
    return np.ascontiguousarray(parent), np.maximum.reduceat(reach, starts), np.maximum.reduceat(rmax, starts)
