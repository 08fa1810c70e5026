"""No valid vessel refused (issue 28): the example vessel and the shared models meshed at several R_el
with the boundary layer on, each run checked by Gmsh's own `minDetJac`.

    python benchmarks/layer_sweep.py [--models example_vessel,carotid_bifurcation,...] [--rels 0.3,0.2,0.5]
                                     [--jobs 2] [--json OUT.json] [--set key=value ...]
    VASCFEM_SRC=/path/to/other/checkout python benchmarks/layer_sweep.py ...   # the same rows for that code

Each case is one `vascfem mesh SURFACE --rel R -o case.msh --json` in a child process (its exit code
as a user sees it). Prints one Markdown row per case: exit code, cells, the layer's coverage as shares
of the wall area (full / thinned / none), the remesher's local target shrink (share of the area and
least factor, when the remesh stage reports one), the least prism scaled Jacobian and core dihedral,
Gmsh's least minDetJac over the file, and the wall-clock seconds of the child.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("VASCFEM_DATA", ROOT.parent / "shared" / "data"))
SCALES = {"example_vessel": 1.0, "ica_tube": 1.0, "carotid_bifurcation": 1000.0, "cerebral_aneurysm": 1000.0,
          "abdominal_aorta": 1.0, "abdominal_aorta_capped": 1.0, "cerebral_arteries": 1.0}
SOURCE = ("import os, sys\nif os.environ.get('VASCFEM_SRC'):\n    sys.path.insert(0, os.environ['VASCFEM_SRC'])\n"
          "    sys.meta_path[:] = [f for f in sys.meta_path if 'editable' not in type(f).__module__]\n")
"""Children import vascfem from $VASCFEM_SRC when it is set (another checkout, for before/after rows)."""
CLI = SOURCE + "from vascfem.app.cli import main; sys.exit(main(sys.argv[1:]))"
GMSH_CHECK = ("import sys, json, gmsh; gmsh.initialize(['-noenv']); gmsh.option.setNumber('General.Terminal', 0); "
              "gmsh.open(sys.argv[1]); m = min(min(gmsh.model.mesh.getElementQualities(t, 'minDetJac')) "
              "for t in gmsh.model.mesh.getElements(3)[1]); print(json.dumps(float(m)))")


def surface_path(model: str, folder: Path) -> Path:
    """Return the surface file of a model: the example vessel written by vascfem, or the shared file."""
    if model != "example_vessel":
        return DATA / f"{model}.stl"
    from vascfem.app.example import build_example_vessel
    from vascfem.surface.io import write_surface

    path = folder / "example_vessel.stl"
    if not path.exists():
        write_surface(path, build_example_vessel())
    return path


def run_case(model: str, rel: float, folder: Path, extra: list[str]) -> dict:
    """Return the facts of one `vascfem mesh` run (exit code, counts, layer, quality, Gmsh's minDetJac, seconds)."""
    out = folder / f"{model}_{rel}.msh"
    argv = ["mesh", str(surface_path(model, folder)), "--scale", str(SCALES[model]), "--rel", str(rel),
            "-o", str(out), "--json", *extra]
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, "-c", CLI, *argv], capture_output=True, text=True)
    row = {"model": model, "rel": rel, "exit": done.returncode, "seconds": round(time.perf_counter() - t0, 1)}
    if done.returncode != 0:
        return row | {"error": done.stderr.strip().splitlines()[-1] if done.stderr.strip() else ""}
    summary = json.loads(done.stdout)
    stage = {s["name"]: s for s in summary["stages"]}
    volume, remesh = stage["volume"], stage["remesh"]
    if "bl_area_thinned" in volume:  # the code before issue 28 reported thinned (all) and unusable shares
        thinned, unusable = volume["bl_area_thinned"], volume["bl_area_unusable"]
        volume |= {"bl_area_share_full": 1 - thinned, "bl_area_share_thinned": thinned - unusable,
                   "bl_area_share_none": unusable}
    check = subprocess.run([sys.executable, "-c", GMSH_CHECK, str(out)], capture_output=True, text=True)
    out.unlink(missing_ok=True)
    return row | {
        "cells": sum(summary["cells"].values()),
        "wall_vertices_moved": volume.get("bl_wall_vertices_moved"),
        "full": volume.get("bl_area_share_full"), "thinned": volume.get("bl_area_share_thinned"),
        "none": volume.get("bl_area_share_none"),
        "shrunk": remesh.get("target_shrunk_area_share"), "shrunk_min": remesh.get("target_shrunk_min_factor"),
        "prism_min_scaled_jacobian": volume.get("prism_min_scaled_jacobian"),
        "core_min_dihedral": volume.get("core_tet_min_dihedral_deg"),
        "f_max": remesh.get("max_f"), "gmsh_min_det_jac": json.loads(check.stdout) if check.returncode == 0 else None,
        "warnings": len(summary["warnings"]),
    }


def markdown(rows: list[dict]) -> str:
    """Return the Markdown table of the rows."""
    def share(v):
        return "" if v is None else f"{100 * v:.2f}%"

    lines = ["| model | R_el | exit | cells | layer full / thinned / none | target shrunk (area, least) | "
             "prism min scaled J | core min dihedral | Gmsh min minDetJac | s |", "|" + "---|" * 10]
    for r in rows:
        if r["exit"]:
            lines.append(f"| {r['model']} | {r['rel']} | {r['exit']} | {r.get('error', '')} | | | | | | {r['seconds']} |")
            continue
        shrunk = "" if r["shrunk"] is None else f"{share(r['shrunk'])}, {r['shrunk_min']:.2f}" if r["shrunk"] else "0"
        lines.append(f"| {r['model']} | {r['rel']} | 0 | {r['cells']} | {share(r['full'])} / {share(r['thinned'])} / "
                     f"{share(r['none'])} | {shrunk} | {r['prism_min_scaled_jacobian']} | {r['core_min_dihedral']} | "
                     f"{r['gmsh_min_det_jac']:.3g} | {r['seconds']} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", default="example_vessel,ica_tube,carotid_bifurcation,cerebral_aneurysm,"
                                            "abdominal_aorta,cerebral_arteries")
    parser.add_argument("--rels", default="0.3,0.2,0.5,0.7,1.0")
    parser.add_argument("--jobs", type=int, default=1)
    parser.add_argument("--json", help="also write the rows to this JSON file")
    parser.add_argument("--set", action="append", default=[], help="extra mesh option KEY=VALUE (flag --key value)")
    args = parser.parse_args()
    extra = [a for kv in args.set for a in (f"--{kv.split('=')[0].replace('_', '-')}", kv.split("=", 1)[1])]
    cases = [(m, float(r)) for m in args.models.split(",") for r in args.rels.split(",")]
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        surface_path("example_vessel", folder)
        with ThreadPoolExecutor(args.jobs) as pool:
            rows = list(pool.map(lambda c: run_case(*c, folder, extra), cases))
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    print(markdown(rows))


if __name__ == "__main__":
    main()
