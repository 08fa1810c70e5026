"""Time check_surface (all repairs + verification) and self_intersections on the shared surfaces.

Usage: python benchmarks/bench_check.py [DATA_DIR]   (prints a Markdown table; CPU seconds of one call,
which on a shared machine are closer to the code's own cost than wall seconds)
"""

import json
import sys
import time
from pathlib import Path

from vascfem.surface.check import repair_surface
from vascfem.geometry.intersections import box_grid, self_intersections
from vascfem.surface.io import read_surface


def cpu(func, *args):
    """Return (result, CPU seconds of one call)."""
    t0 = time.process_time()
    out = func(*args)
    return out, time.process_time() - t0


def main(data_dir: Path) -> None:
    manifest = json.loads((data_dir / "manifest.json").read_text())
    print("| surface | triangles | repairs | check (s) | grid entries | self_intersections (s) |")
    print("|---|---|---|---|---|---|")
    for model in manifest["models"]:
        for entry in model["surfaces"]:
            surface = read_surface(data_dir / entry["file"], scale=model["scale_to_mm"])
            (checked, report), t_check = cpu(repair_surface, surface)
            entries = len(box_grid(checked.points, checked.triangles).keys)
            self_intersections(checked)  # compile (or load) the numba kernels first
            _, t_int = cpu(self_intersections, checked)
            print(f"| {entry['file']} | {surface.n_triangles} | {len(report.repairs)} | {t_check:.2f} | "
                  f"{entries} | {t_int:.2f} |")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).resolve().parents[2] / "shared" / "data")
