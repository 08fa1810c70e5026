"""Flow extensions: a tube grown out of each open end, so the flow enters and leaves developed.

An end with rim points p_i, centre c, outward normal n and mean radius R gets an extension of length
L = F·R (F = `flow_extension_inlet` at the inlet, `flow_extension_outlet` at the outlets) along the
direction d: the end's outward normal, or (`flow_extension_direction = centerline`) the direction of
its centerline over the last AXIS_CHORD radii. In cylindrical coordinates about the axis c + z·d
(frame e1, e2 ⟂ d), rim point i has axial offset a_i, radius r_i and angle θ_i; the point of ring s
(0 ≤ s ≤ L) on its curve is

    z = s + a_i·(1 − w),  ρ = (r_i + σ_i·s)·(1 − w) + ρ_i·w,  φ = θ_i + (Φ_i − θ_i)·w,
    w = smoothstep(s / T) = x²(3 − 2x),  T = min(L, max(TRANSITION·L, UNFOLD·max_i a_i)),

so every curve leaves the rim along d + σ_i·u_i, the wall's own direction there (σ_i = the radial
slope of p_i − q_i, q_i the mean of its wall neighbours off the rim, clamped to ±MAX_SLOPE; w' = 0 at
s = 0), and from s = T on the section is the target: the circle ρ_i = R with the angles Φ_i spread
evenly over the circle (VMTK's transition, `flow_extension_shape = transition`; the new rim is a regular
polygon, so the opening's centre, the mean of its rim points, is the circle's centre: spread by the rim's
arc length, as VMTK spreads them, the unevenly sampled rims of the aneurysm put that mean up to 0.2 R off
the axis and the rim radii about it 38% apart), or the rim's own section ρ_i = r_i, Φ_i = θ_i projected
on the plane ⟂ d (`preserve`).
Rings are about one mean rim edge apart, with q points per rim edge (at least MIN_RING in all: the
first ring joins each rim edge by a fan of q + 1 triangles), and are joined quad by quad into two
triangles each (the remesher makes the final triangles); the last ring is the new open end: the cap moves there. Beyond
the transition the rings are exact circles, whose flat tetrahedra (four cocircular points) the centerlines'
Voronoi step gives exact circumcentres (`vascfem.centerlines.compute`).

An extension that crosses the vessel or an earlier extension (`vascfem.geometry.intersections`) is
shortened to CLEARANCE·R before the far ring of its first crossing triangle (and tested again), with
a warning; when that leaves less than MIN_KEPT of the length asked for, it is refused (BadInputError naming
the end; an extension whose first crossing is with itself folds at the rim, where its direction is far from
the end's normal: the centerline direction of the ICA's inlet is 46° off it).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from vascfem.errors import BadInputError
from vascfem.geometry.intersections import self_intersections
from vascfem.geometry.topology import unique_edges
from vascfem.model import Opening, Surface
from vascfem.options import Param, ParamGroup
from vascfem.surface.capping import plane_frame
from vascfem.surface.capping import fan_capped
from vascfem.surface.openings import carry_caps, find_openings

TRANSITION = 0.25
"""The section turns into its target over this fraction of the extension's length (VMTK's TransitionRatio)."""

UNFOLD = 3.0
"""The transition is at least this × the largest axial offset a_i of the rim ahead of its centre: z = s + a_i·(1 − w)
rises along d while a_i·max w' = 1.5 a_i / T < 1, so T ≥ 3 max a_i keeps dz/ds ≥ ½. An end oblique to d (the
centerline direction is 18.7° off the aorta's outlet_1 normal: a_i up to 0.33 R) folds back over the 0.25 R of a
one-radius extension's TRANSITION and crosses itself."""

MIN_RING = 64
"""The rings have at least this many points: the remeshed cap's rim lies on the last ring's chords, up to
1 − cos(π/n) inside the circle (3.4% on the 12 points of the arteries' smallest outlets; 0.9% at 24, where the
carotid's 5 R caps in the .msh, midside nodes too, were 0.35-0.47% from round; 0.12% at 64: 0.08-0.13%)."""

MAX_SLOPE = 0.5
"""The wall's radial slope at the rim is clamped to ±this (27°): a flaring or closing rim does not throw the tube."""

AXIS_CHORD = 2.0
"""The centerline direction of an end: the chord of its centerline from the end to this × R inward."""

CLEARANCE = 1.0
"""A shortened extension stops this × R before its first crossing."""

MIN_KEPT = 0.5
"""An extension shortened to less than this fraction of its length is refused."""

PARAMS = ParamGroup("extensions", "Flow extensions", (
    Param("flow_extension_inlet", float, 0.0, "grow a tube this many radii long out of the inlet (0: none)",
          low=0, metavar="F"),
    Param("flow_extension_outlet", float, 0.0, "grow a tube this many radii long out of every outlet (0: none)",
          low=0, metavar="F"),
    Param("flow_extension_direction", str, "normal", "direction of the flow extensions: the end's outward normal, "
          "or the direction of its centerline", choices=("normal", "centerline")),
    Param("flow_extension_shape", str, "transition", "section of the flow extensions: transition = from the end's "
          "shape to a circle over the first quarter; preserve = the end's own shape", choices=("transition", "preserve")),
))

CenterlinesOf = Callable[[Surface, list[Opening]], object]
"""compute_centerlines(capped, openings) -> Centerlines (lines from the inlet's centre to each outlet's)."""


@dataclass
class Extension:
    """The flow extension grown at one vessel end."""

    name: str
    """The end's cap name (inlet, outlet_1, ...)."""
    cap_id: int
    center: np.ndarray
    """Centre of the old end."""
    direction: np.ndarray
    radius: float
    length: float
    """Length grown (shorter than asked when it was shortened)."""
    asked: float
    """Length asked for: F·R."""

    def describe(self) -> str:
        """Return one line for the warnings."""
        at = ", ".join(f"{v:.4g}" for v in self.center)
        short = (f" (shortened from {self.asked:.4g} mm: the full length runs into the vessel)"
                 if self.length < self.asked else "")
        return (f"flow extension at the {self.name} (cap id {self.cap_id}, centre ({at})): {self.length:.4g} mm "
                f"({self.length / self.radius:.2f} R) along ({', '.join(f'{v:.3f}' for v in self.direction)}), "
                f"radius {self.radius:.4g} mm{short}")


def extend_ends(surface: Surface, openings: list[Opening],
                flow_extension_inlet: float = PARAMS["flow_extension_inlet"].default,
                flow_extension_outlet: float = PARAMS["flow_extension_outlet"].default,
                flow_extension_direction: str = PARAMS["flow_extension_direction"].default,
                flow_extension_shape: str = PARAMS["flow_extension_shape"].default,
                centerlines: CenterlinesOf | None = None) -> tuple[Surface, list[Opening], list[Extension]]:
    """Return (surface with a flow extension at each end asked for, its openings with the old cap ids
    and roles in the old order, one Extension per end extended).

    `openings` carry their roles (`assign_caps`); `centerlines` computes the axes for the centerline
    direction (the centerline stage's `compute_centerlines`; the surface stage may not import it).
    """
    PARAMS.check(flow_extension_inlet=flow_extension_inlet, flow_extension_outlet=flow_extension_outlet,
                 flow_extension_direction=flow_extension_direction, flow_extension_shape=flow_extension_shape)
    factors = [flow_extension_inlet if o.role == "inlet" else flow_extension_outlet for o in openings]
    if not any(factors):
        return surface, openings, []
    directions = [o.normal for o in openings]
    if flow_extension_direction == "centerline":
        directions = centerline_directions(surface, openings, centerlines)
    made = []
    for o, factor, d in zip(openings, factors, directions):
        if factor > 0:
            surface, length = _extend(surface, o, d, factor * o.radius, flow_extension_shape)
            made.append(Extension(o.name, o.cap_id, o.center, d, o.radius, length, factor * o.radius))
    centers = [o.center + (e.length * e.direction if e else 0.0)
               for o, e in zip(openings, _by_end(openings, made))]
    return surface, carry_caps(find_openings(surface), centers, openings), made


def _by_end(openings: list[Opening], made: list[Extension]) -> list[Extension | None]:
    """Return per opening its Extension, None where none was grown."""
    by_id = {e.cap_id: e for e in made}
    return [by_id.get(o.cap_id) for o in openings]


def centerline_directions(surface: Surface, openings: list[Opening], centerlines: CenterlinesOf | None) -> list[np.ndarray]:
    """Return per opening the unit direction of its centerline out of the vessel: the chord from AXIS_CHORD·R in to the end."""
    if centerlines is None:
        raise BadInputError("flow_extension_direction = centerline needs the vessel axes: pass centerlines=compute_centerlines")
    cl = centerlines(fan_capped(surface, openings), openings)
    out = []
    for o in openings:
        ends = [(np.linalg.norm(cl.points[line[i]] - o.center), line if i == 0 else line[::-1])
                for line in cl.lines for i in (0, -1)]
        axis = cl.points[min(ends, key=lambda e: e[0])[1]]
        arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(axis, axis=0), axis=1))]
        inner = np.array([np.interp(AXIS_CHORD * o.radius, arc, axis[:, k]) for k in range(3)])
        d = axis[0] - inner
        d /= np.linalg.norm(d)
        if d @ o.normal <= 0.5:
            raise BadInputError(f"the {o.name} (centre {_at(o.center)}): its centerline leaves the end at "
                                f"{np.degrees(np.arccos(np.clip(d @ o.normal, -1, 1))):.0f}° from the end's normal; "
                                "use flow_extension_direction = normal")
        out.append(d)
    return out


def _extend(surface: Surface, o: Opening, d: np.ndarray, length: float, shape: str) -> tuple[Surface, float]:
    """Return (surface with the extension of `o` along d, its length): the full `length`, or shortened
    before its first crossing of the surface (module docstring)."""
    asked = length
    while True:
        points, triangles, ring_s = extension_tube(surface, o, d, length, shape)
        grown = Surface(np.vstack([surface.points, points]), np.vstack([surface.triangles, triangles]))
        pairs = self_intersections(grown)
        new = pairs[(pairs >= surface.n_triangles).any(axis=1)]
        if not len(new):
            return grown, length
        far = ring_s[new.max(axis=1) - surface.n_triangles]
        hit = float(far.min())
        length = hit - CLEARANCE * o.radius
        if length < MIN_KEPT * asked:
            name = (f"the flow extension at the {o.name} (cap id {o.cap_id}, centre {_at(o.center)}, radius "
                    f"{o.radius:.4g})")
            where = f"{hit:.4g} mm ({hit / o.radius:.2f} R) out, before half of its {asked:.4g} mm"
            if new[np.argmin(far)].min() >= surface.n_triangles:  # both triangles are the tube's: it folds
                raise BadInputError(
                    f"{name} crosses itself {where}: its direction is {np.degrees(np.arccos(np.clip(d @ o.normal, -1, 1))):.0f}° "
                    "from the end's normal, more than the tube can turn at the rim; use flow_extension_direction = normal")
            raise BadInputError(f"{name} runs into the vessel {where}; give that end a shorter extension or "
                                "flow_extension_direction = centerline")


def extension_tube(surface: Surface, o: Opening, d: np.ndarray, length: float,
                   shape: str = "transition") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return (new points, triangles over the surface's points followed by them, the ring parameter s
    of each triangle's far ring) of the extension of opening `o` by `length` along unit d (module docstring)."""
    rim = o.rim
    m = len(rim)
    q = ring_size(m) // m
    n = q * m
    e1, e2, _ = plane_frame(d)
    f = np.arange(n) / q  # where each ring point starts on the rim, in rim edges: q per edge
    lo, frac = np.arange(n) // q, (f - np.arange(n) // q)[:, None]
    p = surface.points[rim][lo] * (1 - frac) + surface.points[np.roll(rim, -1)][lo] * frac
    rel = p - o.center
    a, x, y = rel @ d, rel @ e1, rel @ e2
    r, theta = np.hypot(x, y), np.arctan2(y, x)
    u = np.stack([np.cos(theta), np.sin(theta)], axis=1) @ np.stack([e1, e2])
    slope = np.interp(f, np.arange(m), wall_slopes(surface, rim, u[::q], d), period=m)
    if shape == "preserve":
        target_r, target_phi = r, theta
    else:
        turn = np.angle(np.exp(1j * np.diff(np.r_[theta, theta[0]]))).sum()
        spread = np.sign(turn) * 2 * np.pi * np.arange(n) / n
        offset = np.angle(np.exp(1j * (theta - spread)).mean())
        target_r, target_phi = np.full(n, o.radius), theta + np.angle(np.exp(1j * (spread + offset - theta)))
    k = max(int(np.ceil(length / step_length(surface.points[rim]))), 2)
    s = length * np.arange(1, k + 1) / k
    xi = np.clip(s / min(length, max(TRANSITION * length, UNFOLD * a.max())), 0.0, 1.0)
    w = (xi**2 * (3 - 2 * xi))[:, None]
    z = s[:, None] + a * (1 - w)
    rho = (r + np.outer(s, slope)) * (1 - w) + target_r * w
    phi = theta + (target_phi - theta) * w
    points = (o.center + z[..., None] * d + (rho * np.cos(phi))[..., None] * e1
              + (rho * np.sin(phi))[..., None] * e2).reshape(-1, 3)
    rings = surface.n_points + np.arange(k * n).reshape(k, n)
    rim_next, first = np.roll(rim, -1), rings[0]
    join = np.vstack([np.stack([rim_next, rim, first[::q]], axis=-1),  # per rim edge, a fan from its end point
                      np.stack([rim_next[np.arange(n) // q], first, np.roll(first, -1)], axis=-1)])
    near, far = rings[:-1], rings[1:]
    near_next, far_next = np.roll(near, -1, axis=1), np.roll(far, -1, axis=1)
    strips = np.concatenate([np.stack([near_next, near, far], axis=-1),
                             np.stack([near_next, far, far_next], axis=-1)], axis=1).reshape(-1, 3)
    return points, np.vstack([join, strips]), np.r_[np.full(len(join), s[0]), np.repeat(s[1:], 2 * n)]


def ring_size(m: int) -> int:
    """Return the number of points on each ring of the extension of a rim of m points: q·m, q the least integer
    with q·m ≥ MIN_RING (q points per rim edge, the rim's edges split evenly on the first ring)."""
    return m * -(-MIN_RING // m)


def step_length(p: np.ndarray) -> float:
    """Return the mean edge length of the closed polygon p."""
    return float(np.linalg.norm(np.roll(p, -1, axis=0) - p, axis=1).mean())


def wall_slopes(surface: Surface, rim: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Return per rim point the wall's radial slope σ = (t·u)/(t·d) clamped to ±MAX_SLOPE, t = p − q (q the mean
    of its wall neighbours off the rim, u its outward radial direction, d the axis).

    A rim point with no wall neighbour off the rim (an ear: its only triangle has two rim edges, like two points
    of the ICA's inlet) has t = 0; it takes the slope interpolated between its rim neighbours (0/0 there would put
    NaN points into the tube).
    """
    t = surface.points[rim] - _inward_neighbours(surface, rim)
    ear = ~np.linalg.norm(t, axis=1).astype(bool)
    if ear.all():
        return np.zeros(len(rim))
    t, u = t[~ear], u[~ear]
    slope = np.clip((t * u).sum(axis=1) / np.maximum(t @ d, 1e-12 * np.linalg.norm(t, axis=1)), -MAX_SLOPE, MAX_SLOPE)
    return np.interp(np.arange(len(rim)), np.flatnonzero(~ear), slope, period=len(rim))


def _inward_neighbours(surface: Surface, rim: np.ndarray) -> np.ndarray:
    """Return per rim point the mean of its wall neighbours that are not on the rim (the point itself when it has none)."""
    on_rim = np.zeros(surface.n_points, dtype=bool)
    on_rim[rim] = True
    edges = unique_edges(surface.triangles)[0]
    edges = np.vstack([edges, edges[:, ::-1]])
    edges = edges[on_rim[edges[:, 0]] & ~on_rim[edges[:, 1]]]
    slot = np.full(surface.n_points, -1)
    slot[rim] = np.arange(len(rim))
    total = np.zeros((len(rim), 3))
    count = np.zeros(len(rim))
    np.add.at(total, slot[edges[:, 0]], surface.points[edges[:, 1]])
    np.add.at(count, slot[edges[:, 0]], 1.0)
    inner = surface.points[rim].copy()
    has = count > 0
    inner[has] = total[has] / count[has, None]
    return inner


def _at(p) -> str:
    return "(" + ", ".join(f"{v:.4g}" for v in np.asarray(p, dtype=float).ravel()) + ")"

