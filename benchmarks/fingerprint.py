"""Fingerprint the meshes of shared models (counts + SHA-256 of points and cells), to show that a
refactoring leaves the mesh unchanged: run it before and after, then `--compare BEFORE.json`.

    python benchmarks/fingerprint.py -o before.json                # default: aorta + carotid
    python benchmarks/fingerprint.py --compare before.json
    python benchmarks/fingerprint.py --compare before.json --set core_mesher=tetgen   # with options
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import tomllib
from pathlib import Path

import numpy as np

import vascfem

DATA = Path(os.environ.get("VASCFEM_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))
MODELS = {"abdominal_aorta": 1.0, "carotid_bifurcation": 1000.0, "cerebral_aneurysm": 1000.0}


def digest(*arrays) -> str:
    """Return the SHA-256 of the arrays' bytes (C order; integers as int64, so that a narrower index type
    for the same mesh gives the same digest)."""
    h = hashlib.sha256()
    for a in arrays:
        a = np.asarray(a)
        h.update(np.ascontiguousarray(a.astype(np.int64) if a.dtype.kind in "iub" else a).tobytes())
    return h.hexdigest()


def fingerprint(path: Path, scale: float = 1.0, **options) -> dict:
    """Return counts and checksums of the surface T and the volume mesh that mesh_vessel makes of
    `path` (with MeshOptions `options`)."""
    model = vascfem.mesh_vessel(path, scale=scale, **options)
    vol, surf = model.volume, model.surface
    return {
        "surface": {"points": surf.n_points, "triangles": surf.n_triangles,
                    "sha256": digest(surf.points, surf.triangles, surf.ids)},
        "volume": {"points": len(vol.points),
                   "cells": {b.type: len(b.data) for b in vol.cells},
                   "facets": {b.type: len(b.data) for b in vol.facets},
                   "sha256_points": digest(vol.points),
                   "sha256_cells": digest(*[a for b in vol.cells + vol.facets for a in (b.data, b.tags)])},
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("models", nargs="*", default=list(MODELS))
    p.add_argument("-o", "--output")
    p.add_argument("--compare")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="a MeshOptions value (TOML syntax: core_mesher='\"tetgen\"' or bare words), repeatable")
    args = p.parse_args(argv)
    options = {}
    for item in args.set:
        name, _, value = item.partition("=")
        try:
            options[name] = tomllib.loads(f"v = {value}")["v"]
        except tomllib.TOMLDecodeError:
            options[name] = value
    result = {m: fingerprint(DATA / f"{m}.stl", MODELS.get(m, 1.0), **options) for m in args.models}
    text = json.dumps(result, indent=1)
    if args.output:
        Path(args.output).write_text(text)
    print(text)
    if args.compare:
        before = json.loads(Path(args.compare).read_text())
        same = {m: before.get(m) == result[m] for m in result}
        print(json.dumps({"identical": same}))
        return 0 if all(same.values()) else 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
