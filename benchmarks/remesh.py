"""Benchmark of the surface remesher on the shared models (R_c sizing from the VMTK centerlines).

python benchmarks/remesh.py [MODEL ...] [--json OUT.json]

Per model: load_model (read, check, cap), the sizing field L = R_el·R_c (helper C's
edge_length_field on the VMTK centerlines in the data folder), then `remesh`, timed alone. The
start-up cost (JIT code loaded from numba's cache, or compiled on the very first run) is measured
once, on a small sphere, and reported separately. Quality: share f ≤ 1.2, max f, valence of
interior vertices, edge/target per triangle, vertex distance to T0 (relative to the bounding box
diagonal), and the Hausdorff distance T0 ↔ output relative to the local target edge length
(sampled at T0's vertices and at the output's vertices, edge midpoints and centroids).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"
MODELS = {  # model: (surface file, centerlines file, R_el); the aorta at 0.4 as in the VMTK table of issue 4
    "abdominal_aorta": ("abdominal_aorta.stl", "abdominal_aorta_centerlines.vtp", 0.4),
    "carotid_bifurcation": ("carotid_bifurcation.stl", "carotid_bifurcation_centerlines.vtp", 0.3),
    "ica_tube": ("ica_tube.stl", "ica_tube_centerlines.vtp", 0.3),
    "cerebral_aneurysm": ("cerebral_aneurysm.stl", "cerebral_aneurysm_centerlines.vtp", 0.3),
    "cerebral_arteries": ("cerebral_arteries.stl", "cerebral_arteries_centerlines.vtp", 0.3),
}
VMTK_SECONDS = {"abdominal_aorta": 2.5, "carotid_bifurcation": 11.0, "ica_tube": 33.7,
                "cerebral_aneurysm": 25.3, "cerebral_arteries": 153.0}
"""VMTK 1.5.2 vmtksurfaceremeshing on this machine (issue 4)."""


def startup_seconds() -> float:
    """Return the seconds of the first remesh call in this process on a tiny two-entity sphere (JIT load/compile)."""
    from scipy.spatial import ConvexHull

    from vascfem.model import Surface
    from vascfem.remesh import remesh

    x = np.random.default_rng(0).normal(size=(200, 3))
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    tri = ConvexHull(x).simplices
    n = np.cross(x[tri[:, 1]] - x[tri[:, 0]], x[tri[:, 2]] - x[tri[:, 0]])
    tri[(n * x[tri].mean(axis=1)).sum(axis=1) < 0] = tri[(n * x[tri].mean(axis=1)).sum(axis=1) < 0][:, ::-1]
    ids = np.where(x[tri].mean(axis=1)[:, 2] > 0, 2, 1)  # two entities: the rim code runs too
    t0 = time.perf_counter()
    remesh(Surface(x, tri, ids), np.full(len(x), 0.3))
    return time.perf_counter() - t0


def hausdorff_relative(reference, output, target_out) -> dict:
    """Return max and 99th percentile of distance / local target, both ways (T0 → output, output → T0)."""
    from vascfem.locator import Locator

    p = output.points[output.triangles]
    samples = np.vstack([output.points, 0.5 * (p + np.roll(p, -1, axis=1)).reshape(-1, 3), p.mean(axis=1)])
    local = np.concatenate([target_out, np.repeat(target_out[output.triangles].mean(axis=1), 3),
                            target_out[output.triangles].mean(axis=1)])
    to_ref = Locator(reference).closest(samples).distance / local
    out_loc = Locator(output)
    c = out_loc.closest(reference.points)
    to_out = c.distance / out_loc.interpolate(target_out, c)
    return dict(out_to_t0_max=float(to_ref.max()), out_to_t0_p99=float(np.percentile(to_ref, 99)),
                t0_to_out_max=float(to_out.max()), t0_to_out_p99=float(np.percentile(to_out, 99)))


def run_model(name: str) -> dict:
    """Return the timings and quality figures of one model."""
    from vascfem.centerline_io import read_centerlines
    from vascfem.locator import Locator
    from vascfem.pipeline import load_model
    from vascfem.remesh import remesh
    from vascfem.sizing import edge_length_field

    surface_file, cl_file, rel = MODELS[name]
    manifest = {m["id"]: m for m in json.loads((DATA / "manifest.json").read_text())["models"]}
    scale = float(manifest[name]["scale_to_mm"])
    t0 = time.perf_counter()
    model = load_model(DATA / surface_file, scale=scale)
    cl = read_centerlines(DATA / cl_file, scale=scale)
    sizing = edge_length_field(model.capped, model.openings, cl, mode="radius", rel=rel)
    t_prep = time.perf_counter() - t0
    t0 = time.perf_counter()
    out, stats = remesh(model.capped, sizing)
    t_remesh = time.perf_counter() - t0
    capped = model.capped
    diag = float(np.linalg.norm(capped.points.max(axis=0) - capped.points.min(axis=0)))
    dist = Locator(capped).closest(out.points, ids=None).distance
    row = dict(model=name, rel=rel, input_triangles=capped.n_triangles, prepare_seconds=t_prep,
               remesh_seconds=t_remesh, vmtk_seconds=VMTK_SECONDS[name],
               speedup_vs_vmtk=VMTK_SECONDS[name] / t_remesh, vertex_distance_over_diagonal=float(dist.max() / diag))
    row.update({k: v for k, v in stats.items() if k not in ("operations", "seconds")})
    row.update(hausdorff_relative(capped, out, out.point_data["TargetEdgeLength"]))
    row["cap_planarity_over_diagonal"] = cap_planarity(out) / diag
    return row


def cap_planarity(surface) -> float:
    """Return the largest distance of a cap vertex from its cap's least-squares plane."""
    worst = 0.0
    for cap in np.unique(surface.ids[surface.ids != 1]):
        x = surface.points[np.unique(surface.triangles[surface.ids == cap])]
        x = x - x.mean(axis=0)
        normal = np.linalg.svd(x, full_matrices=False)[2][-1]
        worst = max(worst, float(np.abs(x @ normal).max()))
    return worst


def table(rows, startup) -> str:
    """Return the results as a markdown table."""
    lines = [f"Start-up (first call in a process, JIT code from numba's cache): {startup:.2f} s.", "",
             "| model | R_el | seconds | VMTK s | speed-up | triangles | f ≤ 1.2 | max f | valence 6 | valence range "
             "| edge/target median (5–95%) | in [0.7, 1.3] | vertex dist / diag | Hausdorff / L (T0→T, T→T0) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(
            f"| {r['model']} | {r['rel']} | {r['remesh_seconds']:.2f} | {r['vmtk_seconds']} | {r['speedup_vs_vmtk']:.0f}× "
            f"| {r['triangles']} | {100 * r['share_f_le_1_2']:.2f}% | {r['max_f']:.2f} | {100 * r['share_valence_6']:.1f}% "
            f"| {r['min_valence']}–{r['max_valence']} | {r['edge_ratio_median']:.3f} ({r['edge_ratio_p5_p95'][0]:.2f}–"
            f"{r['edge_ratio_p5_p95'][1]:.2f}) | {100 * r['share_edge_ratio_0_7_1_3']:.1f}% "
            f"| {r['vertex_distance_over_diagonal']:.1e} | {r['t0_to_out_max']:.3f}, {r['out_to_t0_max']:.3f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("models", nargs="*", default=list(MODELS))
    parser.add_argument("--json", help="write the rows as JSON here")
    args = parser.parse_args(argv)
    startup = startup_seconds()
    rows = []
    for name in args.models:
        rows.append(run_model(name))
        print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    print(table(rows, startup))
    if args.json:
        Path(args.json).write_text(json.dumps(dict(startup_seconds=startup, rows=rows), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
