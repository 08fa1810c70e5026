"""Marching-cubes surfaces of the shared models meshed with default options (issue 15, item 4).

    python benchmarks/marching_cubes.py [MODEL[:SPACING_MM] ...]

Each surface is made by `tests/marching.py` (the capped model voxelised at a tenth of its smallest
end radius unless a spacing is given, marching cubes, ends open at an axis plane), then meshed by
`vascfem.mesh_vessel` with default options. Prints one Markdown row per model: spacing, triangles,
CPU seconds (this process and its children: the core mesher runs in one), peak RSS, and the share
of the wall area where the boundary layer was thinned, below half, below 10%, and the least factor.
"""

from __future__ import annotations

import os
import resource
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from marching import marching_cubes_surface  # noqa: E402

import vascfem  # noqa: E402
from vascfem.errors import VascfemError  # noqa: E402
from vascfem.surface.io import write_surface  # noqa: E402

DATA = Path(os.environ.get("VASCFEM_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))
SCALES = {"ica_tube": 1.0, "carotid_bifurcation": 1000.0, "cerebral_aneurysm": 1000.0, "abdominal_aorta": 1.0,
          "cerebral_arteries": 1.0}


def cpu() -> float:
    """Return the user + system CPU seconds of this process and its finished children."""
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def peak_mb() -> float:
    return max(resource.getrusage(r).ru_maxrss for r in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)) / 1024


def row(model: str, spacing: float | None) -> str:
    """Return the Markdown row of one model."""
    scale = SCALES[model]
    t0 = cpu()
    surface, facts = marching_cubes_surface(DATA / f"{model}.stl", scale=scale, spacing=spacing)
    t1 = cpu()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"{model}_mc.stl"
        write_surface(path, surface)
        try:
            mesh = vascfem.mesh_vessel(path, scale=scale)
        except VascfemError as err:
            return f"| {model} | {facts['spacing_mm']:.3g} | {facts['triangles']} | {t1 - t0:.1f} | failed: {err} |"
    t2 = cpu()
    layer = next(r.counts for r in mesh.log if r.name == "volume")
    cells = sum(len(b.data) for b in mesh.volume.cells)
    return (f"| {model} | {facts['spacing_mm']:.3g} ({facts['spacing_mm'] / facts['smallest_radius_mm']:.2f} r) | "
            f"{facts['triangles']} | {mesh.surface.n_triangles} | {cells} | {t1 - t0:.1f} | {t2 - t1:.1f} | "
            f"{peak_mb():.0f} | {1 - layer['bl_area_share_full']:.2%} | {layer['bl_area_below_half']:.2%} | "
            f"{layer['bl_area_share_none']:.2%} | {layer['bl_min_factor']:.3f} | {os.getloadavg()[0]:.1f} |")


def main(argv: list[str]) -> int:
    models = argv or ["carotid_bifurcation", "abdominal_aorta", "cerebral_aneurysm", "ica_tube"]
    print(f"<!-- {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} -->")
    print("| model | spacing (mm) | MC triangles | T triangles | cells | MC CPU (s) | mesh CPU (s) | peak RSS (MB) "
          "| wall thinned | below half | below 10% | least factor | load |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for item in models:
        model, _, spacing = item.partition(":")
        print(row(model, float(spacing) if spacing else None), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
