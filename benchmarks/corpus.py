"""The label-map corpus of issue 28 meshed across R_el and smoothing: does vascfem mesh the whole class?

    python benchmarks/corpus.py [--rel 0.2,0.5,0.7,1.0] [--smooth none,taubin] [--timeout S] [CASE ...]

Each case of `tests/marching.py`'s CORPUS (a shared model voxelised at CT / MR spacing, anisotropic,
through marching cubes: open at the image border, closed, an end rounded inside the image, small holes
punched; the shared surfaces read in place) is made once and written to a temporary STL, then meshed by
`vascfem mesh CASE.stl -o CASE.msh --rel R [--smooth taubin] [--fill-hole K ...] --json` in this process
(the punched holes named with --fill-hole: see the README for why). Prints one Markdown row per run:
case, R_el, smoothing, exit code, cells, the boundary layer's coverage from the volume stage's JSON
(shares of the wall area: full / thinned / none when the stage reports them, else thinned / unusable),
vertices the smoothing pulled back to undo its crossings, wall seconds, and the error's first words.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from marching import CORPUS, corpus_surface  # noqa: E402

from vascfem.app.cli import main as vascfem  # noqa: E402
from vascfem.surface.io import write_surface  # noqa: E402

DATA = Path(os.environ.get("VASCFEM_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))


def coverage(volume: dict) -> str:
    """Return the layer's coverage shares of the wall area as 'full / thinned / none' (or 'thinned / unusable')."""
    if "bl_area_share_full" in volume:
        return " / ".join(f"{volume[k]:.2%}" for k in ("bl_area_share_full", "bl_area_share_thinned",
                                                         "bl_area_share_none"))
    return f"— / {volume.get('bl_area_thinned', 0):.2%} / {volume.get('bl_area_unusable', 0):.2%}"


def run(path: Path, facts: dict, rel: float, smooth: str, timeout: float) -> tuple[int, dict | None, str, float]:
    """Return (exit code, the --json summary or None, stderr, wall seconds) of one `vascfem mesh`."""
    argv = ["mesh", str(path), "-o", str(path.with_suffix(".msh")), "--rel", str(rel), "--json",
            "--timeout", str(timeout)]
    if smooth != "none":
        argv += ["--smooth", smooth]
    for k in facts["hole_loops"]:
        argv += ["--fill-hole", str(k)]
    out, err = io.StringIO(), io.StringIO()
    start = time.perf_counter()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = vascfem(argv)
    seconds = time.perf_counter() - start
    return code, json.loads(out.getvalue()) if code == 0 else None, err.getvalue(), seconds


def row(case: str, rel: float, smooth: str, code: int, summary: dict | None, err: str, seconds: float) -> str:
    """Return the Markdown row of one run."""
    if summary is None:
        first = next((line for line in err.splitlines() if line.startswith("error")), err.strip()[-160:])
        return f"| {case} | {rel} | {smooth} | {code} | | | | {seconds:.0f} | {first[:160]} |"
    stages = {s["name"]: s for s in summary["stages"]}
    pulled = stages.get("smooth", {}).get("pulled_back", "")
    return (f"| {case} | {rel} | {smooth} | {code} | {sum(summary['cells'].values())} | {coverage(stages['volume'])} | "
            f"{pulled} | {seconds:.0f} | |")


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("cases", nargs="*", default=list(CORPUS), help="corpus cases (default: all)")
    parser.add_argument("--rel", default="0.2,0.5,0.7,1.0", help="R_el values, comma-separated")
    parser.add_argument("--smooth", default="none,taubin", help="smoothing methods, comma-separated")
    parser.add_argument("--timeout", type=float, default=1800, help="seconds per run (vascfem --timeout)")
    args = parser.parse_args(argv)
    print(f"<!-- {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, load {os.getloadavg()[0]:.1f} -->")
    print("| case | R_el | smooth | exit | cells | layer full / thinned / none | pulled back | s | error |")
    print("|---|---|---|---|---|---|---|---|---|")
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
