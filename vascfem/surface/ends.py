"""Vessel ends made cappable: closed surfaces opened, ends that are not planar cut by a plane.

Surfaces straight out of a segmentation are closed (flat caps, or rounded marching-cubes ends at
the image border) or end in ragged, oblique or wavy rims that no flat cap closes. This stage leaves
every end a planar rim that `vascfem.surface.capping` closes cleanly; clean planar ends are left as
they are. Every cut is the first clean one (`vascfem.surface.cuts`: the whole rim beyond the plane,
one new loop, a round section centred on the axis, the wall behind it running along the axis).

1. Capped ends. The flat caps of a surface (`vascfem.surface.closed_ends`: a capper's caps, the end faces that
   marching cubes makes where an image border crops a vessel) are removed, so the openings are exactly where
   the caps were; on an open surface too (a segmentation cropped by the image border at some ends and cut by
   hand at the others). A nearly flat cap (a capper's cap on a rim that strays from its plane) is cut off by
   the first clean plane parallel to it, just behind it (as in 2), when the wall turns away at its rim (not
   the flat top of a short rounded end). The other ends of a surface, closed or open, are its rounded tips
   (`closed_ends.rounded_tips`) away from every flat cap and open end (a segmentation can end some vessels at
   the image border and let others fade out inside it: a blind end of the label); a small hole is made at each
   tip (the provisional openings for the centerlines). Each tip is cut where its dome meets the tube
   (`domes.dome_base`: two contours of the wall's inclination extrapolated to the tube, in the plane fitted to
   them: a segmentation's image border is seldom normal to the vessel). The cut is the first clean one (as in
   2, the wall behind it not tested) from there inward, moved further in, up to SHOULDER × R, while its
   section is not full (`tips.past_shoulder`: a real segmentation's end narrows over a shoulder before its
   dome, which the contours do not see); where no dome is found, the tip is cut as in 2. A geodesic tip off
   the end's apex (on the rim of a short, flat-topped end) is moved to where the provisional axis meets the end
   (`tips.apex`) before cutting. A tip that no clean cut within `max_clip` radii opens, or whose cut does not
   open onto a tube (an aneurysm sac: `tips.opens_a_tube`), is left closed as wall; on a closed surface, or one
   open at a single end, it is reported (an EndCut "left closed", named in a warning and by `vascfem info`): on a
   surface open at two ends or more the ends are known, and such a tip is a sac or a bulge of its wall.
2. An open end that cannot be capped as it is (its rim strays more than STRAY × R from its plane,
   or flattening it onto that plane turns a wall triangle over) is cut by a plane normal to the
   vessel's axis (the provisional centerline, computed on the surface closed by fans), at the first
   clean position from the end inward (`cuts.scan`). At most `max_clip` radii of vessel are removed.
3. `clip_length` F cuts every end F radii in from its centre (the first clean position from there
   inward); `clip_planes` cut the ends they name by the planes given.

The length removed at an end is the extent of the removed piece beyond its cut plane.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy.spatial import cKDTree

from vascfem.errors import BadInputError
from vascfem.geometry.topology import boundary_loops, triangle_areas, vertex_normals
from vascfem.model import Opening, Surface
from vascfem.options import Param, ParamGroup
from vascfem.surface.capping import fan_capped, flattening_flips
from vascfem.surface.closed_ends import CAP_FACING, Facets, end_region, find_caps_and_tips, rounded_tips, tips_away
from vascfem.surface.cuts import clean_cut, direction, first_clean, scan
from vascfem.surface.domes import dome_base
from vascfem.surface.manifold import loops, remembering
from vascfem.surface.openings import assign_caps, find_openings, rim_geometry
from vascfem.surface.tips import TUBE_BEHIND, apex, opens_a_tube, past_shoulder, tip_radii
from vascfem.surface.trim import subset

STRAY = 0.15
"""An open end is cut when a rim point lies farther than this × R from the rim's plane (the five
shared models stray at most 0.07 R)."""

APEX_FACING = 0.9
"""A geodesic tip whose wall faces the end's direction less than this (n·ν: on the rim of a short, flat-topped
end it faces sideways, ≤ 0.5) is moved to where the provisional axis meets the end (`tips.apex`)."""

NEAR_CREASE = 0.2
"""A nearly flat cap is cut off (`_cut_near_cap`) when the wall turns away at the rim of its end: the mean n·N
of the triangles just outside is under this (VMTK's simple and centerpoint caps on the aneurysm and the ICA:
-0.05 to 0.03; the end faces of a Slicer-style export of the aneurysm, whose shoulders smoothing rounded:
0.13-0.56, above this cut as rounded tips (at 0.22 the cut just behind the face left a necked rim that tangled
the boundary layer); the flat top of a 0.3 R rounded end: about 0.9)."""

MAX_REMOVED_AREA = 0.25
"""Opening a closed surface may remove at most this fraction of its area (a sphere has no ends)."""


class ClipPlanes(tuple):
    """Explicit clip planes: ((point, normal), ...), from TOML [{point = [x, y, z], normal = [x, y, z]}, ...]
    or the flag text "x y z nx ny nz; x y z nx ny nz"."""

    def __new__(cls, value=()):
        if isinstance(value, str):
            rows = [r.replace(",", " ").split() for r in value.split(";") if r.strip()]
            value = [(r[:3], r[3:]) for r in rows] if all(len(r) == 6 for r in rows) else None
        planes = []
        try:
            for plane in value:
                point, normal = (plane["point"], plane["normal"]) if isinstance(plane, dict) else plane
                point, normal = (tuple(float(x) for x in v) for v in (point, normal))
                if len(point) != 3 or len(normal) != 3 or not np.linalg.norm(normal) > 0:
                    raise ValueError
                planes.append((point, normal))
        except (TypeError, ValueError, KeyError):
            raise BadInputError(
                f"bad option: clip_planes must be a list of planes, each {{point = [x, y, z], normal = [x, y, z]}} "
                f"(TOML) or 'x y z nx ny nz; ...' (--clip-planes), got {value!r}") from None
        return super().__new__(cls, planes)


PARAMS = ParamGroup("ends", "Vessel ends", (
    Param("clip_ends", str, "auto", "auto: cut the ends that cannot be capped flat (not planar) by a plane normal to "
          "the vessel, and open closed surfaces; off: leave the ends as they are", choices=("auto", "off")),
    Param("clip_length", float, None, "cut every end this many radii in from its centre", low=0, low_open=True,
          none="cut only the ends that need it", metavar="F"),
    Param("max_clip", float, 2.0, "an automatic cut removes at most this many local radii of vessel",
          low=0, low_open=True, metavar="F"),
    Param("clip_planes", ClipPlanes, None, "explicit cut planes, one per end: TOML [{point = [x, y, z], normal = "
          "[x, y, z]}, ...] or 'x y z nx ny nz; ...'; the normal points out of the vessel", none="none",
          metavar="PLANES"),
))


@dataclass
class EndCut:
    """What was done at one vessel end, and the opening it left."""

    kind: str
    """"cap removed" (a flat cap), "tip cut" (a rounded closed end), "clipped" (an open end), "left closed" (a
    rounded end that opens no vessel, left as wall: no opening, area 0; reported on a closed surface or one open at a
    single end only, `_open_capped`)."""
    center: np.ndarray
    normal: np.ndarray
    """Outward unit normal of the new opening."""
    radius: float
    area: float
    """Area of the disc the new opening spans: its cap's area."""
    removed: float
    """Extent of the piece cut away beyond the new opening's plane (0 for a removed flat cap)."""
    reason: str

    def describe(self) -> str:
        """Return one line for warnings and `vascfem info`."""
        at = ", ".join(f"{v:.4g}" for v in self.center)
        if self.kind == "left closed":
            return f"{self.kind} at ({at}): {self.reason}"
        cut = f"; removed {self.removed:.3g} mm ({self.removed / self.radius:.2f} R) of vessel" if self.removed else ""
        return f"{self.kind} at ({at}): {self.reason}{cut}; new cap radius {self.radius:.3g}, area {self.area:.4g}"


CenterlinesOf = Callable[[Surface, list[Opening]], object]
"""compute_centerlines(capped, openings) -> Centerlines (lines from the inlet's centre to each outlet's)."""


def open_ends(surface: Surface, clip_ends: str = PARAMS["clip_ends"].default,
              clip_length: float | None = PARAMS["clip_length"].default,
              max_clip: float = PARAMS["max_clip"].default,
              clip_planes: ClipPlanes | None = PARAMS["clip_planes"].default,
              centerlines: CenterlinesOf | None = None, filled=()) -> tuple[Surface, list[EndCut]]:
    """Return (surface with every end open and planar-cut where needed, one EndCut per end changed).

    `centerlines` computes the provisional axes (the centerline stage's `compute_centerlines`; the
    surface stage may not import it). `filled`: the centres (rim vertex means) of the holes the check
    stage closed with fans, which are flat but no caps. BadInputError names an end that no clean cut
    within `max_clip` radii opens, and a closed surface without identifiable ends.
    """
    PARAMS.check(clip_ends=clip_ends, clip_length=clip_length, max_clip=max_clip, clip_planes=clip_planes)
    if clip_ends == "off":
        return surface, []
    with remembering():  # the steps ask the boundary of an unchanged surface a dozen times
        return _open_ends(surface, clip_length, max_clip, clip_planes, centerlines, filled)


def _open_ends(surface: Surface, clip_length, max_clip: float, clip_planes, centerlines, filled) -> tuple[Surface, list]:
    surface, cuts = _open_capped(surface, max_clip, centerlines, np.reshape(np.asarray(filled, dtype=float), (-1, 3)))
    openings = find_openings(surface)
    plans = _plan(surface, openings, clip_length, clip_planes)
    axes = _axes(surface, openings, centerlines) if any(p[1] is None for p in plans.values()) else {}
    for center, axis, (start, plane, reason) in [(openings[k].center, axes.get(k), plans[k]) for k in sorted(plans)]:
        surface, cut, _ = _cut_end(surface, center, axis, start, plane, max_clip)
        cuts.append(EndCut("clipped", *cut, reason))
    return surface, cuts


def _cut_end(surface: Surface, center: np.ndarray, axis, start, plane, max_clip: float, radius: float | None = None,
             dome: bool = False):
    """Return (surface, (centre, normal, radius, area, length removed), where a dome's cut lies (text) or None) after
    cutting the end whose centre was `center`: by `plane`; with `dome`, at the base of its dome (`dome_base`) or the
    first clean position inward from it, past the shoulder behind it (`past_shoulder`); else (or when no base is
    found) at the first clean position from `start` radii (of `radius`, default the opening's) along `axis`."""
    openings = find_openings(surface)
    k = int(np.argmin([np.linalg.norm(o.center - center) for o in openings]))
    o = openings[k]
    others = np.concatenate([q.rim for j, q in enumerate(openings) if j != k] or [np.zeros(0, np.int64)])
    label = f"the end at {_at(o.center)} (rim radius {o.radius:.3g})"
    radius = radius or o.radius
    where = None
    if plane is not None:
        found = clean_cut(surface, plane[0], plane[1], o.rim, others, o.radius)
        if found is None:
            raise BadInputError(f"the clip plane through {_at(plane[0])} with normal {_at(plane[1])} does not cut "
                                f"{label} cleanly (the whole rim beyond it, one round section); move it inward")
    else:
        base = dome_base(surface, o.rim, axis[0], direction(axis, radius), radius, max_clip + 1.5) if dome else None
        found = None if base is None else first_clean(
            surface, lambda t: (base[0] - t * base[1], base[1]), radius, o.rim, others, 0.0, max_clip, np.inf, taper=False)
        if found is not None:
            found, behind = past_shoulder(surface, base, radius, o.rim, others, found, max_clip)
            where = (f"{behind:.2f} R behind its dome's base, where its section is full" if behind else
                     "at its dome's base") + f" ({base[2]:.0f}° from the vessel's normal plane)"
        if found is None:
            found = scan(surface, axis, radius, o.rim, others, start, max_clip + start, label)
    surface, rim, removed = found[:3]
    return surface, (*rim_geometry(surface.points, rim), removed), where


def _plan(surface: Surface, openings: list[Opening], clip_length, clip_planes) -> dict:
    """Return {opening index: (start in radii or None, explicit plane or None, reason)} of the ends to cut."""
    plans = {}
    for point, normal in clip_planes or ():
        point, normal = np.asarray(point), np.asarray(normal) / np.linalg.norm(normal)
        k = int(np.argmin([np.linalg.norm(o.center - point) for o in openings])) if openings else -1
        if k < 0:
            raise BadInputError("clip_planes given but the surface has no open end to cut")
        if ((surface.points[openings[k].rim] - point) @ normal).mean() < 0:
            normal = -normal
        plans[k] = (None, (point, normal), "cut by the clip plane given")
    for k, o in enumerate(openings):
        if k in plans:
            continue
        if clip_length is not None:
            plans[k] = (clip_length, None, f"cut {clip_length:g} radii in (clip_length)")
            continue
        stray = float(np.abs((surface.points[o.rim] - o.center) @ o.normal).max()) / o.radius
        flips = int(flattening_flips(surface, [o]).sum())
        if stray > STRAY or flips:
            why = " and ".join(([f"the rim strays {stray:.2f} R from its plane"] if stray > STRAY else [])
                               + ([f"flattening it would turn {flips} wall triangle(s) over"] if flips else []))
            plans[k] = (0.0, None, f"not planar ({why}); cut by a plane normal to the vessel")
    return plans


def _axes(surface: Surface, openings: list[Opening], centerlines: CenterlinesOf | None) -> dict[int, np.ndarray]:
    """Return {opening index: the provisional centerline from that end inward (points (k, 3))}."""
    if centerlines is None:
        raise BadInputError("cutting the ends needs the vessel axes: pass centerlines=compute_centerlines")
    capped = fan_capped(surface, assign_caps(openings))
    cl = centerlines(capped, assign_caps(openings))
    axes = {}
    for k, o in enumerate(openings):
        ends = [(np.linalg.norm(cl.points[line[i]] - o.center), line if i == 0 else line[::-1])
                for line in cl.lines for i in (0, -1)]
        axes[k] = cl.points[min(ends, key=lambda e: e[0])[1]]
    return axes


def _open_capped(s: Surface, max_clip: float, centerlines: CenterlinesOf | None,
                 filled: np.ndarray) -> tuple[Surface, list[EndCut]]:
    """Return (s with its capped ends open, one EndCut per end opened) (module docstring, step 1): its flat caps
    removed, and its rounded tips (those away from every flat cap and open end) cut (`_cut_tips`).

    An open surface can have closed ends too: a capper run on some ends, a segmentation open where the label
    meets the image border and rounded where a vessel ends inside the image. A flat cap always marks an end; a
    rounded tip is told from an aneurysm sac or a bulge as on a closed surface (`_cut_tips`: the sac is left as
    wall); a surface open at two ends or more without such tips costs no centerline computation. On a closed
    surface, or one open at a single end, a tip left closed is reported (an EndCut "left closed": it might be a
    vessel end the cut missed); on a surface open at two ends or more (counting its flat caps) it is not: its ends
    are known, and its sac or bulge is wall like the rest (the open aneurysm's sac, and the bend beside it).
    The flat fans that closed the holes centred at `filled` are wall."""
    cut_open = len(loops(s.triangles))  # ends cut open by hand
    caps, near, raw_tips = find_caps_and_tips(s)
    triangles = s.triangles
    near = [q for q in near if min((np.linalg.norm(q[0] - p) for p in filled), default=np.inf) > q[2]]
    near_cuts, original = [], s.points
    for center, normal, radius, seeds in near:  # cut off one by one; a cut keeps the points away from it
        distance, ids = cKDTree(s.points).query(original[seeds])
        cut = _cut_near_cap(s, (center, normal, radius, ids[distance < 1e-9 * radius]), max_clip)
        if cut is not None:
            s = cut[0]
            near_cuts.append(cut[1])
    if near_cuts:  # the flat caps' triangles in the cut surface: those with every corner a cap's corner
        tree = cKDTree(s.points)
        caps = [_renumbered(s, original[np.unique(triangles[c])], tree) for c in caps]
    caps = [c for c in caps if not _is_filled(s, c, filled)]
    if near_cuts or raw_tips is None:  # else s is the surface find_caps read its tips off
        raw_tips = rounded_tips(s, find_openings(s))
    tips = _off_the_rims(s, raw_tips, caps)
    own = len(tips_away(s, tips, _ends_of(s, caps)))  # tips of ends of their own: rounded ends, sacs, bulges
    is_open = cut_open and cut_open + len(near_cuts) + len(caps) >= 2
    if is_open and not own:
        cap_rims = [boundary_loops(s.triangles[c])[0][::-1] for c in caps]  # in the wall's winding
        return _holed(s, caps, np.zeros(0, dtype=np.int64)), near_cuts + [_cap_removed(s.points, rim) for rim in cap_rims]
    opened, cuts = _cut_tips(s, max_clip, centerlines, tips, caps)
    if is_open:  # its vessel ends are known: a tip that opens no vessel is its wall, no end left closed
        cuts = [c for c in cuts if c.kind != "left closed"]
    return opened, near_cuts + cuts


def _off_the_rims(s: Surface, tips: np.ndarray, caps: list[np.ndarray]) -> np.ndarray:
    """Return the tips whose provisional one-ring holes (`_holed`) touch no open end's rim, no flat cap and no
    earlier tip's hole: such a hole would merge with the other one into a loop that is not simple (on a coarse wall
    a "tip" beside a rim is the rim's own corner)."""
    taken = np.zeros(s.n_points, dtype=bool)
    for loop in loops(s.triangles):
        taken[loop] = True
    for c in caps:
        taken[s.triangles[c].ravel()] = True
    keep = []
    for t in tips:
        ring = s.triangles[(s.triangles == t).any(axis=1)].ravel()
        if not taken[ring].any():
            keep.append(t)
            taken[ring] = True
    return np.asarray(keep, dtype=np.int64)


def _ends_of(s: Surface, caps: list[np.ndarray]) -> list[tuple[np.ndarray, float]]:
    """Return (centre, radius) of each flat cap `caps` of s, then of each of its openings: the ends a tip of its own
    lies away from (`tips_away`)."""
    discs = [rim_geometry(s.points, boundary_loops(s.triangles[c])[0])[0:3:2] for c in caps]
    return discs + [(o.center, o.radius) for o in find_openings(s)]


def _renumbered(s: Surface, corners: np.ndarray, tree) -> np.ndarray:
    """Return the triangles of s (`tree` over its points) whose corners all lie at the points `corners` (a flat cap's
    corners before cuts away from it)."""
    at = np.zeros(s.n_points, dtype=bool)
    at[tree.query(corners)[1]] = True
    return np.flatnonzero(at[s.triangles].all(axis=1))


def _cut_near_cap(s: Surface, cap: tuple, max_clip: float) -> tuple[Surface, EndCut] | None:
    """Return (s with the nearly flat cap (centre, normal, radius, vertex ids) cut off by the first clean plane
    parallel to the cap from its centre inward (module docstring, step 2), its EndCut), or None when no clean
    cut within `max_clip` radii removes it."""
    center, normal, radius, seeds = cap
    others = np.concatenate(loops(s.triangles) or [np.zeros(0, dtype=np.int64)])
    # the cap's plane from the triangles of its end that face along it (the wall's face sideways): their vector
    # areas sum to about the rim's, whatever the triangulation (the patch of slivers it was grown from tilts)
    f = Facets.of(s)
    tn = f.tn
    region = end_region(s, np.flatnonzero(np.isin(s.triangles, seeds).all(axis=1)), f)
    unit = tn[region] / np.maximum(np.linalg.norm(tn[region], axis=1, keepdims=True), 1e-300)
    facing = region[unit @ normal >= CAP_FACING]
    normal = tn[facing].sum(axis=0) / np.linalg.norm(tn[facing].sum(axis=0))
    center = s.points[s.triangles[facing]].mean(axis=1).T @ np.linalg.norm(tn[facing], axis=1) / np.linalg.norm(tn[facing], axis=1).sum()
    seeds = np.union1d(seeds, s.triangles[facing])  # the whole cap beyond the cut; its wall was tested (`find_caps`)
    loop = np.zeros(s.n_points, dtype=bool)
    loop[boundary_loops(s.triangles[region])[0]] = True
    outside = np.setdiff1d(np.flatnonzero(loop[s.triangles].any(axis=1)), region)
    if len(outside) and (tn[outside] @ normal).sum() / np.linalg.norm(tn[outside], axis=1).sum() >= NEAR_CREASE:
        return None  # no crease: the wall goes on facing along the cap (the top of a short rounded end)
    found = first_clean(s, lambda t: (center - t * normal, normal), radius, seeds, others, 0.0, max_clip, np.inf,
                         taper=False)
    if found is None:
        return None
    surface, rim, removed = found[:3]
    stray = float(np.abs((s.points[seeds] - center) @ normal).max()) / radius
    return surface, EndCut("cap removed", *rim_geometry(surface.points, rim), removed,
                           f"flat cap (its corners stray up to {stray:.2f} R from its plane) cut off by a plane "
                           "just behind it")


def _is_filled(s: Surface, cap: np.ndarray, filled: np.ndarray) -> bool:
    """Return whether the flat patch `cap` is the fan that closed a hole centred at one of `filled`."""
    center, _, radius, _ = rim_geometry(s.points, boundary_loops(s.triangles[cap])[0])
    return bool(len(filled)) and float(np.linalg.norm(filled - center, axis=1).min()) < 1e-6 * radius


def _cap_removed(points: np.ndarray, rim: np.ndarray) -> EndCut:
    """Return the EndCut of the opening `rim` left by a removed flat cap."""
    return EndCut("cap removed", *rim_geometry(points, rim), 0.0, "flat cap removed")


def _holed(s: Surface, caps: list[np.ndarray], tips: np.ndarray) -> Surface:
    """Return s without its flat caps' triangles and the triangles round each tip vertex (the tips' provisional
    openings)."""
    keep = np.ones(s.n_triangles, dtype=bool)
    for tris in caps:
        keep[tris] = False
    holes = np.zeros(s.n_points, dtype=bool)
    holes[tips] = True
    return subset(s, keep & ~holes[s.triangles].any(axis=1))


def _cut_tips(s: Surface, max_clip: float, centerlines: CenterlinesOf | None, tips: np.ndarray,
              caps: list[np.ndarray]) -> tuple[Surface, list[EndCut]]:
    """Return (s with its flat `caps` removed and each rounded tip away from them and from its openings
    (`tips_away`) cut off, one EndCut per end); BadInputError when fewer than two ends are found, or when a surface
    with fewer than two ends of its own (open or capped) would lose more than MAX_REMOVED_AREA of its area.

    A tip that no clean cut within `max_clip` radii opens, or whose cut does not open onto a tube
    (`opens_a_tube`: an aneurysm sac, a bulge), is no vessel end: it is left closed (an EndCut "left closed"),
    and the other tips are cut again without its provisional hole.
    """
    placed, left = False, []
    ends = _ends_of(s, caps)
    discs, open_ends = ends[:len(caps)], ends[len(caps):]
    tips = tips_away(s, tips, ends)
    normals = vertex_normals(s.points, s.triangles)
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-300)
    while True:
        found = len(tips) + len(caps) + len(open_ends)
        if found < 2:
            raise BadInputError(f"the surface is {'closed' if not open_ends else 'open at one end only'} and "
                                f"{'no' if not found else 'no other'} vessel end can be identified on it "
                                f"({len(caps)} flat cap(s), {len(tips)} rounded tip(s) that end a tube, {len(left)} "
                                "rounded end(s) left closed that open no vessel); give the open lumen surface, or cut "
                                "its ends with planes")
        tips = _off_the_rims(s, tips, caps)
        holed = _holed(s, caps, tips)  # a one-ring hole at each tip: provisional openings
        openings = find_openings(holed)
        capped = [_near(o, discs) for o in openings]
        ends_at_tips = [k for k, o in enumerate(openings) if not capped[k] and not _near(o, open_ends, 1e-6)]
        if not ends_at_tips:
            return holed, [_cap_removed(holed.points, o.rim) for k, o in enumerate(openings) if capped[k]] + left
        axes = _axes(holed, openings, centerlines)
        radii = tip_radii(holed, openings, axes)
        if not placed:  # once: tips on the side of their ends are moved to the apexes, the axes computed again
            placed, before = True, tips.copy()
            for k in ends_at_tips:
                j = int(np.argmin(np.linalg.norm(s.points[tips] - openings[k].center, axis=1)))
                if normals[tips[j]] @ direction(axes[k], radii[k]) < APEX_FACING:
                    tips[j] = apex(s, normals, axes[k], radii[k])
            if not np.array_equal(tips, before):
                continue
        surface, bulges = holed, []
        cuts = [_cap_removed(holed.points, openings[k].rim) for k in range(len(openings)) if capped[k]]
        for k in ends_at_tips:
            o = openings[k]
            tip = int(np.argmin(np.linalg.norm(s.points[tips] - o.center, axis=1)))
            try:
                surface, cut, where = _cut_end(surface, o.center, axes[k], 0.0, None, max_clip, radius=radii[k], dome=True)
            except BadInputError:
                bulges.append((tip, k, f"no clean planar cut within {max_clip:g} radii of it"))
                continue
            cuts.append(EndCut("tip cut", *cut, f"rounded closed end cut {where or 'normal to the axis'}"))
            if not opens_a_tube(surface, axes[k], cut[0], cut[2]):
                bulges.append((tip, k, f"its cut (radius {cut[2]:.3g}) opens no tube: the wall behind comes within "
                                       f"{TUBE_BEHIND[0]:g} × that radius of the centerline"))
        if not bulges:
            break
        left += [EndCut("left closed", s.points[tips[j]], direction(axes[k], radii[k]), radii[k], 0.0, 0.0,
                        f"rounded closed end left as wall, {why} (an aneurysm sac or a bulge; if it is a vessel end, "
                        "cut it by hand or give its plane in clip_planes)") for j, k, why in bulges]
        tips = np.delete(tips, [j for j, _, _ in bulges])
    total_area = triangle_areas(s.points, s.triangles).sum()
    removed_area = total_area - triangle_areas(surface.points, surface.triangles).sum()
    if len(discs) + len(open_ends) < 2 and removed_area > MAX_REMOVED_AREA * total_area:
        raise BadInputError(f"the surface is {'closed' if not open_ends else 'open at one end only'} and has no "
                            f"other identifiable vessel ends: opening it at its {len(tips)} tips would remove "
                            f"{100 * removed_area / total_area:.0f}% of it")
    return surface, cuts + left


def _near(o: Opening, ends: list[tuple[np.ndarray, float]], within: float = 1.0) -> bool:
    """Return whether the opening's centre lies within `within` × its radius of one of the `ends` (centre, radius)."""
    return min((np.linalg.norm(o.center - c) for c, _ in ends), default=np.inf) < within * o.radius


def _at(p) -> str:
    return "(" + ", ".join(f"{v:.4g}" for v in np.asarray(p, dtype=float).ravel()) + ")"
