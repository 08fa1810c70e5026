"""Benchmark of the volume stage (prism layer + TetGen core) beside TetGen alone on the same surface.

    python benchmarks/volume.py [MODEL ...] [--prep pipeline|pymeshlab] [--no-split] [--json OUT.json]

Each shared model is prepared (not timed): `--prep pipeline` (default) runs the pipeline's stages
before the volume (check, caps, centerlines, sizing, vascfem.remesh.driver with default options);
`--prep pymeshlab` remeshes the open surface isotropically with pymeshlab at its mean edge length
and caps it with vascfem.surface.capping (the stand-in used before vascfem.remesh.driver landed). Then, timed:
TetGen alone (`vascfem.volume.build.tetrahedralize`, same switches and per-point sizes, child process
included) on that surface — the floor of this stage — and `build_volume` with 3 sublayers (layer,
checks, TetGen on the inner surface, mesh checks), with and without the prism split (--no-split).
Untimed: how the core edges of build_volume follow the sizes, as the ratio of each core tet's mean
edge to volume_factor × the mean surface edge at the nearest inner-surface point (median, p10, p90;
near the wall = centroid within one local edge of it), and the median core edge per quartile of
that local surface edge (the grading).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path


ROOT = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("VASCFEM_DATA", ROOT.parent / "shared" / "data"))
MODELS = ["ica_tube", "carotid_bifurcation", "cerebral_aneurysm", "abdominal_aorta", "cerebral_arteries"]
REMESH_FACTOR = {"cerebral_aneurysm": 0.7}
"""Target edge / mean input edge (default 1): at 1 the remeshed aneurysm's outlet cap crosses the wall."""


def prepared(model: dict):
    """Return the capped, outward, remeshed surface of a manifest model (target edge = REMESH_FACTOR
    × mean input edge)."""
    sys.path.insert(0, str(ROOT / "tests"))
    from volume_fixtures import pymeshlab_capped

    return pymeshlab_capped(DATA / model["surfaces"][0]["file"], model["scale_to_mm"],
                            REMESH_FACTOR.get(model["id"], 1.0))


def pipeline_prepared(model: dict):
    """Return the remeshed capped surface the pipeline hands to the volume stage."""
    from vascfem.pipeline import MeshOptions, add_centerlines, add_sizing, load_model, remesh_surface

    options = MeshOptions(scale=model["scale_to_mm"])
    mesh_model = load_model(DATA / model["surfaces"][0]["file"], scale=options.scale)
    for stage in (add_centerlines, add_sizing, remesh_surface):
        stage(mesh_model, options)
    return mesh_model.surface


def core_conformity(mesh, inner, volume_factor: float = 0.8) -> dict:
    """Return the median (p10, p90) of core tet mean edge / (volume_factor × local surface edge at
    the nearest inner-surface point), overall, near the wall and inside, and the median core edge
    and ratio per quartile of that local edge."""
    import numpy as np
    from scipy.spatial import cKDTree

    from vascfem.model import CORE_ID
    from vascfem.geometry.topology import unique_edges

    tets = mesh.block("tetra")
    p = mesh.points[tets.data[tets.tags == CORE_ID]]
    edge = np.linalg.norm(p[:, [0, 0, 0, 1, 1, 2]] - p[:, [1, 2, 3, 2, 3, 3]], axis=2).mean(axis=1)
    used = np.unique(inner.triangles)
    edges, _ = unique_edges(inner.triangles)
    length = np.linalg.norm(inner.points[edges[:, 0]] - inner.points[edges[:, 1]], axis=1)
    count = np.bincount(edges.ravel(), minlength=len(inner.points))
    local = np.bincount(edges.ravel(), np.repeat(length, 2), len(inner.points)) / np.maximum(count, 1)
    dist, near = cKDTree(inner.points[used]).query(p.mean(axis=1))
    h = local[used[near]]
    ratio = edge / (volume_factor * h)
    out = {}
    for key, keep in (("core_edge_ratio", slice(None)), ("near_wall", dist < h), ("inside", dist >= h)):
        r = ratio[keep]
        out[key] = [round(float(np.median(r)), 2), round(float(np.percentile(r, 10)), 2),
                    round(float(np.percentile(r, 90)), 2)]
    quartile = np.digitize(h, np.quantile(h, [0.25, 0.5, 0.75]))
    out["local_edge_quartiles"] = [round(float(v), 3) for v in np.quantile(h, [0, 0.25, 0.5, 0.75, 1])]
    out["core_edge_by_quartile"] = [round(float(np.median(edge[quartile == q])), 3) for q in range(4)]
    out["ratio_by_quartile"] = [round(float(np.median(ratio[quartile == q])), 2) for q in range(4)]
    return out


def bench(model: dict, with_split: bool = True, prep: str = "pipeline") -> dict:
    """Return the timings and sizes of one model."""
    from vascfem.volume.build import build_volume, tetrahedralize

    surface = pipeline_prepared(model) if prep == "pipeline" else prepared(model)
    row = {"model": model["id"], "load": round(os.getloadavg()[0], 2), "surface_triangles": surface.n_triangles,
           "wall_triangles": int((surface.ids == 1).sum())}
    t = time.perf_counter()
    nodes, tets = tetrahedralize(surface, 0.8, check=False)
    row.update(tetgen_alone_s=round(time.perf_counter() - t, 2), tetgen_alone_tets=len(tets),
               tetgen_alone_points=len(nodes))
    for split in (False, True)[:1 + with_split]:
        t = time.perf_counter()
        mesh, report = build_volume(surface, boundary_layer=3, tetrahedralize_bl=split)
        key = "split" if split else "hybrid"
        row[f"{key}_s"] = round(time.perf_counter() - t, 2)
        row[f"{key}_cells"] = sum(len(b.data) for b in mesh.cells)
        row[f"{key}_points"] = len(mesh.points)
        if not split:
            row.update({k: report[k] for k in ("layer_seconds", "core_seconds", "n_tetra", "n_wedge",
                                               "bl_vertices_reduced", "bl_min_factor", "core_tet_min_dihedral_deg",
                                               "prism_min_scaled_jacobian", "volume_rel_error")})
            from vascfem.volume.boundary_layer import grow_boundary_layer

            row.update(core_conformity(mesh, grow_boundary_layer(surface, 3).inner))
    row["ratio_to_tetgen_alone"] = round(row["hybrid_s"] / row["tetgen_alone_s"], 2)
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("models", nargs="*", default=MODELS)
    parser.add_argument("--json", help="also write the rows here")
    parser.add_argument("--no-split", action="store_true", help="skip the run with the prisms split")
    parser.add_argument("--prep", choices=("pipeline", "pymeshlab"), default="pipeline")
    args = parser.parse_args()
    manifest = {m["id"]: m for m in json.loads((DATA / "manifest.json").read_text())["models"]}
    rows = []
    print(f"# {platform.node()} {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"load {os.getloadavg()[0]:.1f}, {time.strftime('%Y-%m-%d %H:%M')}", flush=True)
    for name in args.models:
        rows.append(bench(manifest[name], with_split=not args.no_split, prep=args.prep))
        print(json.dumps(rows[-1]), flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    sys.exit(main())
