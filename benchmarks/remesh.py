"""Benchmark of the surface remesher on the shared models (R_c sizing from the VMTK centerlines).

python benchmarks/remesh.py [MODEL ...] [--json OUT.json] [--repeat 5] [--no-vmtk] [--vmtk-python PY] [--pipeline]

Per model: load_model (read, check, cap), the sizing field L = R_el·R_c (edge_length_field on the
VMTK centerlines in the data folder), then `remesh`, timed alone (wall and CPU seconds of the
fastest of --repeat runs). Where the
VMTK Python exists, VMTK 1.5.2's vmtksurfaceremeshing runs in the same session on the same capped
surface with the same L as its `edgelengtharray` (CellEntityIds kept), timed around Execute(), and
its output is measured with the same quality figures (L interpolated from T0 at its points). The
start-up cost (JIT code loaded from numba's cache, or compiled on the very first run) is measured
once, on a small sphere, and reported separately. Quality: share f ≤ 1.2, max f, valence of
interior vertices, edge/target per triangle, vertex distance to T0 (relative to the bounding box
diagonal), and the Hausdorff distance T0 ↔ output relative to the local target edge length
(sampled at T0's vertices and at the output's vertices, edge midpoints and centroids).
With `--pipeline`, the whole `vascfem mesh` (default options, one fresh process, stage seconds from
its log; `benchmarks/pipeline.py`) runs on the same model in the same session, right after VMTK,
and its wall seconds are set beside VMTK's remeshing alone.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("VASCFEM_DATA", ROOT.parent / "shared" / "data"))
MODELS = {  # model: (surface file, centerlines file, R_el); the aorta at 0.4 as in the VMTK table of issue 4
    "abdominal_aorta": ("abdominal_aorta.stl", "abdominal_aorta_centerlines.vtp", 0.4),
    "carotid_bifurcation": ("carotid_bifurcation.stl", "carotid_bifurcation_centerlines.vtp", 0.3),
    "ica_tube": ("ica_tube.stl", "ica_tube_centerlines.vtp", 0.3),
    "cerebral_aneurysm": ("cerebral_aneurysm.stl", "cerebral_aneurysm_centerlines.vtp", 0.3),
    "cerebral_arteries": ("cerebral_arteries.stl", "cerebral_arteries_centerlines.vtp", 0.3),
}
VMTK_SECONDS = {"abdominal_aorta": 2.5, "carotid_bifurcation": 11.0, "ica_tube": 33.7,
                "cerebral_aneurysm": 25.3, "cerebral_arteries": 153.0}
"""VMTK 1.5.2 vmtksurfaceremeshing on this machine (issue 4): used when VMTK cannot be run here."""

VMTK_SCRIPT = r"""
import json, sys, time
import numpy as np
import vtk
from vtk.util.numpy_support import numpy_to_vtk, numpy_to_vtkIdTypeArray
from vmtk import vmtkscripts
source, out = sys.argv[1], sys.argv[2]
d = np.load(source)
surface = vtk.vtkPolyData()
points = vtk.vtkPoints(); points.SetData(numpy_to_vtk(d["points"], deep=True)); surface.SetPoints(points)
cells = vtk.vtkCellArray()
cells.SetCells(len(d["triangles"]), numpy_to_vtkIdTypeArray(np.hstack([np.full((len(d["triangles"]), 1), 3), d["triangles"]]).astype(np.int64).ravel(), deep=True))
surface.SetPolys(cells)
for name, values, data in (("L", d["L"], surface.GetPointData()), ("CellEntityIds", d["ids"].astype(np.int32), surface.GetCellData())):
    a = numpy_to_vtk(values, deep=True); a.SetName(name); data.AddArray(a)
r = vmtkscripts.vmtkSurfaceRemeshing()
r.Surface = surface
r.ElementSizeMode = "edgelengtharray"
r.TargetEdgeLengthArrayName = "L"
r.TargetEdgeLengthFactor = 1.0
r.CellEntityIdsArrayName = "CellEntityIds"
t0, c0 = time.perf_counter(), time.process_time()
r.Execute()
seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
w = vtk.vtkXMLPolyDataWriter(); w.SetFileName(out); w.SetInputData(r.Surface); w.Write()
open(out + ".json", "w").write(json.dumps({"seconds": seconds, "cpu": cpu}))
"""


def run_vmtk(vmtk_python: str, capped, sizing, keep: str | None = None) -> tuple[dict | None, object]:
    """Return ({seconds, cpu}, output Surface) of VMTK's remeshing of `capped` with target edge `sizing`, or (None, None)."""
    import shutil
    import subprocess
    import tempfile

    from vascfem.surface.io import read_surface

    with tempfile.TemporaryDirectory() as tmp:
        source, out = Path(tmp) / "in.npz", Path(tmp) / "out.vtp"
        np.savez(source, points=capped.points, triangles=capped.triangles, ids=capped.ids, L=sizing)
        run = subprocess.run([vmtk_python, "-c", VMTK_SCRIPT, str(source), str(out)], capture_output=True, text=True)
        if run.returncode != 0 or not out.exists():
            print(f"VMTK failed: {run.stderr[-400:]}", file=sys.stderr)
            return None, None
        if keep:
            shutil.copy(out, keep)
        return json.loads(Path(f"{out}.json").read_text()), read_surface(out)


def startup_seconds() -> float:
    """Return the seconds of the first remesh call in this process on a tiny two-entity sphere (JIT load/compile)."""
    from scipy.spatial import ConvexHull

    from vascfem.model import Surface
    from vascfem.remesh.driver import remesh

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
    from vascfem.geometry.locator import Locator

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


def run_model(name: str, vmtk_python: str | None = None, repeat: int = 1, pipeline: bool = False) -> dict:
    """Return the timings and quality figures of one model."""
    from vascfem.centerlines.io import read_centerlines
    from vascfem.geometry.locator import Locator
    from vascfem.pipeline import load_model
    from vascfem.remesh.driver import remesh
    from vascfem.remesh.stats import quality
    from vascfem.sizing.fields import edge_length_field

    surface_file, cl_file, rel = MODELS[name]
    manifest = {m["id"]: m for m in json.loads((DATA / "manifest.json").read_text())["models"]}
    scale = float(manifest[name]["scale_to_mm"])
    t0 = time.perf_counter()
    model = load_model(DATA / surface_file, scale=scale)
    cl = read_centerlines(DATA / cl_file, scale=scale)
    sizing = edge_length_field(model.capped, model.openings, cl, sizing="radius", rel=rel)
    t_prep = time.perf_counter() - t0
    runs = []
    for _ in range(repeat):  # best of `repeat`: the machine is shared, the output is the same each time
        t0, c0 = time.perf_counter(), time.process_time()
        out, stats = remesh(model.capped, sizing)
        runs.append((time.perf_counter() - t0, time.process_time() - c0))
    t_remesh, cpu_remesh = min(runs)
    capped = model.capped
    diag = float(np.linalg.norm(capped.points.max(axis=0) - capped.points.min(axis=0)))
    dist = Locator(capped).closest(out.points, ids=None).distance
    row = dict(model=name, rel=rel, input_triangles=capped.n_triangles, prepare_seconds=t_prep,
               remesh_seconds=t_remesh, remesh_cpu=cpu_remesh, vmtk_seconds=VMTK_SECONDS[name], vmtk_measured=False,
               vertex_distance_over_diagonal=float(dist.max() / diag))
    row.update({k: v for k, v in stats.as_dict().items() if k not in ("operations", "seconds")})
    if vmtk_python and Path(vmtk_python).exists():
        timing, vmtk_out = run_vmtk(vmtk_python, capped, sizing)
        if timing:
            loc = Locator(capped)
            target = loc.interpolate(sizing, loc.closest(vmtk_out.points))
            row.update(vmtk_seconds=timing["seconds"], vmtk_cpu=timing["cpu"], vmtk_measured=True,
                       vmtk=quality(vmtk_out, target).as_dict())
    if pipeline:
        sys.path.insert(0, str(ROOT / "benchmarks"))
        from pipeline import run as run_mesh

        summary = run_mesh(DATA / surface_file, scale)
        row.update(pipeline_seconds=summary["wall"], pipeline_stages={s["name"]: s["seconds"] for s in summary["stages"]},
                   pipeline_over_vmtk=summary["wall"] / row["vmtk_seconds"])
    row["speedup_vs_vmtk"] = row["vmtk_seconds"] / t_remesh
    row["speedup_vs_issue"] = VMTK_SECONDS[name] / t_remesh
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
    """Return the results as markdown tables: ours, then VMTK's output measured the same way."""
    lines = [f"Start-up (first call in a process, JIT code from numba's cache): {startup:.2f} s.", "",
             "| model | R_el | seconds (CPU) | VMTK s (CPU) | speed-up (vs issue's VMTK s) | triangles | f ≤ 1.2 | max f | valence 6 "
             "| valence range | edge/target median (5–95%) | in [0.7, 1.3] | vertex dist / diag "
             "| Hausdorff / L (T0→T, T→T0) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        vmtk = f"{r['vmtk_seconds']:.1f} ({r['vmtk_cpu']:.1f})" if r["vmtk_measured"] else f"{r['vmtk_seconds']} (issue)"
        lines.append(
            f"| {r['model']} | {r['rel']} | {r['remesh_seconds']:.2f} ({r['remesh_cpu']:.2f}) | {vmtk} "
            f"| {r['speedup_vs_vmtk']:.0f}× ({r['speedup_vs_issue']:.0f}× vs {VMTK_SECONDS[r['model']]}) | {_quality_cells(r)} | {r['vertex_distance_over_diagonal']:.1e} "
            f"| {r['t0_to_out_max']:.3f}, {r['out_to_t0_max']:.3f} |")
    for r in rows:
        if "pipeline_seconds" in r:
            stages = ", ".join(f"{k} {v:.1f}" for k, v in r["pipeline_stages"].items())
            lines += ["", f"Whole pipeline on {r['model']} (`vascfem mesh`, one process): {r['pipeline_seconds']:.1f} s = "
                          f"{r['pipeline_over_vmtk']:.3f} × VMTK's remeshing alone ({stages})."]
    measured = [r for r in rows if r["vmtk_measured"]]
    if measured:
        lines += ["", "VMTK's output, same measures:", "",
                  "| model | triangles | f ≤ 1.2 | max f | valence 6 | valence range | edge/target median (5–95%) "
                  "| in [0.7, 1.3] |", "|---|---|---|---|---|---|---|---|"]
        lines += [f"| {r['model']} | {_quality_cells(r['vmtk'])} |" for r in measured]
    return "\n".join(lines)


def _quality_cells(q) -> str:
    """Return the quality columns (triangles … share in [0.7, 1.3]) of one row."""
    return (f"{q['triangles']} | {100 * q['share_f_le_1_2']:.2f}% | {q['max_f']:.2f} | {100 * q['share_valence_6']:.1f}% "
            f"| {q['min_valence']}–{q['max_valence']} | {q['edge_ratio_median']:.3f} ({q['edge_ratio_p5_p95'][0]:.2f}–"
            f"{q['edge_ratio_p5_p95'][1]:.2f}) | {100 * q['share_edge_ratio_0_7_1_3']:.1f}%")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("models", nargs="*", default=list(MODELS))
    parser.add_argument("--json", help="write the rows as JSON here")
    parser.add_argument("--repeat", type=int, default=5, help="time our remesh this many times, keep the fastest")
    parser.add_argument("--no-vmtk", action="store_true", help="do not run VMTK (use the issue's seconds)")
    parser.add_argument("--vmtk-python", default="/tmp/vmtk312/bin/python",
                        help="Python with vmtk 1.5.2 (skipped, the issue's VMTK seconds used, if it does not exist)")
    parser.add_argument("--pipeline", action="store_true", help="also run the whole `vascfem mesh` on each model")
    args = parser.parse_args(argv)
    startup = startup_seconds()
    rows = []
    for name in args.models:
        rows.append(run_model(name, None if args.no_vmtk else args.vmtk_python, args.repeat, args.pipeline))
        print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    print(table(rows, startup))
    if args.json:
        Path(args.json).write_text(json.dumps(dict(startup_seconds=startup, rows=rows), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
