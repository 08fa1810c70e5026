"""Benchmark of the core meshers (TetGen, HXT) on the same inner surfaces of the shared models.

    python benchmarks/core_mesher.py [MODEL ...] [--meshers tetgen,hxt] [--repeat 2] [--cache DIR] [--json OUT]

Each model is prepared untimed as the pipeline does it (check, caps, centerlines, sizing, remesh,
a 3-sublayer boundary layer with default options); its inner surface (the layer's top) is what the
core mesher fills. With `--cache DIR` the inner surfaces are kept there as .npz and reused. Timed:
`vascfem.volume.core.tetrahedralize(inner, 0.8, mesher)` (child process included; fastest of
`--repeat` runs), wall seconds and the child's CPU seconds (the steadier figure on a shared machine). Untimed, on the result: tets per second, min dihedral angle and how many tets
lie under 10°, the radius ratio ρ = 3 r_in / R (min, 1st and 5th percentile, median), the size
conformity (each tet's mean edge / (0.8 × the mean surface edge at the nearest surface point):
median, p10, p90, near the wall = within one local edge), and failures (the error line).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from volume import DATA, MODELS, pipeline_prepared  # noqa: E402


def inner_surface(name: str, cache: Path | None):
    """Return the inner surface of the default 3-sublayer boundary layer of model `name`."""
    from vascfem.model import Surface
    from vascfem.volume.boundary_layer import grow_boundary_layer

    path = cache / f"{name}.npz" if cache else None
    if path and path.is_file():
        with np.load(path) as d:
            return Surface(d["points"], d["triangles"], d["ids"])
    manifest = {m["id"]: m for m in json.loads((DATA / "manifest.json").read_text())["models"]}
    inner = grow_boundary_layer(pipeline_prepared(manifest[name]), 3).inner
    if path:
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez(path, points=inner.points, triangles=inner.triangles, ids=inner.ids)
    return inner


def quality(nodes: np.ndarray, tets: np.ndarray, inner, volume_factor: float = 0.8) -> dict:
    """Return the dihedral, radius-ratio and size-conformity figures of a core mesh."""
    from scipy.spatial import cKDTree

    from vascfem.volume.core import mean_edge_lengths
    from vascfem.volume.measures import tet_dihedral_angles, tet_radius_ratio

    dihedral = tet_dihedral_angles(nodes, tets).min(axis=1)
    rho = tet_radius_ratio(nodes, tets)
    used, local = np.unique(inner.triangles, return_inverse=True)
    h = mean_edge_lengths(inner.points[used], local.reshape(-1, 3))
    p = nodes[tets]
    edge = np.linalg.norm(p[:, [0, 0, 0, 1, 1, 2]] - p[:, [1, 2, 3, 2, 3, 3]], axis=2).mean(axis=1)
    dist, near = cKDTree(inner.points[used]).query(p.mean(axis=1))
    ratio = edge / (volume_factor * h[near])
    wall = dist < h[near]

    def spread(r):
        return [round(float(np.median(r)), 2), round(float(np.percentile(r, 10)), 2), round(float(np.percentile(r, 90)), 2)]

    return dict(min_dihedral=round(float(dihedral.min()), 2), below_10deg=int((dihedral < 10).sum()),
                dihedral_p1=round(float(np.percentile(dihedral, 1)), 2),
                rho_min=round(float(rho.min()), 3), rho_p1=round(float(np.percentile(rho, 1)), 3),
                rho_p5=round(float(np.percentile(rho, 5)), 3), rho_median=round(float(np.median(rho)), 3),
                size_ratio=spread(ratio), size_ratio_near_wall=spread(ratio[wall]), size_ratio_inside=spread(ratio[~wall]))


def _child_cpu() -> float:
    """Return the CPU seconds (user + system) of this process's finished children."""
    import resource

    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def bench(name: str, meshers: list[str], repeat: int, cache: Path | None) -> list[dict]:
    """Return one row per mesher for model `name`."""
    from vascfem.errors import VascfemError
    from vascfem.volume.core import tetrahedralize

    inner = inner_surface(name, cache)
    rows = []
    for mesher in meshers:
        row = dict(model=name, mesher=mesher, triangles=inner.n_triangles, load=round(os.getloadavg()[0], 1))
        try:
            runs = []
            for _ in range(repeat):
                t, c = time.perf_counter(), _child_cpu()
                nodes, tets = tetrahedralize(inner, 0.8, mesher, check=False)
                runs.append((time.perf_counter() - t, _child_cpu() - c))
        except VascfemError as err:
            rows.append({**row, "failed": str(err)})
            continue
        seconds, cpu = min(runs)
        row.update(seconds=round(seconds, 2), child_cpu=round(cpu, 2), tets=len(tets), points=len(nodes),
                   tets_per_second=int(len(tets) / seconds), tets_per_cpu_second=int(len(tets) / cpu),
                   **quality(nodes, tets, inner))
        rows.append(row)
    return rows


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("models", nargs="*", default=MODELS)
    parser.add_argument("--meshers", default="tetgen,hxt")
    parser.add_argument("--repeat", type=int, default=2, help="time each mesher this many times, keep the fastest")
    parser.add_argument("--cache", type=Path, help="keep the prepared inner surfaces here (.npz)")
    parser.add_argument("--json", help="also write the rows here")
    args = parser.parse_args(argv)
    print(f"# {platform.node()} {platform.machine()}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}, "
          f"{time.strftime('%Y-%m-%d %H:%M')}", flush=True)
    rows = []
    for name in args.models:
        for row in bench(name, args.meshers.split(","), args.repeat, args.cache):
            rows.append(row)
            print(json.dumps(row), flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
