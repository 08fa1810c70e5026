"""`vascfem info`: what the surface is and what the pipeline will do with it, after the same load,
check, ends, openings and flow-extension stages `vascfem mesh` runs (`vascfem.pipeline.run_pipeline(...,
until=UNTIL)`; the extensions only with their flags)."""

from __future__ import annotations

import numpy as np

from vascfem.boundaries import format_boundaries, opening_boundaries, vec
from vascfem.errors import BadInputError
from vascfem.geometry.topology import boundary_loops, edge_valence, triangle_areas
from vascfem.model import MeshModel
from vascfem.pipeline import MeshOptions, run_pipeline

UNTIL = "extensions"


def describe_surface(path, scale: float = 1.0, inlet: int | None = None, options: MeshOptions | None = None) -> dict:
    """Return a JSON-ready summary of the surface in `path` (see `describe_model`).

    Raises BadInputError as the load stage does; when only the ends stage refuses the surface, the
    summary describes it with its ends as they are and says why under "ends_problem".
    """
    options = options or MeshOptions.from_dict(dict(scale=scale, inlet=inlet))
    try:
        return describe_model(run_pipeline(path, options, until=UNTIL))
    except BadInputError as err:
        if options.clip_ends == "off":
            raise
        summary = describe_model(run_pipeline(path, options, until=UNTIL, clip_ends="off"))
        summary["ends_problem"] = str(err)  # the surface as it is, and why `vascfem mesh` would stop at its ends
        return summary


def describe_model(model: MeshModel) -> dict:
    """Return a JSON-ready summary of a loaded model: size, units guess, quality, defects and repairs,
    topology (components, Euler characteristic, genus), each boundary loop the check found (what is done
    with it and why, its radius against the local vessel radius, the opening it became), the ends the
    ends stage opened or cut (the caps found on a closed surface), the flow extensions grown (end, length,
    direction; the surface described is then the extended one), each opening (role, centre, radius,
    normal, area) and the openings' boundary metadata (`vascfem.boundaries.opening_boundaries`)."""
    surface, report = model.reference, model.check
    read = model.log[0].counts
    edges, _, _ = edge_valence(surface.triangles)
    lengths = np.linalg.norm(surface.points[edges[:, 0]] - surface.points[edges[:, 1]], axis=1)
    loops = boundary_loops(surface.triangles)
    euler = surface.n_points - len(edges) + surface.n_triangles
    lo, hi = surface.points.min(axis=0), surface.points.max(axis=0)
    return {
        "file": str(model.source),
        "scale": float(model.scale),
        "input": {"points": read["read_points"], "triangles": read["read_triangles"]},
        "points": surface.n_points,
        "triangles": surface.n_triangles,
        "bbox": {"min": lo.tolist(), "max": hi.tolist()},
        "extent": (hi - lo).tolist(),
        "units_warning": report.units,
        "edge_length": {"min": float(lengths.min()), "mean": float(lengths.mean()), "max": float(lengths.max())},
        "min_angle_deg": float(report.counts["min_angle_deg"]),
        "area": float(triangle_areas(surface.points, surface.triangles).sum()),
        "enclosed_volume": float(report.counts["enclosed_volume"]),
        "defects": {k: (v if isinstance(v, (bool, str)) else int(v) if float(v).is_integer() else float(v))
                    for k, v in report.counts.items() if k not in ("min_angle_deg", "enclosed_volume")},
        "repairs": list(report.repairs),
        "notes": list(report.notes),
        "components": int(report.counts["input_components"]),
        "closed": not loops,
        "boundary_loops": len(loops),
        "euler_characteristic": int(euler),
        "genus": (2 - len(loops) - int(euler)) // 2,
        "loops": [{"index": l.index, "action": l.action, "reason": l.reason, "unsure": l.unsure, "edges": l.edges,
                   "center": list(l.center), "radius": l.radius, "vessel_radius": l.vessel_radius, "ratio": l.ratio,
                   "wall_along": l.wall_along, "opening": _opening_of(l, model.openings)} for l in report.loops],
        "ends": [{"kind": c.kind, "center": c.center.tolist(), "normal": c.normal.tolist(), "radius": float(c.radius),
                  "cap_area": float(c.area), "length_removed": float(c.removed), "reason": c.reason} for c in model.ends],
        "extensions": [{"name": e.name, "cap_id": int(e.cap_id), "center": e.center.tolist(),
                        "direction": e.direction.tolist(), "radius": float(e.radius), "length": float(e.length),
                        "asked": float(e.asked), "text": e.describe()} for e in model.extensions],
        "openings": [{"index": k, "role": o.role, "cap_id": int(o.cap_id), "center": o.center.tolist(),
                      "radius": float(o.radius), "normal": o.normal.tolist(), "area": float(o.area),
                      "rim_points": int(len(o.rim))} for k, o in enumerate(model.openings)],
        "boundaries": opening_boundaries(model.openings),
    }


def _opening_of(loop, openings) -> int | None:
    """Return the index of the opening that `loop` became (the one with the nearest centre), None for a hole."""
    if loop.action != "opening" or not openings:
        return None
    return int(np.argmin([np.linalg.norm(o.center - np.asarray(loop.center)) for o in openings]))


def format_description(summary: dict) -> str:
    """Return the human-readable text of `describe_surface`'s summary."""
    e = summary["edge_length"]
    lines = [
        f"{summary['file']} (scale {summary['scale']:g})",
        f"  read: {summary['input']['points']} points, {summary['input']['triangles']} triangles; "
        f"after check: {summary['points']} points, {summary['triangles']} triangles",
        f"  bounding box {vec(summary['bbox']['min'])} - {vec(summary['bbox']['max'])}, "
        f"extent {vec(summary['extent'])}",
        f"  units: {summary['units_warning'] or 'millimetres (size looks right)'}",
        f"  edge length min / mean / max: {e['min']:.4g} / {e['mean']:.4g} / {e['max']:.4g}; "
        f"min angle {summary['min_angle_deg']:.3g}°",
        f"  area {summary['area']:.6g}, enclosed volume {summary['enclosed_volume']:.6g}"
        + ("" if summary["closed"] else " (openings closed by fans)"),
        f"  topology: {summary['components']} component(s) read, {summary['boundary_loops']} boundary loop(s), "
        f"Euler characteristic {summary['euler_characteristic']}, genus {summary['genus']}"
        + (", closed" if summary["closed"] else ""),
        "  defects found: " + ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in summary["defects"].items()),
    ]
    lines += ["  repairs:"] + [f"    - {r}" for r in summary["repairs"]] if summary["repairs"] else ["  repairs: none needed"]
    lines += [f"  note: {n}" for n in summary["notes"]]
    if summary["loops"]:
        lines.append(f"  boundary loops: {len(summary['loops'])} (largest first; K of --fill-hole K / --keep-opening K)")
        for l in summary["loops"]:
            what = f"opening {l['opening']}" if l["action"] == "opening" else "filled hole"
            lines.append(f"    [{l['index']}] {what}: {l['edges']} edges, radius {l['radius']:.4g} = {l['ratio']:.2g} × "
                         f"the local vessel radius {l['vessel_radius']:.4g}; {l['reason']}"
                         + (f" (kept as an opening; `--fill-hole {l['index']}` to close it)" if l["unsure"] else ""))
    if summary.get("ends_problem"):
        lines.append(f"  ends: {summary['ends_problem']}")
    if summary["ends"]:
        opened = [c for c in summary["ends"] if c["kind"] != "left closed"]
        lines.append(f"  ends opened or cut: {len(opened)}")
        for c in opened:
            lines.append(f"    - {c['kind']} at {vec(c['center'])}: {c['reason']}; cap radius {c['radius']:.4g}, "
                         f"area {c['cap_area']:.4g}, length removed {c['length_removed']:.4g}")
        for c in summary["ends"]:
            if c["kind"] == "left closed":
                lines.append(f"  {c['kind']} at {vec(c['center'])} (vessel radius {c['radius']:.4g}): {c['reason']}")
    if summary["extensions"]:
        lines.append(f"  flow extensions: {len(summary['extensions'])} (the openings below are their new ends)")
        lines += [f"    - {e['text']}" for e in summary["extensions"]]
    if not summary["openings"]:
        lines.append("  openings: no openings (a closed surface); `vascfem mesh` needs the open lumen surface")
    else:
        lines.append(f"  openings: {len(summary['openings'])}")
        for o in summary["openings"]:
            lines.append(f"    [{o['index']}] {o['role']:<6} cap id {o['cap_id']}: centre {vec(o['center'])}, "
                         f"radius {o['radius']:.4g}, outward normal {vec(o['normal'])}, area {o['area']:.4g}")
        lines.append("  boundary metadata (as NAME.boundaries.json beside a mesh; here from the flat rim discs):")
        lines += ["    " + line for line in format_boundaries(summary["boundaries"]).splitlines()]
    return "\n".join(lines)
