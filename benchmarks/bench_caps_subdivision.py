"""Time find_openings, cap_openings and one level of Loop subdivision on the real surfaces.

Run: python benchmarks/bench_caps_subdivision.py [DATA_DIR]   (prints a Markdown table)
"""

import json
import sys
import time
from pathlib import Path

import numpy as np

from vascfem.surface.capping import cap_openings
from vascfem.surface.openings import assign_caps, find_openings
from vascfem.surface.subdivision import loop_subdivide
from vascfem.surface.io import read_surface
from vascfem.geometry.topology import boundary_loops, signed_volume

DATA = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).resolve().parents[2] / "shared" / "data"


def seconds(func, *args, **kwargs):
    """Return (result, wall seconds) of one call."""
    t0 = time.perf_counter()
    result = func(*args, **kwargs)
    return result, time.perf_counter() - t0


def main():
    manifest = json.loads((DATA / "manifest.json").read_text())
    print("| surface | triangles | openings | find (s) | cap (s) | cap triangles | subdivide ×1 (s) |")
    print("|---|---|---|---|---|---|---|")
    for model in manifest["models"]:
        for entry in model["surfaces"]:
            surface = read_surface(DATA / entry["file"], scale=model["scale_to_mm"])
            if not boundary_loops(surface.triangles) or entry["file"].endswith("_raw.stl"):
                continue
            capped = cap_openings(surface, assign_caps(find_openings(surface)), warn=lambda m: None)
            if signed_volume(capped.points, capped.triangles) < 0:  # an inward file: make it outward
                surface.triangles = surface.triangles[:, ::-1].copy()
            openings, t_find = seconds(find_openings, surface)
            capped, t_cap = seconds(cap_openings, surface, assign_caps(openings), warn=lambda m: None)
            _, t_sub = seconds(loop_subdivide, capped, 1)
            n_cap = int(np.count_nonzero(capped.ids > 1))
            print(f"| {entry['file']} | {surface.n_triangles} | {len(openings)} | {t_find:.3f} | "
                  f"{t_cap:.3f} | {n_cap} | {t_sub:.3f} |")


if __name__ == "__main__":
    main()
