"""Centerlines and sizing per shared model: our time and fit against VMTK's stored centerlines, VMTK's
own time in the same run when a VMTK venv exists, and the tube function on 100k points × 10k segments.

    python benchmarks/centerlines.py [DATA_DIR] [--vmtk-python /tmp/vmtk312/bin/python]

Figures per model (worst line): mean distance from our points to VMTK's line over the local VMTK
radius; our arc-length median radius over VMTK's; offset of the line ends from VMTK's over the
opening radius. Times are wall and CPU seconds (this process, all threads) of one call, load and
capping excluded; on a shared machine the CPU time is the fairer figure.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from vascfem.centerlines.io import read_centerlines
from vascfem.centerlines.compute import Centerlines, compute_centerlines
from vascfem.pipeline import load_model
from vascfem.sizing.fields import edge_length_field
from vascfem.centerlines.tube import tube_function
from verification.centerline_fit import arc_median, distance_to_polyline

ROOT = Path(__file__).resolve().parents[1]

VMTK_SCRIPT = r"""
import json, sys, time
import numpy as np
import vtk
from vmtk import vmtkscripts, vtkvmtk
surface_path, scale, inlet, step, out = sys.argv[1], float(sys.argv[2]), json.loads(sys.argv[3]), float(sys.argv[4]), sys.argv[5]
reader = vtk.vtkSTLReader(); reader.SetFileName(surface_path); reader.Update()
t = vtk.vtkTransform(); t.Scale(scale, scale, scale)
f = vtk.vtkTransformPolyDataFilter(); f.SetInputData(reader.GetOutput()); f.SetTransform(t); f.Update()
surface = f.GetOutput()
cap = vtkvmtk.vtkvmtkCapPolyData(); cap.SetInputData(surface); cap.SetDisplacement(0.0); cap.SetInPlaneDisplacement(0.0); cap.Update()
ids = cap.GetCapCenterIds()
centres = np.array([cap.GetOutput().GetPoint(ids.GetId(i)) for i in range(ids.GetNumberOfIds())])
source = int(np.argmin(np.linalg.norm(centres - np.array(inlet) * scale, axis=1)))
cl = vmtkscripts.vmtkCenterlines()
cl.Surface = surface
cl.SeedSelectorName = "profileidlist"
cl.SourceIds = [source]
cl.TargetIds = [i for i in range(len(centres)) if i != source]
cl.AppendEndPoints = 1
cl.Resampling = 1
cl.ResamplingStepLength = step
t0, c0 = time.perf_counter(), time.process_time()
cl.Execute()
seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
w = vtk.vtkXMLPolyDataWriter(); w.SetFileName(out); w.SetInputData(cl.Centerlines); w.Write()
open(out + ".json", "w").write(json.dumps({"seconds": seconds, "cpu": cpu}))
"""

VMTK_STEP = {"cerebral_aneurysm": 0.2, "cerebral_arteries": 0.3}






def fit(ours: Centerlines, reference: Centerlines, openings) -> dict:
    """Return the worst line's mean distance / R, radius ratio and end offset / R of `ours` against `reference`.

    Lines are first oriented inlet -> outlet (an imported file need not be) and matched by their outlet end.
    """
    inlet = next(o for o in openings if o.role == "inlet")
    outlets = sorted((o for o in openings if o.role != "inlet"), key=lambda o: o.cap_id)

    def oriented(cl):
        return [v if np.linalg.norm(cl.points[v[0]] - inlet.center) <= np.linalg.norm(cl.points[v[-1]] - inlet.center)
                else v[::-1] for v in cl.lines]

    ref_lines = oriented(reference)
    rows = []
    for line in oriented(ours):
        x = ours.points[line]
        outlet = min(outlets, key=lambda o: np.linalg.norm(o.center - x[-1]))
        match = min(ref_lines, key=lambda v: np.linalg.norm(reference.points[v[-1]] - outlet.center))
        v, vr = reference.points[match], reference.radius[match]
        local = vr[cKDTree(v).query(x)[1]]
        rows.append((np.mean(distance_to_polyline(x, v) / local), arc_median(x, ours.radius[line]) / arc_median(v, vr),
                     max(np.linalg.norm(v[0] - x[0]) / inlet.radius, np.linalg.norm(v[-1] - x[-1]) / outlet.radius)))
    rows = np.array(rows)
    return {"lines": ours.n_lines, "reference_lines": reference.n_lines, "mean_d_over_r": rows[:, 0].max(),
            "radius_ratio_min": rows[:, 1].min(), "radius_ratio_max": rows[:, 1].max(), "end_offset": rows[:, 2].max()}


def load(data_dir: Path, model: dict):
    """Return the MeshModel of the model's surface with the manifest's inlet."""
    path, scale = data_dir / model["surfaces"][0]["file"], model["scale_to_mm"]
    loaded = load_model(path, scale=scale)
    inlet_point = np.array(model["inlet_point"]) * scale
    inlet = int(np.argmin([np.linalg.norm(o.center - inlet_point) for o in loaded.openings]))
    if loaded.openings[inlet].role != "inlet":
        loaded = load_model(path, scale=scale, inlet=inlet)
    return loaded


def run_vmtk(vmtk_python: str, data_dir: Path, model: dict):
    """Return ({seconds, cpu}, Centerlines in mm) of VMTK's centerlines computed now, or (None, None)."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "vmtk.vtp"
        run = subprocess.run([vmtk_python, "-c", VMTK_SCRIPT, str(data_dir / model["surfaces"][0]["file"]),
                              str(model["scale_to_mm"]), json.dumps(model["inlet_point"]),
                              str(VMTK_STEP.get(model["id"], 0.5)), str(out)], capture_output=True, text=True)
        if run.returncode != 0 or not out.exists():
            print(f"VMTK failed on {model['id']}: {run.stderr[-400:]}", file=sys.stderr)
            return None, None
        return json.loads(Path(f"{out}.json").read_text()), read_centerlines(out)


def tube_benchmark(n_points=100_000, n_lines=100, n_segments=100, seed=0) -> dict:
    """Return the time of the tube function on points on 100 wavy tubes of 100 segments (step 0.2 r)."""
    rng = np.random.default_rng(seed)
    polylines, radii, queries = [], [], []
    for _ in range(n_lines):
        r = rng.uniform(0.5, 3)
        s = np.arange(n_segments + 1) * 0.2 * r
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        pts = rng.uniform(-50, 50, 3) + s[:, None] * d + 2 * r * np.column_stack([np.sin(s / (3 * r)), np.cos(s / (4 * r)), 0 * s])
        polylines.append(pts)
        radii.append(np.full(len(pts), r))
        u = rng.normal(size=(n_points // n_lines, 3))
        queries.append(pts[rng.integers(0, len(pts), len(u))] + r * u / np.linalg.norm(u, axis=1)[:, None])
    cl = Centerlines.from_polylines(polylines, radii)
    x = np.concatenate(queries)
    tube_function(x[:10], cl)
    times = [timed(tube_function, x, cl)[1] for _ in range(3)]
    return {"points": len(x), "segments": n_lines * n_segments, "seconds_best": min(t[0] for t in times),
            "cpu_best": min(t[1] for t in times)}


def timed(func, *args):
    """Return (func(*args), (wall seconds, CPU seconds of this process, all threads))."""
    t0, c0 = time.perf_counter(), time.process_time()
    result = func(*args)
    return result, (time.perf_counter() - t0, time.process_time() - c0)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("data", nargs="?", default=str(ROOT.parent / "shared" / "data"))
    parser.add_argument("--vmtk-python", default="/tmp/vmtk312/bin/python")
    args = parser.parse_args(argv)
    data_dir = Path(args.data)
    models = json.loads((data_dir / "manifest.json").read_text())["models"]
    has_vmtk = Path(args.vmtk_python).exists()
    rows = []
    for model in models:
        loaded = load(data_dir, model)
        ours, (seconds, cpu) = timed(compute_centerlines, loaded.capped, loaded.openings)
        _, (sizing_seconds, _) = timed(edge_length_field, loaded.capped, loaded.openings, ours)
        stored = read_centerlines(data_dir / f"{model['id']}_centerlines.vtp", scale=model["scale_to_mm"])
        row = {"model": model["id"], "points": loaded.capped.n_points, "seconds": seconds, "cpu": cpu,
               "sizing_seconds": sizing_seconds, **fit(ours, stored, loaded.openings)}
        if has_vmtk:
            vmtk_time, vmtk = run_vmtk(args.vmtk_python, data_dir, model)
            if vmtk_time:
                row.update(vmtk_seconds=vmtk_time["seconds"], vmtk_cpu=vmtk_time["cpu"],
                           vmtk_now_vs_stored=fit(vmtk, stored, loaded.openings)["mean_d_over_r"])
        rows.append(row)
        print(json.dumps(row, default=float), flush=True)
    print("\n| model | capped points | lines (ours / VMTK) | ours wall / CPU (s) | VMTK wall / CPU (s) "
          "| mean dist / R (worst line) | median R ours / VMTK | end offset / R | sizing (s) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        vmtk_s = f"{r['vmtk_seconds']:.2f} / {r['vmtk_cpu']:.2f}" if r.get("vmtk_seconds") else "n/a"
        print(f"| {r['model']} | {r['points']} | {r['lines']} / {r['reference_lines']} | {r['seconds']:.2f} / {r['cpu']:.2f} "
              f"| {vmtk_s} "
              f"| {r['mean_d_over_r']:.3f} | {r['radius_ratio_min']:.3f}–{r['radius_ratio_max']:.3f} "
              f"| {r['end_offset']:.3f} | {r['sizing_seconds']:.2f} |")
    tube = tube_benchmark()
    print(f"\ntube function: {tube['points']} points × {tube['segments']} segments: best {tube['seconds_best']:.3f} s "
          f"wall, {tube['cpu_best']:.3f} s CPU")


if __name__ == "__main__":
    main()
