"""One per-item measurement (per element, facet, edge or point) and its JSON-able summary."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

N_BINS = 30
N_WORST = 10


@dataclass
class Metric:
    """Values of one measure over a set of items, with where each item is and which end is bad."""

    name: str
    label: str
    values: np.ndarray
    items: str
    """What the values belong to: "tetra", "wedge", "wall facet", "wall edge", "reference point", ..."""
    locations: np.ndarray
    """(n, 3) a point of each item (its centroid), to find it in a viewer."""
    bad: str = "low"
    """"low" when small values are bad (quality), "high" when large ones are (distortion)."""
    index: np.ndarray | None = None
    """Item numbers to report (row in its block); default 0..n-1."""

    def __post_init__(self):
        self.values = np.asarray(self.values, dtype=np.float64).ravel()
        self.locations = np.asarray(self.locations, dtype=np.float64).reshape(-1, 3)
        self.index = np.arange(len(self.values)) if self.index is None else np.asarray(self.index).ravel()

    def worst(self, k: int = N_WORST) -> np.ndarray:
        """Return the positions of the k worst values, worst first (NaN counts as worst)."""
        key = np.nan_to_num(self.values if self.bad == "low" else -self.values, nan=-np.inf)
        return np.argsort(key, kind="stable")[:k]

    def entries(self, positions: np.ndarray) -> list[dict]:
        """Return {items, index, value, location} for the items at these positions."""
        return [
            {"items": self.items, "index": int(self.index[i]), "value": _num(self.values[i]),
             "location": [float(c) for c in self.locations[i]]}
            for i in positions
        ]


def summarize(metric: Metric) -> dict:
    """Return count, min, max, mean, percentiles, a histogram and the worst items of a metric."""
    v = metric.values
    out = {"label": metric.label, "items": metric.items, "bad": metric.bad, "count": int(len(v))}
    finite = v[np.isfinite(v)]
    if len(finite) == 0:
        return out | {"histogram": {"edges": [], "counts": []}, "worst": metric.entries(metric.worst())}
    q = np.percentile(finite, [1, 50, 99])
    out |= {"min": _num(np.nanmin(v)), "max": _num(np.nanmax(v)), "mean": _num(finite.mean()),
            "p01": _num(q[0]), "median": _num(q[1]), "p99": _num(q[2]),
            "non_finite": int(len(v) - len(finite))}
    out["histogram"] = histogram(finite)
    out["worst"] = metric.entries(metric.worst())
    return out


def histogram(values: np.ndarray) -> dict:
    """Return {edges, counts}: unit-wide bins centred on the integers for integer data, else N_BINS bins."""
    if np.all(values == np.round(values)) and values.max() - values.min() <= 100:
        edges = np.arange(values.min() - 0.5, values.max() + 1.5)
    else:
        lo, hi = float(values.min()), float(values.max())
        edges = np.linspace(lo, hi if hi > lo else lo + 1.0, N_BINS + 1)
    counts, edges = np.histogram(values, bins=edges)
    return {"edges": [_num(e) for e in edges], "counts": counts.tolist()}


def _num(x) -> float | None:
    """Return a JSON-safe float: None for NaN, ±1e300 for ±infinity."""
    x = float(x)
    if np.isnan(x):
        return None
    if np.isinf(x):
        return 1e300 if x > 0 else -1e300
    return x
