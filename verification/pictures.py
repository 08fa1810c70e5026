"""Pictures of a volume mesh for the HTML report, rendered headless (matplotlib Agg), as PNG data URIs.

1. The boundary seen along its thinnest principal axis (orthographic, painter's order by depth,
   Lambert shading), tilted so the caps show, from the front and the back: the wall in grey, each cap in its own colour, with the worst elements marked
   through the wall (magenta rings) and labelled with their values: the smallest scaled Jacobian,
   the smallest tet dihedral angle, the largest wall deviation from T0.
2. The wall coloured by the boundary layer's height over each facet (thickness / local edge), from
   the same two sides: where the layer was thinned to fit or ended shows dark.
3. A cut through the mesh by a plane normal to the inlet, one inlet radius inside it: the corner
   cells crossing the plane, boundary layer and core in their colours, cell edges drawn, so the
   prism layer can be seen and measured against the core.
"""

from __future__ import annotations

import numpy as np

from vascfem.boundaries import mesh_boundaries
from vascfem.elements import EDGES, LINEAR, N_CORNERS
from vascfem.model import LAYER_ID, WALL_ID, VolumeMesh

from verification.boundary import boundary_faces
from verification.html import plt, png_uri

MARK = "#ff00ff"
"""Colour of the worst-element marks (the headless-browser test looks for it)."""

CAP_COLOURS = ["#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#17becf", "#8c564b", "#bcbd22", "#e377c2"]
WALL_COLOUR = np.array([0.72, 0.74, 0.78])
REGION_COLOURS = {LAYER_ID: "#f4a259", "core": "#8ecae6"}

VIEW_TILT = np.radians(35.0)
"""Angle of the camera from the thinnest principal axis toward the longest: caps face it obliquely."""

WORST = [("scaled_jacobian.", "low", "min scaled Jacobian"), ("tet_min_dihedral", "low", "min dihedral angle"),
         ("deviation_wall_to_reference", "high", "max deviation from T0")]
"""(metric name or prefix, which end is bad, label) of the elements marked in the boundary view."""


def worst_items(report: dict) -> list[dict]:
    """Return {label, value, location, items, index} of the worst item of each WORST metric present."""
    out = []
    for prefix, bad, label in WORST:
        candidates = [s["worst"][0] for name, s in report["metrics"].items()
                      if (name.startswith(prefix) if prefix.endswith(".") else name == prefix) and s.get("worst")
                      and s["worst"][0]["value"] is not None]
        if candidates:
            pick = (min if bad == "low" else max)(candidates, key=lambda e: e["value"])
            out.append({"label": label, **pick})
    return out


def _frame(points: np.ndarray) -> np.ndarray:
    """Return the principal axes (3, 3) of the points, largest spread first (rows), right-handed."""
    axes = np.linalg.svd(points - points.mean(axis=0), full_matrices=False)[2]
    return axes * np.array([1.0, 1.0, np.sign(np.linalg.det(axes))])[:, None]


def _boundary_corners(mesh: VolumeMesh) -> tuple[np.ndarray, np.ndarray]:
    """Return (corner point indices (m, 4) of the boundary faces, triangles repeating their last corner; facet ids)."""
    boundary = boundary_faces(mesh)
    corners, ids = [], []
    for face_type, faces in boundary.faces.items():
        c = faces[:, :3] if face_type.startswith("tri") else faces[:, :4]
        corners.append(c[:, [0, 1, 2, 2]] if c.shape[1] == 3 else c)
        ids.append(boundary.tags[face_type])
    return np.concatenate(corners), np.concatenate(ids)


def _unit_normals(polys: np.ndarray) -> np.ndarray:
    normal = np.cross(polys[:, 2] - polys[:, 0], polys[:, 3] - polys[:, 1])
    return normal / np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-300)


def view_frames(points: np.ndarray) -> list[np.ndarray]:
    """Return two orthographic camera frames (rows: right, up, towards the viewer), front and back,
    looking obliquely (VIEW_TILT off the thinnest principal axis) so that end caps show."""
    axes = _frame(points)
    toward = np.cos(VIEW_TILT) * axes[2] + np.sin(VIEW_TILT) * axes[0]
    up = axes[1]
    frames = []
    for w in (toward, -toward):
        right = np.cross(up, w)
        frames.append(np.stack([right, up, w]))
    return frames


def boundary_view(mesh: VolumeMesh, report: dict, names: dict[int, str]) -> str:
    """Return the boundary view (module doc, 1), front and back, as a PNG data URI."""
    from matplotlib.patches import Patch

    corners, ids = _boundary_corners(mesh)
    polys = mesh.points[corners]
    normal = _unit_normals(polys)
    cap_ids = sorted(set(ids.tolist()) - {WALL_ID})
    base = np.tile(WALL_COLOUR, (len(ids), 1))
    for k, i in enumerate(cap_ids):
        base[ids == i] = matplotlib_rgb(CAP_COLOURS[k % len(CAP_COLOURS)])
    worst = worst_items(report)
    fig, panels = _two_views(polys, normal, base)
    for ax, frame in zip(panels, view_frames(polys.reshape(-1, 3))):
        for k, item in enumerate(worst):
            u, v = (np.asarray(item["location"]) @ frame.T)[:2]
            ax.plot(u, v, "o", ms=16, mfc="none", mec=MARK, mew=3, zorder=5)
            ax.annotate(f"{item['label']} {item['value']:.4g} ({item['items']} #{item['index']})", (u, v),
                        xytext=(0.02, 0.97 - 0.08 * k), textcoords="axes fraction", fontsize=7.5, va="top",
                        zorder=6, bbox=dict(boxstyle="round", fc="white", ec=MARK, alpha=0.9),
                        arrowprops=dict(arrowstyle="-", color=MARK, lw=1))
    panels[1].legend(handles=[Patch(color=WALL_COLOUR, label=f"{WALL_ID} {names.get(WALL_ID, 'wall')}")] +
                     [Patch(color=CAP_COLOURS[k % len(CAP_COLOURS)], label=f"{i} {names.get(i, '')}")
                      for k, i in enumerate(cap_ids)], loc="lower right", fontsize=8, title="boundary id")
    fig.suptitle("boundary by id; the worst elements marked in magenta (seen through the wall)", fontsize=10)
    return png_uri(fig)


def _two_views(polys: np.ndarray, normal: np.ndarray, colours: np.ndarray):
    """Return (figure, its two axes) with the polygons painted front and back (`view_frames`):
    orthographic, painter's order by depth, Lambert shading of `colours` (m, 3)."""
    from matplotlib.collections import PolyCollection

    fig, panels = plt.subplots(1, 2, figsize=(11, 5.2))
    fig.subplots_adjust(left=0.01, right=0.99, bottom=0.02, top=0.9, wspace=0.02)
    for ax, frame, side in zip(panels, view_frames(polys.reshape(-1, 3)), ("front", "back")):
        uvw = polys @ frame.T
        shade = 0.35 + 0.65 * np.abs(normal @ frame[2])
        order = np.argsort(uvw[:, :, 2].mean(axis=1))
        ax.add_collection(PolyCollection(uvw[order, :, :2], facecolors=colours[order] * shade[order, None],
                                         edgecolors="none", antialiased=False))
        ax.set_title(side, fontsize=9)
        ax.set_aspect("equal")
        ax.autoscale_view()
        ax.axis("off")
    return fig, panels


def wall_layer_height(mesh: VolumeMesh) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Return (boundary face corners (m, 4), their facet ids, the layer height over each wall face:
    layer thickness / the face's mean edge), or None without prisms."""
    from verification.layers import layer_columns

    wedges = [b.data[:, :6] for b in mesh.cells if b.type.startswith("wedge")]
    if not wedges:
        return None
    corners, ids = _boundary_corners(mesh)
    wall = corners[ids == WALL_ID, :3]
    _, thickness = layer_columns(mesh.points, wall, np.concatenate(wedges))
    x = mesh.points[wall]
    return corners, ids, thickness / np.linalg.norm(x - np.roll(x, -1, axis=1), axis=2).mean(axis=1)


def layer_view(mesh: VolumeMesh) -> str | None:
    """Return the wall coloured by `wall_layer_height` (caps grey), front and back, as a PNG data URI;
    None without prisms."""
    from matplotlib import cm
    from matplotlib.colors import Normalize

    heights = wall_layer_height(mesh)
    if heights is None:
        return None
    corners, ids, height = heights
    polys = mesh.points[corners]
    colours = np.tile(WALL_COLOUR, (len(ids), 1))
    scale = Normalize(0.0, max(float(height.max()), 1e-12))
    colours[ids == WALL_ID] = cm.viridis(scale(height))[:, :3]
    fig, panels = _two_views(polys, _unit_normals(polys), colours)
    fig.colorbar(cm.ScalarMappable(norm=scale, cmap="viridis"), ax=panels, shrink=0.6, pad=0.01,
                 label="layer thickness / local wall edge")
    fig.suptitle("boundary layer height over the wall (dark: thinned to fit or ended; caps grey)", fontsize=10)
    return png_uri(fig)


def matplotlib_rgb(colour: str) -> np.ndarray:
    """Return the RGB triple of a matplotlib colour."""
    from matplotlib.colors import to_rgb

    return np.array(to_rgb(colour))


def _plane_axes(normal: np.ndarray) -> np.ndarray:
    """Return two unit vectors (2, 3) spanning the plane normal to `normal`."""
    e1 = np.cross(normal, [1.0, 0.0, 0.0] if abs(normal[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    return np.stack([e1, np.cross(normal, e1)])


def cut_sections(points: np.ndarray, cells: np.ndarray, cell_type: str, origin: np.ndarray, normal: np.ndarray):
    """Return (sections (c, e, 3), rows (c,)): for each corner cell crossing the plane
    (x − origin)·normal = 0, its edge crossings x_a + t (x_b − x_a), t = d_a / (d_a − d_b), ordered
    by angle around their mean, NaN rows last (a cell has at most e = its edge count crossings)."""
    linear = LINEAR.get(cell_type, cell_type)
    x = points[cells[:, : N_CORNERS[linear]]]
    d = (x - origin) @ normal
    rows = np.flatnonzero((d.min(axis=1) < 0) & (d.max(axis=1) > 0))
    x, d = x[rows], d[rows]
    a, b = EDGES[linear][:, 0], EDGES[linear][:, 1]
    da, db = d[:, a], d[:, b]
    cuts = (da < 0) != (db < 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(cuts, da / (da - db), np.nan)
    p = x[:, a] + t[:, :, None] * (x[:, b] - x[:, a])
    rel = p - np.nanmean(p, axis=1, keepdims=True) if len(p) else p
    axes = _plane_axes(normal)
    angle = np.arctan2(rel @ axes[1], rel @ axes[0])
    order = np.argsort(np.where(cuts, angle, np.inf), axis=1)
    return np.take_along_axis(p, order[:, :, None], axis=1), rows


def fan_triangles(sections: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return (triangles (t, 3, 3), section of each): the fans (p0, p_k, p_k+1) of each section."""
    k = np.arange(1, sections.shape[1] - 1)
    fans = np.stack([np.repeat(sections[:, :1], len(k), axis=1), sections[:, k], sections[:, k + 1]], axis=2)
    keep = np.isfinite(fans).all(axis=(2, 3))
    return fans[keep], np.repeat(np.arange(len(sections))[:, None], len(k), axis=1)[keep]


def layer_cut(mesh: VolumeMesh, inlet: dict | None) -> str | None:
    """Return the cut view (module doc, 2) as a PNG data URI, or None when the plane misses the mesh."""
    from matplotlib.collections import PolyCollection
    from matplotlib.patches import Patch

    if inlet is not None:
        normal = np.asarray(inlet["normal"])
        origin, half = np.asarray(inlet["centroid"]) - inlet["radius"] * normal, 1.6 * inlet["radius"]
    else:
        normal, origin = _frame(mesh.points)[0], mesh.points.mean(axis=0)
        half = None
    axes = _plane_axes(normal)
    fig, ax = plt.subplots(figsize=(5.6, 5.6))
    fig.subplots_adjust(left=0.02, right=0.98, bottom=0.02, top=0.93)
    faces = np.array([matplotlib_rgb(REGION_COLOURS["core"]), matplotlib_rgb(REGION_COLOURS[LAYER_ID])])
    found = False
    for block in mesh.cells:
        sections, rows = cut_sections(mesh.points, block.data, block.type, origin, normal)
        if not len(rows):
            continue
        found = True
        fans, owner = fan_triangles(sections)
        colour = (block.tags[rows[owner]] == LAYER_ID).astype(int)
        ax.add_collection(PolyCollection((fans - origin) @ axes.T, facecolors=faces[colour], edgecolors="none",
                                         antialiased=False))
        closed = np.where(np.isfinite(sections), sections, sections[:, :1])
        ax.add_collection(PolyCollection((closed - origin) @ axes.T, facecolors="none", edgecolors="#333333",
                                         linewidths=0.3))
    if not found:
        plt.close(fig)
        return None
    ax.set_aspect("equal")
    if half:
        ax.set_xlim(-half, half)
        ax.set_ylim(-half, half)
    else:
        ax.autoscale_view()
    ax.legend(handles=[Patch(color=REGION_COLOURS["core"], label="core"),
                       Patch(color=REGION_COLOURS[LAYER_ID], label="boundary layer")], loc="lower right", fontsize=8)
    ax.set_title("cut normal to the inlet, one inlet radius inside", fontsize=10)
    ax.axis("off")
    return png_uri(fig)


def mesh_pictures(mesh: VolumeMesh, report: dict) -> list[tuple[str, str, str]]:
    """Return (name, caption, PNG data URI) of each picture of the mesh for the report."""
    meta = mesh_boundaries(mesh)
    names = {b["id"]: b["name"] for b in meta["boundaries"]}
    inlet = next((b for b in meta["boundaries"] if b["role"] == "inlet"), None)
    marks = "; ".join(f"{w['label']} {w['value']:.4g} ({w['items']} #{w['index']})" for w in worst_items(report))
    out = [("mesh view", "boundary coloured by id; magenta rings: " + (marks or "no element metrics"),
            boundary_view(mesh, report, names))]
    height = layer_view(mesh)
    if height:
        out.append(("layer height", "the wall coloured by the boundary layer's thickness over each wall facet / its "
                    "mean edge: where the layer was thinned to fit (darker) or ended (dark blue)", height))
    cut = layer_cut(mesh, inlet)
    if cut:
        out.append(("layer cut", "section of the cells by a plane normal to the inlet, one inlet radius in: "
                    "boundary layer (orange) and core (blue), cell edges drawn", cut))
    return out
