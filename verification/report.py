"""The verification report: every suite that applies to a volume mesh, gates with pass/fail, and
its JSON and self-contained HTML forms.

`build_report(mesh, reference=None, sizing=None, log=None, thresholds=None)` returns one JSON-able
dict; `report["passed"]` and `report["failed"]` (gate names) decide. Items are named by their type
("tetra10", "wall facet", ...), their row in that block (0-based, the order of the file's cells of
that type) and a location (centroid), so they can be found in a viewer.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from vascfem.base.atomic import atomic_output
from vascfem.elements import LINEAR, N_CORNERS
from vascfem.errors import BadInputError
from vascfem.geometry.locator import Locator
from vascfem.model import WALL_ID, Surface, VolumeMesh

from verification.boundary import boundary_faces
from verification.conformity import conformity_metrics
from verification.deviation import deviation_metrics
from verification.gates import DEFAULT_THRESHOLDS, evaluate_gates
from vascfem.highorder.jacobian import jacobian_bounds
from verification.layers import layer_summary, layer_thinning
from verification.metric import Metric, summarize
from verification.quality import quality_metrics
from verification.valence import valence_metric, valence_stats
from verification.volume import volume_summary


def jacobian_metrics(mesh: VolumeMesh) -> list[Metric]:
    """Return per cell block the certified lower bound of det J and lower / upper (a lower bound of
    the scaled Jacobian min det J / max det J)."""
    out = []
    for block in mesh.cells:
        lower, upper = jacobian_bounds(mesh.points, block.data, block.type)
        loc = mesh.points[block.data[:, : N_CORNERS[LINEAR.get(block.type, block.type)]]].mean(axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            scaled = np.where(upper > 0, lower / upper, np.where(lower < 0, -1.0, 0.0))
        out += [Metric(f"jacobian_min.{block.type}", f"{block.type}: certified lower bound of det J",
                       lower, block.type, loc),
                Metric(f"scaled_jacobian.{block.type}", f"{block.type}: scaled Jacobian bound min/max det J",
                       scaled, block.type, loc)]
    return out


def _target_at(points: np.ndarray, wall: np.ndarray, sizing, reference: Surface | None) -> np.ndarray | None:
    """Return the target edge length at every mesh point (NaN off the wall when interpolated), or None.

    `sizing`: a number; one value per mesh point; or one per T0 point (then interpolated at the wall
    points' closest points on T0)."""
    if sizing is None:
        return None
    if np.ndim(sizing) == 0:
        return np.full(len(points), float(sizing))
    sizing = np.asarray(sizing, dtype=np.float64)
    if len(sizing) == len(points):
        return sizing
    if reference is None or len(sizing) != reference.n_points:
        raise BadInputError(f"sizing has {len(sizing)} values for {len(points)} mesh points"
                            f"{'' if reference is None else f' and {reference.n_points} T0 points'}; "
                            "give one per mesh point or per T0 point")
    locator = Locator(reference)
    used = np.unique(wall)
    target = np.full(len(points), np.nan)
    target[used] = locator.interpolate(sizing, locator.closest(points[used]))
    return target


def build_report(mesh: VolumeMesh, reference: Surface | None = None, sizing=None, log=None,
                 thresholds: dict | None = None, source: str | None = None) -> dict:
    """Return the verification report of `mesh`: summaries of every metric that applies, the valence,
    boundary layer and volume summaries, the stage log, and the gates with pass/fail.

    `reference` is T0 (open, or capped with ids: only the wall id 1 is compared); `sizing` is the
    target edge length (a number, one value per mesh point or per T0 point, e.g. model.sizing; None:
    no size conformity); `log` a list of StageRecord;
    `thresholds` overrides DEFAULT_THRESHOLDS.
    """
    limits = dict(DEFAULT_THRESHOLDS)
    unknown = set(thresholds or {}) - set(limits)
    if unknown:
        raise BadInputError(f"unknown thresholds {sorted(unknown)}; known: {sorted(limits)}")
    limits.update(thresholds or {})
    points = mesh.points
    boundary = boundary_faces(mesh)
    face_type = "triangle6" if "triangle6" in boundary.faces else "triangle"
    wall = boundary.select(face_type, WALL_ID)
    notes = [] if boundary.tagged else ["the mesh has no facet blocks: every boundary face is taken as wall"]
    metrics = jacobian_metrics(mesh) + quality_metrics(points, {b.type: b.data for b in mesh.cells}, wall[:, :3])
    valence = None
    if len(wall):
        metrics.append(valence_metric(points, wall[:, :3]))
        valence = valence_stats(wall[:, :3], len(points))
    target = _target_at(points, wall[:, :3], sizing, reference)
    if target is not None and len(wall):
        metrics += conformity_metrics(points, wall[:, :3], target)
    if reference is not None and len(wall):
        metrics += deviation_metrics(points, wall, reference)
    elif reference is not None:
        notes.append("no triangular wall facets (id 1): surface deviation not measured")
    wedges = [b.data for b in mesh.cells if LINEAR.get(b.type, b.type) == "wedge"]
    layers, layer_metrics = layer_summary(points, wall, wedges[0] if wedges else None)
    layers.update(layer_thinning(log) if wedges else {})
    metrics += layer_metrics
    volume = volume_summary(mesh, boundary, reference)
    scalars = {"layer_coverage": layers["coverage"]}
    if volume.get("volume_error") is not None:
        scalars["abs_volume_error"] = abs(volume["volume_error"])
    gates = evaluate_gates({m.name: m for m in metrics}, scalars, limits)
    failed = [g["name"] for g in gates if g["passed"] is False]
    return _jsonable({
        "source": source,
        "passed": not failed,
        "failed": failed,
        "gates": gates,
        "thresholds": limits,
        "mesh": volume,
        "metrics": {m.name: summarize(m) for m in metrics},
        "valence": valence,
        "boundary_layer": layers,
        "stages": [{"name": r.name, "seconds": r.seconds, "params": r.params, "counts": r.counts} for r in log or []],
        "notes": notes,
    })


def _jsonable(value):
    """Return `value` with numpy scalars and arrays turned into Python numbers and lists, and any
    other object (a path, an option object) into its string."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not np.isfinite(value):
        return None if np.isnan(value) else (1e300 if value > 0 else -1e300)
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    return str(value)


def write_json(path, report: dict) -> None:
    """Write the report as indented JSON (atomically)."""
    with atomic_output(path) as tmp:
        Path(tmp).write_text(json.dumps(report, indent=2))


def write_html(path, report: dict, mesh: VolumeMesh | None = None) -> None:
    """Write the report as one self-contained HTML page with its plots embedded (atomically), and
    with `mesh` the pictures of `verification.pictures` (boundary by id, worst elements, layer cut)."""
    from verification.html import render_html
    from verification.pictures import mesh_pictures

    pictures = mesh_pictures(mesh, report) if mesh is not None else ()
    with atomic_output(path) as tmp:
        Path(tmp).write_text(render_html(report, pictures), encoding="utf-8")


def write_report(path, report: dict, mesh: VolumeMesh | None = None) -> None:
    """Write the report as HTML (.html, .htm; with the mesh's pictures when `mesh` is given) or JSON
    (.json), by suffix."""
    suffix = Path(path).suffix.lower()
    if suffix in (".html", ".htm"):
        write_html(path, report, mesh)
    elif suffix == ".json":
        write_json(path, report)
    else:
        raise BadInputError(f"{path}: a report is written as .html or .json, not '{suffix}'")


def failure_message(report: dict) -> str:
    """Return a one-paragraph account of the failed gates and their first offending items."""
    parts = []
    for g in report["gates"]:
        if g["passed"] is False:
            items = ", ".join(f"{i['items']} {i['index']} at ({', '.join(f'{c:.4g}' for c in i['location'])})"
                              for i in g["items"][:3])
            parts.append(f"{g['name']} ({g['rule']}; worst {g['value']:.4g}; {g['failures']} failing: {items})")
    return "the mesh failed verification: " + "; ".join(parts)
