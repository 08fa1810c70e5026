"""The label-map corpus of issue 28 meshed across R_el and smoothing: does vascfem mesh the whole class?

    python benchmarks/corpus.py [--rel 0.2,0.5,0.7,1.0] [--smooth none,taubin] [--timeout S] [CASE ...]

Each case of `tests/marching.py`'s CORPUS (a shared model voxelised at CT / MR spacing, anisotropic,
through marching cubes: open at the image border, closed, an end rounded inside the image, small holes
punched; the shared surfaces read in place) is made once and written to a temporary STL, then meshed by
`vascfem mesh CASE.stl -o CASE.msh --rel R [--smooth taubin] [--fill-hole K ...] --json`, each run in a
process of its own (killed after --timeout; the punched holes named with --fill-hole: see the README for
why). Prints one Markdown row per run: case, R_el, smoothing, exit code, cells, the boundary layer's
coverage from the volume stage's JSON (shares of the wall area: full / thinned / none when the stage
reports them, else thinned / unusable), vertices the smoothing pulled back to undo its crossings, wall
and CPU seconds, peak RSS of the run, and the error's first words.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from marching import CORPUS, corpus_surface  # noqa: E402

from vascfem.surface.io import write_surface  # noqa: E402

DATA = Path(os.environ.get("VASCFEM_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))
CLI = "import sys; from vascfem.app.cli import main; sys.exit(main(sys.argv[1:]))"


def coverage(volume: dict) -> str:
    """Return the layer's coverage shares of the wall area as 'full / thinned / none' (or 'thinned / unusable')."""
    if "bl_area_share_full" in volume:
        return " / ".join(f"{volume[k]:.2%}" for k in ("bl_area_share_full", "bl_area_share_thinned",
                                                         "bl_area_share_none"))
    return f"— / {volume.get('bl_area_thinned', 0):.2%} / {volume.get('bl_area_unusable', 0):.2%}"


def run(path: Path, facts: dict, rel: float, smooth: str, timeout: float) -> tuple[int, dict | None, str, tuple]:
    """Return (exit code (-9: killed at the timeout), the --json summary or None, stderr, (wall s, CPU s, peak
    RSS MB)) of one `vascfem mesh` in a process of its own."""
    argv = ["mesh", str(path), "-o", str(path.with_suffix(".msh")), "--rel", str(rel), "--json"]
    if smooth != "none":
        argv += ["--smooth", smooth]
    for k in facts["hole_loops"]:
        argv += ["--fill-hole", str(k)]
    out, err = path.with_suffix(".out"), path.with_suffix(".err")
    start = time.perf_counter()
    with out.open("w") as stdout, err.open("w") as stderr:
        proc = subprocess.Popen([sys.executable, "-c", CLI, *argv], stdout=stdout, stderr=stderr)
        timer = threading.Timer(timeout, proc.kill)
        timer.start()
        _, status, usage = os.wait4(proc.pid, 0)
        timer.cancel()
    code = os.waitstatus_to_exitcode(status)
    cost = (time.perf_counter() - start, usage.ru_utime + usage.ru_stime, usage.ru_maxrss / 1024)
    return code, json.loads(out.read_text()) if code == 0 else None, err.read_text(), cost


def row(case: str, rel: float, smooth: str, code: int, summary: dict | None, err: str, cost: tuple) -> str:
    """Return the Markdown row of one run."""
    seconds = " | ".join(f"{v:.0f}" for v in cost)
    if summary is None:
        first = next((line for line in err.splitlines() if "error" in line), err.strip()[-160:] or "killed")
        return f"| {case} | {rel} | {smooth} | {code} | | | | {seconds} | {first[:200]} |"
    stages = {s["name"]: s for s in summary["stages"]}
    pulled = stages.get("smooth", {}).get("pulled_back", "")
    return (f"| {case} | {rel} | {smooth} | {code} | {sum(summary['cells'].values())} | {coverage(stages['volume'])} | "
            f"{pulled} | {seconds} | |")


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("cases", nargs="*", default=list(CORPUS), help="corpus cases (default: all)")
    parser.add_argument("--rel", default="0.2,0.5,0.7,1.0", help="R_el values, comma-separated")
    parser.add_argument("--smooth", default="none,taubin", help="smoothing methods, comma-separated")
    parser.add_argument("--timeout", type=float, default=900, help="wall seconds per run before it is killed")
    args = parser.parse_args(argv)
    print(f"<!-- {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, load {os.getloadavg()[0]:.1f} -->")
    print("| case | R_el | smooth | exit | cells | layer full / thinned / none | pulled back | wall s | CPU s "
          "| peak MB | error |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for case in args.cases:
            surface, facts = corpus_surface(case, DATA)
            path = Path(tmp) / f"{case}.stl"
            write_surface(path, surface)
            for rel in (float(r) for r in args.rel.split(",")):
                for smooth in args.smooth.split(","):
                    print(row(case, rel, smooth, *run(path, facts, rel, smooth, args.timeout)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
