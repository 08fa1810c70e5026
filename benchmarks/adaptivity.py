"""Issue 29, item 4: uniform against solution-adaptive meshes, with and without the prism layer, on steady
Stokes flow in the carotid (examples/dolfinx_adapt.py on DOLFINx 0.11 for every solve).

    nice -n 10 python benchmarks/adaptivity.py [--dolfinx-python .ci/venv312/bin/python] [--work /tmp/adaptivity]
        [--rels 0.85 0.6 0.424] [--reference-rel 0.3] [--cells 5000 10000 20000] [--plot benchmarks/adaptivity.png]

Strategies (each solve: P2-P1 Taylor–Hood Stokes, Q from inlet Re 300, μ = 3.5 mPa·s; the iterative
block solver above --direct-below dofs):
- uniform, layer: `vascfem mesh --rel R --boundary-layer 1` for R in --rels;
- uniform, no layer: the same with --boundary-layer 0;
- adaptive, layer / no layer: the uniform mesh at the first R, then `vascfem adapt --cells N` (the previous
  cycle's velocity, --rel the first R) for N in --cells, a chain of cycles;
- each --variant TAG=OPTIONS: the adaptive chain with the layer and those `vascfem adapt` options.
Reference: the uniform layered mesh at --reference-rel. Richardson extrapolation / GCI (Roache, Fs = 1.25)
of the pressure drop and the mean WSS over the three finest layered uniform meshes (--rels[-2:] and the
reference, refinement ratio from the R_el ratio, checked against the cell ratio^(1/3)), with the observed
order p = ln((f3 − f2)/(f2 − f1)) / ln r.

Errors: |Δp − Δp_ref| / Δp_ref, and the WSS error ‖τ − τ_ref‖_L2(wall) / (|wall|^½ · τ̄_parent): τ the wall
shear stress vector at the reference mesh's wall vertices (each mesh's τ, a lumped L2 projection onto its
P1 wall vertices, interpolated linearly at the closest point of its wall triangles), the lumped area
weights of the reference, τ̄_parent the reference's mean |τ| over the parent artery (the common carotid:
wall vertices between 0.5 and 2.5 inlet radii in from the inlet plane).

Shear-layer tags: on the uniform meshes of each R_el in --rels with and without the layer, the Hessian H of the speed
(vascfem's recovery on the cell patches, `vascfem.sizing.recovery.recover_hessian`) at the P2 nodes gives each tetrahedron (the
split mesh DOLFINx solved on) the edge-based interpolation error e_K = max over its 6 edges |eᵀ H_K e|
(H_K the mean of its corners': the error in the direction of each edge, so a thin prism's short normal
edge counts as short); a cell is tagged for refinement where e_K exceeds the mean e_K of the no-layer
mesh (one threshold for both). Counted: tagged cells, and those with the centroid within --shear-layer mm
of the wall (the layer's thickness there is about 0.25 × the local edge).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
SURFACE = Path(os.environ.get("VASCFEM_DATA", "/work/shared/data")) / "carotid_bifurcation.stl"


def parse_args():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--dolfinx-python", default=None, help="Python with DOLFINx ≥ 0.10 (default: tests/dolfinx_env)")
    p.add_argument("--work", default="/tmp/adaptivity")
    p.add_argument("--surface", default=str(SURFACE))
    p.add_argument("--rels", type=float, nargs="+", default=[0.85, 0.6, 0.424])
    p.add_argument("--reference-rel", type=float, default=0.3)
    p.add_argument("--cells", type=int, nargs="+", default=[5000, 10000, 20000])
    p.add_argument("--shear-layer", type=float, default=0.3, help="mm from the wall")
    p.add_argument("--layers", type=int, nargs="+", default=[1, 0], help="prism sublayers of the strategies (1: with "
                   "the layer, 0: without)")
    p.add_argument("--lock", default=None, help="run the reference's solve under `flock LOCK` (a big solve)")
    p.add_argument("--variant", action="append", default=[], metavar="TAG=OPTIONS",
                   help="one more adaptive chain with the layer, these `vascfem adapt` options (e.g. "
                   "'components=--hessian components'): strategy adaptive_bl1_TAG")
    p.add_argument("--plot", default=None)
    p.add_argument("--only-analyse", action="store_true", help="reuse the solves in --work")
    return p.parse_args()


def run_example(args, tag: str, extra: list, lock: str | None = None) -> list[dict]:
    """Run examples/dolfinx_adapt.py (cached in WORK/TAG/lines.json) and return its JSON lines."""
    work = Path(args.work) / tag
    cache = work / "lines.json"
    if cache.is_file():
        return json.loads(cache.read_text())
    if args.only_analyse:
        return []
    work.mkdir(parents=True, exist_ok=True)
    cmd = [*(["flock", lock] if lock else []), args.python, str(ROOT / "examples" / "dolfinx_adapt.py"), args.surface,
           "--scale", "1000", "--json",
           "--wall-data", "--workdir", str(work), "--vascfem", str(Path(sys.executable).with_name("vascfem")),
           *map(str, extra)]
    t0 = time.perf_counter()
    out = subprocess.run(cmd, capture_output=True, text=True)
    if out.returncode:
        print(f"{tag}: failed\n{out.stderr[-2000:]}", file=sys.stderr)
        return []
    lines = [json.loads(s) for s in out.stdout.splitlines() if s.startswith("{")]
    for line in lines:
        line["tag"] = tag
    cache.write_text(json.dumps(lines))
    print(f"{tag}: {time.perf_counter() - t0:.0f} s, " + ", ".join(
        f"{l['cells']} cells Δp {l['pressure_drop']:.4g}" for l in lines), flush=True)
    return lines


class Wall:
    """A mesh's wall: P1 vertices, triangles, τ there and lumped weights (WORK/TAG/cycleK_wall.npz)."""

    def __init__(self, path: Path):
        d = np.load(path)
        self.points, self.triangles, self.tau, self.weight = d["points"], d["triangles"], d["tau"], d["weight"]

    def at(self, x: np.ndarray) -> np.ndarray:
        """τ interpolated linearly at the closest points of the wall triangles to x."""
        from vascfem.geometry.locator import Locator
        from vascfem.model import Surface

        hit = Locator(Surface(self.points, self.triangles)).closest(x)
        tri = self.triangles[hit.triangle]
        a, b, c = (self.points[tri[:, i]] for i in range(3))
        v0, v1, v2 = b - a, c - a, hit.points - a
        d00, d01, d11 = (v0 * v0).sum(1), (v0 * v1).sum(1), (v1 * v1).sum(1)
        d20, d21 = (v2 * v0).sum(1), (v2 * v1).sum(1)
        den = d00 * d11 - d01 * d01
        w1 = (d11 * d20 - d01 * d21) / den
        w2 = (d00 * d21 - d01 * d20) / den
        w = np.clip(np.stack([1 - w1 - w2, w1, w2], 1), 0, 1)
        w /= w.sum(1, keepdims=True)
        return np.einsum("nk,nkj->nj", w, self.tau[tri])


def parent_mask(wall: Wall, meta: dict) -> np.ndarray:
    inlet = next(b for b in meta["boundaries"] if b["role"] == "inlet")
    depth = -(wall.points - np.array(inlet["centroid"])) @ np.array(inlet["normal"])
    return (depth > 0.5 * inlet["radius"]) & (depth < 2.5 * inlet["radius"])


def interior_mask(points: np.ndarray, meta: dict, radii: float = 1.0) -> np.ndarray:
    """Wall points farther than `radii` × each opening's radius in from its plane (the inlet's rim, where the
    clipped parabola meets the no-slip wall, has a singular τ that no mesh resolves: left out)."""
    keep = np.ones(len(points), bool)
    for b in meta["boundaries"]:
        if b["role"] in ("inlet", "outlet"):
            depth = -(points - np.array(b["centroid"])) @ np.array(b["normal"])
            keep &= depth > radii * b["radius"]
    return keep


def wall_norms(wall: "Wall", mask: np.ndarray) -> tuple[float, float]:
    """Mean |τ| and (Σ w |τ|²)^½ over the masked wall vertices (lumped weights)."""
    mag = np.linalg.norm(wall.tau[mask], axis=1)
    w = wall.weight[mask]
    return float((w * mag).sum() / w.sum()), float(math.sqrt((w * mag**2).sum()))


def patch_means(wall: "Wall", centres: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Area-weighted mean τ of the wall vertices nearest each centre (PATCHES patches), and the patch areas."""
    from scipy.spatial import cKDTree

    owner = cKDTree(centres).query(wall.points)[1]
    area = np.bincount(owner, wall.weight, len(centres))
    tau = np.stack([np.bincount(owner, wall.weight * wall.tau[:, j], len(centres)) for j in range(3)], 1)
    return tau / np.maximum(area, 1e-300)[:, None], area


PATCHES = 200
"""Wall patches of the patch-averaged WSS error (k-means of the reference's wall vertices, seed 0)."""


def richardson(f: list[float], r: float) -> dict:
    """Observed order, extrapolated value and GCI (fine and medium) of f = [coarse, medium, fine]."""
    e21, e32 = f[1] - f[0], f[2] - f[1]
    if e21 == 0 or e32 / e21 <= 0:
        return {"values": f, "r": r, "order": None, "note": "oscillatory or no convergence"}
    p = math.log(abs(e21 / e32)) / math.log(r)
    extrapolated = f[2] + e32 / (r**p - 1)
    gci_fine = 1.25 * abs(e32 / f[2]) / (r**p - 1)
    gci_medium = 1.25 * abs(e21 / f[1]) / (r**p - 1)
    return {"values": f, "r": r, "order": p, "extrapolated": extrapolated, "gci_fine": gci_fine,
            "gci_medium": gci_medium, "asymptotic": gci_medium / (r**p * gci_fine)}


def shear_layer_tags(args, layered: Path, plain: Path, rel: float) -> dict:
    """Tagged cells and those within --shear-layer of the wall, on the layered and the plain mesh."""
    from vascfem.geometry.locator import Locator
    from vascfem.model import WALL_ID, Surface
    from vascfem.pipeline import run_pipeline
    from vascfem import MeshOptions
    from vascfem.sizing.recovery import recover_hessian
    from vascfem.sizing.point_data import read_point_field

    base = run_pipeline(args.surface, MeshOptions(scale=1000.0, rel=rel), until="cap")
    capped = base.capped
    wall = Locator(Surface(capped.points, capped.triangles[capped.ids == WALL_ID]))
    out, errors = {}, {}
    for name, path in (("layer", layered), ("no_layer", plain)):
        d = read_point_field(path, "velocity")
        speed = np.linalg.norm(np.asarray(d.values).reshape(len(d.points), -1), axis=1)
        hess = recover_hessian(d.points, speed, d.cells)
        tets = d.tets[:, :4]
        hk = hess[tets].mean(axis=1)
        x = d.points[tets]
        edges = np.stack([x[:, j] - x[:, i] for i, j in ((0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3))], 1)
        e = np.abs(np.einsum("nei,nij,nej->ne", edges, hk, edges)).max(axis=1)
        dist = wall.closest(x.mean(axis=1)).distance
        vol = np.abs(np.einsum("ij,ij->i", np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0]), x[:, 3] - x[:, 0])) / 6
        errors[name] = (e, dist, vol)
    threshold = errors["no_layer"][0].mean()
    for name, (e, dist, vol) in errors.items():
        near = dist < args.shear_layer
        tagged = e > threshold
        out[name] = {"cells": int(len(e)), "cells_in_shear_layer": int(near.sum()), "tagged": int(tagged.sum()),
                     "tagged_in_shear_layer": int((tagged & near).sum()),
                     "share_of_tagged_in_shear_layer": float((tagged & near).sum() / max(tagged.sum(), 1)),
                     "volume_in_shear_layer": float(vol[near].sum()),
                     "tagged_volume_in_shear_layer": float(vol[tagged & near].sum()),
                     "max_error_in_shear_layer": float(e[near].max()), "mean_error_in_shear_layer": float(e[near].mean())}
    out["threshold"] = float(threshold)
    out["shear_layer_mm"] = args.shear_layer
    return out


def main():
    args = parse_args()
    if args.dolfinx_python is None:
        from dolfinx_env import dolfinx_python

        args.dolfinx_python = dolfinx_python()
    args.python = args.dolfinx_python
    started = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    runs = {}
    for layer in args.layers:
        for rel in args.rels:
            runs[f"uniform_bl{layer}_rel{rel:g}"] = run_example(args, f"uniform_bl{layer}_rel{rel:g}", [
                "--cycles", 0, "--rel", rel, "--boundary-layer", layer])
    runs["reference"] = run_example(args, f"uniform_bl1_rel{args.reference_rel:g}", [
        "--cycles", 0, "--rel", args.reference_rel, "--boundary-layer", 1], lock=args.lock)
    for layer in args.layers:
        runs[f"adaptive_bl{layer}"] = run_example(args, f"adaptive_bl{layer}", [
            "--cycles", len(args.cells), "--cells", *args.cells, "--rel", args.rels[0], "--boundary-layer", layer])
    for variant in args.variant:
        tag, _, options = variant.partition("=")
        runs[f"adaptive_bl1_{tag}"] = run_example(args, f"adaptive_bl1_{tag}", [
            "--cycles", len(args.cells), "--cells", *args.cells, "--rel", args.rels[0], "--boundary-layer", 1,
            f"--adapt-option={options}"])
    ref_line = runs["reference"][0]
    ref_dir = Path(args.work) / ref_line["tag"]
    ref_wall = Wall(ref_dir / "cycle0_wall.npz")
    meta = json.loads((ref_dir / "cycle0.boundaries.json").read_text())
    parent = parent_mask(ref_wall, meta)
    mag = np.linalg.norm(ref_wall.tau, axis=1)
    parent_wss = float((ref_wall.weight[parent] * mag[parent]).sum() / ref_wall.weight[parent].sum())
    inner = interior_mask(ref_wall.points, meta)
    from scipy.cluster.vq import kmeans2

    centres = kmeans2(ref_wall.points, PATCHES, seed=0, minit="++")[0]
    ref_patch, patch_area = patch_means(ref_wall, centres)
    rows = []
    for strategy, lines in runs.items():
        for line in lines:
            wall = Wall(Path(args.work) / line["tag"] / f"cycle{line['cycle']}_wall.npz")
            diff = wall.at(ref_wall.points) - ref_wall.tau
            sq = ref_wall.weight * (diff**2).sum(1)
            wss_err = math.sqrt(sq.sum() / ref_wall.weight.sum()) / parent_wss
            wss_err_inner = math.sqrt(sq[inner].sum() / ref_wall.weight[inner].sum()) / parent_wss
            line["wss_mean_interior"], line["wss_l2_interior"] = wall_norms(wall, interior_mask(wall.points, meta))
            patch = patch_means(wall, centres)[0] - ref_patch
            wss_err_patch = math.sqrt((patch_area * (patch**2).sum(1)).sum() / patch_area.sum()) / parent_wss
            rows.append({"strategy": strategy if not strategy.startswith("uniform") else strategy.rsplit("_rel", 1)[0],
                         "rel": line["mesh"], "cycle": line["cycle"], "hybrid_cells": line["hybrid_cells"],
                         "cells": line["cells"], "dofs": line["dofs"], "pressure_drop": line["pressure_drop"],
                         "wss_mean": line["wss_mean"], "wss_l2": line["wss_l2"],
                         "dp_error": abs(line["pressure_drop"] / ref_line["pressure_drop"] - 1), "wss_error": wss_err,
                         "wss_error_interior": wss_err_inner, "wss_error_patches": wss_err_patch, "wss_mean_interior": line["wss_mean_interior"],
                         "wss_l2_interior": line["wss_l2_interior"],
                         "solver": line["solver"], "seconds": line["seconds"]})
    layered = [runs[f"uniform_bl1_rel{r:g}"][0] for r in args.rels[-2:]] + [ref_line]
    ratio = args.rels[-1] / args.reference_rel
    gci = {"rels": [*args.rels[-2:], args.reference_rel], "r_from_rel": [args.rels[-2] / args.rels[-1], ratio],
           "r_from_cells": [(layered[1]["cells"] / layered[0]["cells"]) ** (1 / 3),
                            (layered[2]["cells"] / layered[1]["cells"]) ** (1 / 3)],
           "pressure_drop": richardson([l["pressure_drop"] for l in layered], ratio),
           "wss_mean": richardson([l["wss_mean"] for l in layered], ratio),
           "wss_l2": richardson([l["wss_l2"] for l in layered], ratio),
           "wss_mean_interior": richardson([l["wss_mean_interior"] for l in layered], ratio),
           "wss_l2_interior": richardson([l["wss_l2_interior"] for l in layered], ratio)}
    tags = {}
    for rel in args.rels:
        pair = [Path(args.work) / f"uniform_bl{layer}_rel{rel:g}" / "cycle0_velocity.xdmf" for layer in (1, 0)]
        if all(p.is_file() for p in pair):
            tags[f"rel{rel:g}"] = shear_layer_tags(args, *pair, rel)
    result = {"started": started, "machine": f"{platform.node()} {os.cpu_count()} cores, {platform.processor()}",
              "reference": {"rel": args.reference_rel, "cells": ref_line["cells"], "dofs": ref_line["dofs"],
                            "pressure_drop": ref_line["pressure_drop"], "wss_mean": ref_line["wss_mean"],
                            "parent_wss": parent_wss}, "gci": gci, "rows": rows, "shear_layer_tags": tags}
    (Path(args.work) / "adaptivity.json").write_text(json.dumps(result, indent=1))
    print(json.dumps({k: v for k, v in result.items() if k != "rows"}, indent=1))
    print("| strategy | mesh | cycle | cells (hybrid) | DOLFINx tets | dofs | Δp (Pa) | Δp error | WSS error | WSS error, interior | WSS error, patches | mean WSS (Pa) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        hy = sum(r["hybrid_cells"].values()) if r["hybrid_cells"] else ""
        print(f"| {r['strategy']} | {Path(r['rel']).parent.name}/{Path(r['rel']).name} | {r['cycle']} | {hy} | "
              f"{r['cells']} | {r['dofs']} | {r['pressure_drop']:.2f} | {r['dp_error']:.2e} | {r['wss_error']:.3f} | "
              f"{r['wss_error_interior']:.3f} | {r['wss_error_patches']:.4f} | "
              f"{r['wss_mean']:.4f} |")
    if args.plot:
        plot(rows, args.plot)


def plot(rows, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    for r in rows:
        r["hybrid"] = sum(r["hybrid_cells"].values()) if r["hybrid_cells"] else r["cells"]
    fig, axes = plt.subplots(4, 2, figsize=(10, 14))
    for strategy in dict.fromkeys(r["strategy"] for r in rows):
        if strategy == "reference":
            continue
        rs = [r for r in rows if r["strategy"] == strategy]
        for j, key in enumerate(("hybrid", "dofs")):
            for i, err in enumerate(("dp_error", "wss_error", "wss_error_interior", "wss_error_patches")):
                axes[i, j].loglog([r[key] for r in rs], [max(r[err], 1e-6) for r in rs], "o-", label=strategy)
                axes[i, j].set_xlabel("cells (tet10 + wedge18)" if key == "hybrid" else "degrees of freedom")
                axes[i, j].set_ylabel({"dp_error": "pressure-drop error", "wss_error": "WSS L2 error / parent mean",
                                       "wss_error_interior": "WSS error, 1 R from the openings",
                                       "wss_error_patches": f"WSS error, {PATCHES} patch means"}[err])
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    main()
