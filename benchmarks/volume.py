"""Benchmark of the volume stage (prism layer + TetGen core) beside TetGen alone on the same surface.

    python benchmarks/volume.py [MODEL ...] [--prep pipeline|pymeshlab] [--no-split] [--json OUT.json]

Each shared model is prepared (not timed): `--prep pipeline` (default) runs the pipeline's stages
before the volume (check, caps, centerlines, sizing, vascfem.remesh with default options);
`--prep pymeshlab` remeshes the open surface isotropically with pymeshlab at its mean edge length
and caps it with vascfem.capping (the stand-in used before vascfem.remesh landed). Then, timed:
TetGen alone (`vascfem.volume.tetrahedralize`, same switches and size bound, child process
included) on that surface — the floor of this stage — and `build_volume` with 3 sublayers (layer,
checks, TetGen on the inner surface, mesh checks), with and without the prism split (--no-split).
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


def bench(model: dict, with_split: bool = True, prep: str = "pipeline") -> dict:
    """Return the timings and sizes of one model."""
    from vascfem.volume import build_volume, tetrahedralize

    surface = pipeline_prepared(model) if prep == "pipeline" else prepared(model)
    row = {"model": model["id"], "surface_triangles": surface.n_triangles,
           "wall_triangles": int((surface.ids == 1).sum())}
    t = time.perf_counter()
    nodes, tets = tetrahedralize(surface, 0.8, check=False)
    row.update(tetgen_alone_s=round(time.perf_counter() - t, 2), tetgen_alone_tets=len(tets),
               tetgen_alone_points=len(nodes))
    for split in (False, True)[:1 + with_split]:
        t = time.perf_counter()
        mesh, report = build_volume(surface, n_layers=3, tetrahedralize_bl=split)
        key = "split" if split else "hybrid"
        row[f"{key}_s"] = round(time.perf_counter() - t, 2)
        row[f"{key}_cells"] = sum(len(b.data) for b in mesh.cells)
        row[f"{key}_points"] = len(mesh.points)
        if not split:
            row.update({k: report[k] for k in ("layer_seconds", "tetgen_seconds", "n_tetra", "n_wedge",
                                               "bl_vertices_reduced", "bl_min_factor", "core_tet_min_dihedral_deg",
                                               "prism_min_scaled_jacobian", "volume_rel_error")})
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
