"""Time `build_report` (every suite, reference T0) on Gmsh tet10 meshes of the real vessels.

The volume mesh is Gmsh's own: the capped T0 (vascfem.pipeline.load_model) as one discrete
surface per id, a Delaunay volume, `setOrder(2)` (midside nodes straight: a discrete surface has
no parametrisation), written as .msh and read back with exporters.read. Usage:
    python benchmarks/bench_verify.py [DATA_DIR]
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

import gmsh
import numpy as np

from exporters import read
from vascfem.pipeline import load_model
from verification.report import build_report, write_html

CASES = [("carotid_bifurcation.stl", 1000.0), ("abdominal_aorta.stl", 1.0), ("ica_tube.stl", 1.0),
         ("cerebral_aneurysm.stl", 1000.0)]


def gmsh_tet10(capped, path: Path) -> float:
    """Write Gmsh's tet10 mesh of the closed surface `capped` (ids kept as physical groups)."""
    t0 = time.perf_counter()
    gmsh.initialize(["-noenv"], readConfigFiles=False)
    gmsh.option.setNumber("General.Verbosity", 1)
    gmsh.option.setNumber("General.NumThreads", 1)
    try:
        gmsh.model.add("vessel")
        ids = np.unique(capped.ids)
        for k in ids:
            gmsh.model.addDiscreteEntity(2, int(k))
        gmsh.model.mesh.addNodes(2, int(ids[0]), np.arange(1, capped.n_points + 1), capped.points.ravel())
        for k in ids:
            tri = capped.triangles[capped.ids == k] + 1
            gmsh.model.mesh.addElementsByType(int(k), 2, [], tri.ravel())
        gmsh.model.geo.addSurfaceLoop([int(k) for k in ids], 1)
        gmsh.model.geo.addVolume([1], 1)
        gmsh.model.geo.synchronize()
        gmsh.model.addPhysicalGroup(3, [1], 1, "core")
        for k in ids:
            gmsh.model.addPhysicalGroup(2, [int(k)], int(k))
        gmsh.model.mesh.generate(3)
        gmsh.model.mesh.setOrder(2)
        gmsh.write(str(path))
    finally:
        gmsh.finalize()
    return time.perf_counter() - t0


def main(data: Path) -> list[dict]:
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, scale in CASES:
            model = load_model(data / name, scale=scale)
            msh = Path(tmp) / (Path(name).stem + ".msh")
            try:
                mesh_seconds = gmsh_tet10(model.capped, msh)
            except Exception as err:  # Gmsh refuses some capped surfaces: record why, go on
                rows.append({"surface": name, "gmsh": f"failed: {err}"})
                print(json.dumps(rows[-1]), flush=True)
                continue
            mesh = read(msh)
            t0 = time.perf_counter()
            report = build_report(mesh, reference=model.capped, source=name)
            seconds = time.perf_counter() - t0
            t0 = time.perf_counter()
            write_html(Path(tmp) / "report.html", report)
            html_seconds = time.perf_counter() - t0
            m = report["metrics"]
            rows.append({"surface": name, "tetra10": report["mesh"]["cells"]["tetra10"],
                         "wall facets": m["wall_aspect_ratio"]["count"], "gmsh (s)": round(mesh_seconds, 1),
                         "report (s)": round(seconds, 2), "html (s)": round(html_seconds, 2),
                         "min det J bound": m["jacobian_min.tetra10"]["min"],
                         "min radius ratio": m["tet_radius_ratio"]["min"],
                         "max T0→wall / h": m["deviation_reference_to_wall_rel"]["max"],
                         "volume error": report["mesh"]["volume_error"], "passed": report["passed"]})
            print(json.dumps(rows[-1]), flush=True)
    return rows


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).resolve().parents[2] / "shared" / "data")
