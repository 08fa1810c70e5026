"""The whole quadratic pipeline per shared model, and its scaling with R_el on cerebral_arteries.

    python benchmarks/pipeline.py models              # `vascfem mesh` defaults on every model
    python benchmarks/pipeline.py scaling [R_el ...] [--json F]  # cerebral_arteries at R_el 0.3 0.2 0.15 0.1

Each run is a fresh `vascfem mesh ... --json` child process (numba caches warm, so compile time
is not counted; run once before to fill them), timed per stage by the pipeline's own log; CPU
seconds and peak memory are GNU time's for the child and its own children (the core mesher runs in
one): the peak is the largest resident set of any one of those processes. Prints a Markdown table,
and for `scaling` also the cost per quadratic cell (CPU µs and peak bytes) and, with `--json F`,
the rows.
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
STAGES = ["check", "ends", "cap", "subdivide", "centerlines", "sizing", "remesh", "volume", "quadratic"]


def run(surface: Path, scale: float, *extra: str) -> dict:
    """Return the --json summary of one `vascfem mesh` run, with wall seconds and peak memory added."""
    with tempfile.TemporaryDirectory() as tmp:
        cmd = ["/usr/bin/time", "-f", "%M %U %S", sys.executable, "-m", "vascfem.app.cli", "mesh", str(surface), "--scale", str(scale),
               "-o", f"{tmp}/mesh.msh", "--json", *extra]
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "VASCFEM_PEAK_PER_SPAN": "1"})
        wall = time.perf_counter() - t0
    if proc.returncode:
        raise SystemExit(f"{surface.name}: exit {proc.returncode}: {proc.stderr.strip().splitlines()[-1]}")
    summary = json.loads(proc.stdout)
    summary["wall"] = wall
    peak_kib, user, system = proc.stderr.strip().splitlines()[-1].split()
    # GNU time's figure is the peak since the last per-stage reset (vascfem.base.memory), so the run's peak
    # is the largest of it and the stages' own peaks
    spans = summary["stages"] + summary.get("after_stages", [])
    summary["peak_mb"] = max([int(peak_kib) / 1024] + [st["peak_mb"] for st in spans if st.get("peak_mb")])
    summary["cpu"] = float(user) + float(system)
    summary["load"] = os.getloadavg()[0]
    return summary


def row(name: str, s: dict) -> str:
    stage = {st["name"]: st["seconds"] for st in s["stages"]}
    cells = s["cells"]
    return (f"| {name} | " + " | ".join(f"{stage.get(k, 0):.1f}" for k in STAGES)
            + f" | {s['wall']:.1f} | {s['cpu']:.1f} | {cells.get('tetra10', 0):,} | {cells.get('wedge18', 0):,} "
            f"| {s['peak_mb']:.0f} | {s['load']:.1f} |")


HEADER = ("| case | " + " | ".join(STAGES) + " | wall s (incl. verify + write) | CPU s | tet10 | wedge18 | peak MB "
          "| load |\n" + "|---" * (len(STAGES) + 7) + "|")


def models() -> None:
    manifest = json.loads((DATA / "manifest.json").read_text())
    print(HEADER)
    for m in manifest["models"]:
        surface = next(s for s in m["surfaces"] if s["stats"]["boundary_loops"] > 0 and "raw" not in s["file"])
        print(row(m["id"], run(DATA / surface["file"], m["scale_to_mm"])), flush=True)


def cost_table(runs: dict[float, dict]) -> str:
    """Return the cost per quadratic cell of each R_el run: CPU µs, volume and quadratic stage µs, peak bytes."""
    lines = ["| R_el | cells | CPU µs / cell | volume µs / cell | quadratic µs / cell | peak bytes / cell |",
             "|---|---|---|---|---|---|"]
    for rel, s in runs.items():
        n = sum(s["cells"].get(t, 0) for t in ("tetra10", "wedge18"))
        stage = {st["name"]: st["seconds"] for st in s["stages"]}
        lines.append(f"| {rel} | {n:,} | {1e6 * s['cpu'] / n:.1f} | {1e6 * stage.get('volume', 0) / n:.1f} "
                     f"| {1e6 * stage.get('quadratic', 0) / n:.1f} | {s['peak_mb'] * 2 ** 20 / n:.0f} |")
    return "\n".join(lines)


def scaling(rels: list[float], out: str | None = None) -> None:
    print(HEADER)
    runs = {}
    for rel in rels:
        runs[rel] = run(DATA / "cerebral_arteries.stl", 1.0, "--rel", str(rel))
        print(row(f"cerebral_arteries R_el {rel}", runs[rel]), flush=True)
        if out:
            Path(out).write_text(json.dumps({str(r): s for r, s in runs.items()}, indent=1))
    print("\n" + cost_table(runs))
    print("\n" + peak_table(runs))


def peak_table(runs: dict[float, dict]) -> str:
    """Return the peak resident set (MB) of the main process in each stage, the verification and the writes,
    and the largest child's (the core mesher), per R_el run (`vascfem.base.memory`)."""
    names = STAGES + ["verify", "write", "children"]
    lines = ["| R_el | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
    for rel, s in runs.items():
        peak = {st["name"]: st.get("peak_mb") for st in s["stages"] + s.get("after_stages", [])}
        lines.append(f"| {rel} | " + " | ".join("–" if peak.get(k) is None else f"{peak[k]:.0f}" for k in names) + " |")
    return "\n".join(lines)


if __name__ == "__main__":
    args = sys.argv[1:]
    out = args[args.index("--json") + 1] if "--json" in args else None
    args = [a for i, a in enumerate(args) if a != "--json" and (i == 0 or args[i - 1] != "--json")]
    what = args[0] if args else "models"
    if what == "models":
        models()
    else:
        scaling([float(r) for r in args[1:]] or [0.3, 0.2, 0.15, 0.1], out)
