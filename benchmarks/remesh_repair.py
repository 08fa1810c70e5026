"""The remesh stage where the target is too long for the geometry (issue 28, item 2): with and without the
feature-size shrink and the repair.

python benchmarks/remesh_repair.py [CASE ...] [--rel R ...] [--json OUT.json]

A case is a shared model (its file in the data folder, the pipeline's default options: the surface as
read, centerlines computed) or `example` (the built-in example vessel). Per case and R_el (default: the
example at 0.2 0.5 0.7 0.8 1.0, the shared models at the default 0.3): the pipeline up to the sizing
field, then `remesh` twice on the same T0 and field: "off" (`feature_size="off"`, `repair_rounds=0`:
the remesher as it was before the shrink and the repair, except that a result with a sliver f > 3 or a
crossing is refused, and then the refusal is printed) and "on" (the defaults). Figures: triangles,
share f ≤ 1.2, max f, valence-6 share, crossing pairs (`self_intersections`), the shrunk area share
and smallest factor, what the repair removed, seconds of `remesh` alone.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("VASCFEM_DATA", ROOT.parent / "shared" / "data"))
MODELS = ("abdominal_aorta", "carotid_bifurcation", "ica_tube", "cerebral_aneurysm", "cerebral_arteries")
EXAMPLE_RELS = (0.2, 0.5, 0.7, 0.8, 1.0)


def run(path, rel) -> dict:
    """Return the figures of both remeshes of the surface in `path` at R_el `rel` (None: the default)."""
    from vascfem.errors import MeshingError
    from vascfem.geometry.intersections import self_intersections
    from vascfem.pipeline import run_pipeline
    from vascfem.remesh.driver import remesh

    model = run_pipeline(path, until="sizing", **({} if rel is None else {"rel": rel}))
    rows = {}
    for mode, params in (("off", dict(feature_size="off", repair_rounds=0)), ("on", {})):
        start = time.perf_counter()
        try:
            surface, s = remesh(model.capped, model.sizing, **params)
        except MeshingError as err:
            rows[mode] = {"refused": str(err)}
            continue
        rows[mode] = dict(triangles=s.triangles, f_le_1_2=s.share_f_le_1_2, max_f=s.max_f, valence_6=s.share_valence_6,
                          crossings=len(self_intersections(surface)), shrunk_share=s.target_shrunk_area_share,
                          min_factor=s.target_shrunk_min_factor, degenerate_repaired=s.degenerate_repaired,
                          crossings_repaired=s.crossings_repaired, rounds=s.repair_rounds,
                          seconds=time.perf_counter() - start)
    return rows


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("cases", nargs="*", default=["example", *MODELS])
    parser.add_argument("--rel", type=float, nargs="*")
    parser.add_argument("--json")
    args = parser.parse_args(argv)
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for case in args.cases:
            if case == "example":
                from vascfem.app.example import build_example_vessel
                from vascfem.surface.io import write_surface

                path = Path(tmp) / "example_vessel.stl"
                write_surface(path, build_example_vessel())
                rels = args.rel or EXAMPLE_RELS
            else:
                path, rels = DATA / f"{case}.stl", args.rel or (None,)
            for rel in rels:
                rows = run(path, rel)
                results.append({"case": case, "rel": rel, **rows})
                for mode, r in rows.items():
                    text = r.get("refused") or (
                        f"{r['triangles']} tri, f<=1.2 {100 * r['f_le_1_2']:.2f}%, max f {r['max_f']:.2f}, v6 "
                        f"{100 * r['valence_6']:.1f}%, crossings {r['crossings']}, shrunk {100 * r['shrunk_share']:.1f}% "
                        f"to {r['min_factor']:.2f}, repaired {r['degenerate_repaired']}+{r['crossings_repaired']} "
                        f"in {r['rounds']} rounds, {r['seconds']:.2f} s")
                    print(f"{case} R_el {rel or 'default'} {mode}: {text}", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
