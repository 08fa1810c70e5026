"""The core mesher's floor: Gmsh HXT alone on the very input the pipeline gives it, with variants.

    python benchmarks/hxt_floor.py capture [--model cerebral_arteries] [--rel 0.1] --out DIR
    python benchmarks/hxt_floor.py run DIR/hxt_in.npz [VARIANT ...] [--json F]
    python benchmarks/hxt_floor.py quality [MODEL ...] [--variant JSON] [--json F]

`capture` runs the pipeline up to the volume stage and keeps the HXT child's input (the layered
inner surface, the size grid and the options: `vascfem.volume.hxt.run_hxt`) as DIR/hxt_in.npz.
`run` runs the child (`python -m vascfem.volume.hxt_child`) on it once per variant, a JSON object
of Gmsh options over the captured ones (default: `{}` and `{"General.NumThreads": 2}`): wall
seconds, the child's CPU seconds and peak resident memory, tets, tets per second, a hash of
(nodes, tets) (the same hash for two runs: a deterministic mesh), the least dihedral angle and the
tets under 10°. `quality` runs the whole pipeline per shared model with the variant's options
over `HXT_OPTIONS` and gives the core's least dihedral angle, the quadratic cells' least certified
scaled Jacobian and the cell counts: a lighter optimiser pass must keep min dihedral ≥ 10° and
scaled J ≥ 0.1 on every model. Timings are only meaningful with the load average next to them.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

DATA = Path(os.environ.get("VASCFEM_DATA", "/work/shared/data"))
MODELS = {"ica_tube": 1.0, "carotid_bifurcation": 1000.0, "cerebral_aneurysm": 1000.0, "abdominal_aorta": 1.0,
          "cerebral_arteries": 1.0}
"""The five shared models and their scale to mm (as benchmarks/fingerprint.py)."""


def capture(model: str, rel: float, out: Path) -> None:
    """Run `model` up to the volume stage at R_el `rel`, keeping the HXT child's input in out/hxt_in.npz."""
    import vascfem.volume.hxt as hxt
    from vascfem.pipeline import run_pipeline

    out.mkdir(parents=True, exist_ok=True)
    run_child = hxt.run_child

    def keep(module, mesher, arrays, *args, **kwargs):
        np.savez(out / "hxt_in.npz", **arrays)
        t = time.perf_counter()
        result = run_child(module, mesher, arrays, *args, **kwargs)
        print(f"# HXT in the pipeline: {time.perf_counter() - t:.1f} s wall, load {os.getloadavg()[0]:.1f}", flush=True)
        return result

    hxt.run_child = keep
    run_pipeline(DATA / f"{model}.stl", until="volume", rel=rel, scale=MODELS[model])


def run(path: Path, variant: dict) -> dict:
    """Return the figures of one HXT child run on the captured input with the variant's options."""
    from vascfem.volume.measures import tet_dihedral_angles

    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files}
    options = dict(zip(map(str, arrays["option_names"]), arrays["option_values"].tolist())) | variant
    arrays["option_names"], arrays["option_values"] = np.array(list(options)), np.array(list(options.values()), float)
    with tempfile.TemporaryDirectory(prefix="hxt-floor-") as folder:
        np.savez(Path(folder) / "in.npz", **arrays)
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t = time.perf_counter()
        with open(Path(folder) / "log", "wb") as log:
            subprocess.run([sys.executable, "-m", "vascfem.volume.hxt_child", folder], check=True, cwd=folder, stdout=log)
        wall = time.perf_counter() - t
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        nodes, tets = (np.load(Path(folder) / "out" / f"{name}.npy") for name in ("nodes", "tets"))  # child.hand_back
    digest = hashlib.sha256(nodes.tobytes() + np.ascontiguousarray(tets, dtype=np.int64).tobytes()).hexdigest()[:12]
    dihedral = tet_dihedral_angles(nodes, tets).min(axis=1)
    return dict(variant=variant, wall=round(wall, 1),
                cpu=round(after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime, 1),
                child_peak_mb=round(after.ru_maxrss / 1024), tets=len(tets), points=len(nodes),
                tets_per_second=int(len(tets) / wall), hash=digest, min_dihedral=round(float(dihedral.min()), 2),
                below_10deg=int((dihedral < 10).sum()), load=round(os.getloadavg()[0], 1))


def quality(model: str, variant: dict) -> dict:
    """Return the core's least dihedral angle and the quadratic cells' least scaled Jacobian of the
    whole pipeline on `model` with the variant's options over HXT_OPTIONS."""
    import vascfem.volume.hxt as hxt
    from vascfem.pipeline import run_pipeline

    saved = dict(hxt.HXT_OPTIONS)
    hxt.HXT_OPTIONS.update(variant)
    try:
        t = time.perf_counter()
        mesh = run_pipeline(DATA / f"{model}.stl", scale=MODELS[model])
        wall = time.perf_counter() - t
    finally:
        hxt.HXT_OPTIONS.clear()
        hxt.HXT_OPTIONS.update(saved)
    stages = {s.name: s for s in mesh.log}
    volume, quadratic = stages["volume"].counts, stages["quadratic"].counts
    return dict(model=model, variant=variant, wall=round(wall, 1), load=round(os.getloadavg()[0], 1),
                volume_seconds=round(stages["volume"].seconds, 2),
                n_tetra=volume.get("n_tetra"), n_wedge=volume.get("n_wedge"),
                core_min_dihedral=volume.get("core_tet_min_dihedral_deg"),
                core_below_10deg=volume.get("core_tets_below_10deg"),
                min_scaled_jacobian=min(quadratic.get("min_scaled_jacobian_tetra10", np.inf),
                                        quadratic.get("min_scaled_jacobian_wedge18", np.inf)))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("command", choices=("capture", "run", "quality"))
    parser.add_argument("args", nargs="*", help="run: the hxt_in.npz then variants (JSON); quality: models")
    parser.add_argument("--model", default="cerebral_arteries")
    parser.add_argument("--rel", type=float, default=0.1)
    parser.add_argument("--out", type=Path, help="capture: the folder for hxt_in.npz")
    parser.add_argument("--variant", default="{}", help="quality: Gmsh options over HXT_OPTIONS (JSON)")
    parser.add_argument("--json", help="also write the rows here (JSON lines)")
    args = parser.parse_args(argv)
    print(f"# {os.uname().nodename}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}, "
          f"{time.strftime('%Y-%m-%d %H:%M')}", flush=True)
    if args.command == "capture":
        if args.out is None:
            parser.error("capture needs --out DIR")
        capture(args.model, args.rel, args.out)
        return 0
    if args.command == "run":
        if not args.args:
            parser.error("run needs the captured hxt_in.npz")
        variants = [json.loads(v) for v in args.args[1:]] or [{}, {"General.NumThreads": 2}]
        rows = (run(Path(args.args[0]), v) for v in variants)
    else:
        rows = (quality(m, json.loads(args.variant)) for m in args.args or MODELS)
    with open(args.json, "a") if args.json else open(os.devnull, "w") as out:
        for row in rows:
            print(json.dumps(row), flush=True)
            out.write(json.dumps(row) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
