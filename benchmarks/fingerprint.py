"""Fingerprint the meshes of shared models (counts + SHA-256 of points and cells), to show that a
refactoring leaves the mesh unchanged: run it before and after, then `--compare BEFORE.json`. A change
that is meant to alter the meshes is judged by the stages' quality figures kept beside (`QUALITY`):
`--compare` prints them before and after for each mesh that changed, and marks a figure that got worse.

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


QUALITY = {  # stage: (figure, +1 when larger is better, -1 when smaller is)
    "remesh": (("share_f_le_1_2", 1), ("max_f", -1), ("share_valence_6", 1), ("min_valence", 1), ("max_valence", -1)),
    "volume": (("core_tet_min_dihedral_deg", 1), ("core_tets_below_10deg", -1), ("prism_min_scaled_jacobian", 1),
               ("bl_area_share_full", 1), ("bl_area_share_none", -1), ("bl_min_factor", 1)),
    "quadratic": (("min_scaled_jacobian_tetra10", 1), ("min_scaled_jacobian_wedge18", 1),
                  ("below_scaled_jacobian_floor_tetra10", -1), ("below_scaled_jacobian_floor_wedge18", -1)),
}
"""The quality figures a fingerprint keeps (from the stages' records), and which way is better (`worse`)."""


def fingerprint(path: Path, scale: float = 1.0, **options) -> dict:
    """Return counts and checksums of the surface T and the volume mesh that mesh_vessel makes of
    `path` (with MeshOptions `options`), and the `QUALITY` figures of its stages."""
    model = vascfem.mesh_vessel(path, scale=scale, **options)
    vol, surf = model.volume, model.surface
    records = {r.name: r.counts for r in model.log}
    return {
        "quality": {f"{stage}.{name}": records.get(stage, {}).get(name) for stage, figures in QUALITY.items()
                    for name, _ in figures},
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
        meshes = ("surface", "volume")
        same = {m: all((before.get(m) or {}).get(k) == result[m][k] for k in meshes) for m in result}
        print(json.dumps({"identical": same}))
        for m in result:
            if not same[m] and m in before:
                print(f"{m}: " + "; ".join(worse(before[m].get("quality", {}), result[m]["quality"])))
        return 0 if all(same.values()) else 1
    return 0


def worse(before: dict, after: dict) -> list[str]:
    """Return one line per `QUALITY` figure: before -> after, and "WORSE" where it moved the wrong way (by more
    than rounding: 1e-9 relative)."""
    sense = {f"{stage}.{name}": way for stage, figures in QUALITY.items() for name, way in figures}
    lines = []
    for key, way in sense.items():
        a, b = before.get(key), after.get(key)
        mark = " WORSE" if a is not None and b is not None and (b - a) * way < -1e-9 * max(abs(a), 1) else ""
        lines.append(f"{key} {a} -> {b}{mark}")
    return lines


if __name__ == "__main__":
    sys.exit(main())
