"""The whole quadratic pipeline per shared model, and its scaling with R_el on cerebral_arteries.

    python benchmarks/pipeline.py models              # `vascfem mesh` defaults on every model
    python benchmarks/pipeline.py scaling [R_el ...]  # cerebral_arteries at R_el 0.3 0.2 0.15 0.1

Each run is a fresh `vascfem mesh ... --json` child process (numba caches warm, so compile time
is not counted; run once before to fill them), timed per stage by the pipeline's own log; peak
memory is the child's maximum resident set size (GNU time). Prints a Markdown table.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("VASCFEM_DATA", ROOT.parent / "shared" / "data"))
STAGES = ["check", "cap", "subdivide", "centerlines", "sizing", "remesh", "volume", "quadratic"]


def run(surface: Path, scale: float, *extra: str) -> dict:
    """Return the --json summary of one `vascfem mesh` run, with wall seconds and peak memory added."""
    with tempfile.TemporaryDirectory() as tmp:
        cmd = ["/usr/bin/time", "-f", "%M", sys.executable, "-m", "vascfem.app.cli", "mesh", str(surface), "--scale", str(scale),
               "-o", f"{tmp}/mesh.msh", "--json", *extra]
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True)
        wall = time.perf_counter() - t0
    if proc.returncode:
        raise SystemExit(f"{surface.name}: exit {proc.returncode}: {proc.stderr.strip().splitlines()[-1]}")
    summary = json.loads(proc.stdout)
    summary["wall"] = wall
    summary["peak_mb"] = int(proc.stderr.strip().splitlines()[-1]) / 1024  # GNU time's %M, in KiB
    return summary


def row(name: str, s: dict) -> str:
    stage = {st["name"]: st["seconds"] for st in s["stages"]}
    cells = s["cells"]
    return (f"| {name} | " + " | ".join(f"{stage.get(k, 0):.1f}" for k in STAGES)
            + f" | {s['wall']:.1f} | {cells.get('tetra10', 0):,} | {cells.get('wedge18', 0):,} | {s['peak_mb']:.0f} |")


HEADER = ("| case | " + " | ".join(STAGES) + " | wall s (incl. verify + write) | tet10 | wedge18 | peak MB |\n"
          + "|---" * (len(STAGES) + 5) + "|")


def models() -> None:
    manifest = json.loads((DATA / "manifest.json").read_text())
    print(HEADER)
    for m in manifest["models"]:
        surface = next(s for s in m["surfaces"] if s["stats"]["boundary_loops"] > 0 and "raw" not in s["file"])
        print(row(m["id"], run(DATA / surface["file"], m["scale_to_mm"])), flush=True)


def scaling(rels: list[float]) -> None:
    print(HEADER)
    for rel in rels:
        print(row(f"cerebral_arteries R_el {rel}", run(DATA / "cerebral_arteries.stl", 1.0, "--rel", str(rel))),
              flush=True)


if __name__ == "__main__":
    what = sys.argv[1] if len(sys.argv) > 1 else "models"
    if what == "models":
        models()
    else:
        scaling([float(r) for r in sys.argv[2:]] or [0.3, 0.2, 0.15, 0.1])
