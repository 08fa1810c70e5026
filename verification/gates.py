"""Gates of the verification report: thresholds on metrics, each passed, failed or off."""

from __future__ import annotations

import numpy as np

from verification.metric import Metric

DEFAULT_THRESHOLDS = {
    "min_jacobian": 0.0,
    "min_scaled_jacobian": None,
    "min_radius_ratio": None,
    "min_dihedral": None,
    "max_dihedral": None,
    "min_wedge_shape": None,
    "max_aspect_ratio": None,
    "max_deviation": None,
    "max_deviation_rel": None,
    "min_layer_coverage": None,
    "max_volume_error": None,
}
"""Gate thresholds; None switches a gate off. Distances in mesh units (mm), angles in degrees."""

GATES = {
    "valid": ("min_jacobian", "min", ["jacobian_min."], True),
    "scaled_jacobian": ("min_scaled_jacobian", "min", ["scaled_jacobian."], False),
    "radius_ratio": ("min_radius_ratio", "min", ["tet_radius_ratio"], False),
    "min_dihedral": ("min_dihedral", "min", ["tet_min_dihedral"], False),
    "max_dihedral": ("max_dihedral", "max", ["tet_max_dihedral"], False),
    "wedge_shape": ("min_wedge_shape", "min", ["wedge_shape"], False),
    "aspect_ratio": ("max_aspect_ratio", "max", ["wall_aspect_ratio"], False),
    "deviation": ("max_deviation", "max", ["deviation_wall_to_reference", "deviation_reference_to_wall"], False),
    "deviation_rel": ("max_deviation_rel", "max",
                      ["deviation_wall_to_reference_rel", "deviation_reference_to_wall_rel"], False),
    "layer_coverage": ("min_layer_coverage", "min", ["layer_coverage"], False),
    "volume_error": ("max_volume_error", "max", ["abs_volume_error"], False),
}
"""Gate name -> (threshold key, "min"/"max" bound on the values, metric names (a trailing "." is a
prefix), strict). "valid" requires every certified lower bound of det J to be > 0."""

N_LISTED = 20
"""Offending items listed per failed gate."""


def matches(metric: str, names: list[str]) -> bool:
    """Return whether a metric name is one of a gate's names (a trailing "." matches a prefix)."""
    return any(metric == p or (p.endswith(".") and metric.startswith(p)) for p in names)


def evaluate_gates(metrics: dict[str, Metric], scalars: dict[str, float], limits: dict) -> list[dict]:
    """Return one row per gate: rule, worst value, passed (None when off or nothing to measure), and
    the offending items, worst first."""
    rows = []
    for name, (key, bound, names, strict) in GATES.items():
        limit = limits.get(key)
        op = (">" if strict else "≥") if bound == "min" else "≤"
        rule = f"{bound} {op} {limit}" if limit is not None else "off"
        row = {"name": name, "threshold": key, "limit": limit, "rule": rule, "passed": None, "value": None,
               "failures": 0, "items": []}
        chosen = [m for n, m in metrics.items() if matches(n, names)]
        values = [s for n, s in scalars.items() if n in names]
        if limit is None or not (chosen or values):
            rows.append(row)
            continue
        worst, offending = [], []
        for m in chosen:
            v = m.values
            bad = ~((v > limit) if strict else (v >= limit)) if bound == "min" else ~(v <= limit)
            if len(v):
                worst.append(np.nanmin(v) if bound == "min" else np.nanmax(v))
            order = m.worst(len(v))
            offending += m.entries(order[bad[order]][:N_LISTED])
            row["failures"] += int(bad.sum())
        for s in values:
            worst.append(s)
            ok = (s > limit if strict else s >= limit) if bound == "min" else s <= limit
            row["failures"] += int(not ok)
        row["value"] = float(min(worst) if bound == "min" else max(worst)) if worst else None
        row["passed"] = row["failures"] == 0
        row["items"] = offending[:N_LISTED]
        rows.append(row)
    return rows
