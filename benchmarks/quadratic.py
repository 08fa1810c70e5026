"""Benchmark of the quadratic upgrade with certification, beside VMTK's vmtklineartoquadratic.

For each shared model: the remeshed, capped surface of the volume benchmark (`benchmarks/volume.py`:
pymeshlab isotropic remeshing at T0's mean edge length, a stand-in for vascfem.remesh.driver), the linear
volume (tet-only as in the VMTK runs, and with the default 3-sublayer prism layer), then
`upgrade_to_quadratic(volume, capped T0)` (T0 read, checked and capped by `load_model`). Reported: cells, time of the whole
upgrade and of the first certification pass, relaxed wall edges, and Gmsh's own count of cells with
minDetJac <= 0 (loaded through its API). VMTK's figures were measured for the issue (tet-only
meshes from TetGen on VMTK's remeshed surfaces, projection onto T0).

Run: /tmp/venv/bin/python benchmarks/quadratic.py [model ...]   (one BLAS thread: the many small
matrix products of the certification are slower threaded on a shared 2-core machine)
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import json  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import gmsh  # noqa: E402
import numpy as np  # noqa: E402

from vascfem.errors import MeshingError  # noqa: E402
from vascfem.pipeline import load_model  # noqa: E402
from vascfem.highorder.quadratic import upgrade_to_quadratic  # noqa: E402
from vascfem.volume.build import build_volume  # noqa: E402
from vascfem.geometry.topology import signed_volume  # noqa: E402
from vascfem.highorder.jacobian import element_volumes, jacobian_bounds  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from volume import prepared  # noqa: E402

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
VMTK = {"carotid_bifurcation": (20_000, 10.3, 73), "cerebral_aneurysm": (41_000, 26.8, 197),
        "cerebral_arteries": (106_000, 54.8, 341)}
"""model -> (tets, seconds, cells with negative det J by Gmsh's bound) of vmtklineartoquadratic."""

GMSH_TYPE = {"tetra10": 11, "wedge18": 13}


def gmsh_invalid(mesh) -> int:
    """Return the number of cells whose Gmsh minDetJac is <= 0."""
    gmsh.initialize(["-noenv"])
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        tag = gmsh.model.addDiscreteEntity(3)
        gmsh.model.mesh.addNodes(3, tag, np.arange(1, len(mesh.points) + 1), mesh.points.ravel())
        bad, first = 0, 1
        for b in mesh.cells:
            tags = np.arange(first, first + len(b.data))
            gmsh.model.mesh.addElementsByType(tag, GMSH_TYPE[b.type], tags, b.data.ravel() + 1)
            bad += int((np.array(gmsh.model.mesh.getElementQualities(tags, "minDetJac")) <= 0).sum())
            first += len(b.data)
        return bad
    finally:
        gmsh.finalize()


def mesh_volume(mesh) -> float:
    """Return Σ ∫ det J over the cells (exact for the element degree)."""
    return float(sum(element_volumes(mesh.points, b.data, b.type).sum() for b in mesh.cells))


def run(name: str, manifest: dict) -> list[dict]:
    """Return one result row per volume variant (tet-only, 3 sublayers) of the model."""
    entry = manifest[name]
    model = load_model(DATA / entry["surfaces"][0]["file"], scale=float(entry["scale_to_mm"]))
    surface = prepared(entry)
    enclosed = signed_volume(model.capped.points, model.capped.triangles)
    rows = []
    for layers in (0, 3):
        try:
            volume, _ = build_volume(surface, boundary_layer=layers)
        except MeshingError as err:
            print(json.dumps({"model": name, "layers": layers, "error": str(err)}), flush=True)
            continue
        upgrade_to_quadratic(volume, model.capped)
        t0, c0 = time.perf_counter(), time.process_time()
        mesh, report = upgrade_to_quadratic(volume, model.capped)
        seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
        c0 = time.process_time()
        for b in mesh.cells:
            jacobian_bounds(mesh.points, b.data, b.type)
        certification_cpu = time.process_time() - c0
        counts = {b.type: len(b.data) for b in mesh.cells}
        rows.append({"model": name, "layers": layers, "tetra10": counts.get("tetra10", 0),
                     "wedge18": counts.get("wedge18", 0), "seconds": seconds, "cpu_seconds": cpu,
                     "certification_cpu_seconds": certification_cpu,
                     "certification_seconds": report["certification_seconds"],
                     "projection_seconds": report["projection_seconds"],
                     "wall_edges": report["wall_edges"], "relaxed": report["relaxed_wall_edges"],
                     "gmsh_invalid": gmsh_invalid(mesh), "volume_T0": enclosed,
                     "volume_linear": mesh_volume(volume), "volume_quadratic": mesh_volume(mesh)})
        print(json.dumps(rows[-1]), flush=True)
    return rows


def table(rows: list[dict]) -> str:
    """Return the results as a markdown table with VMTK's figures beside them."""
    lines = ["| model | layers | tet10 / wedge18 | upgrade CPU s (wall s) | certification CPU s | projection s "
             "| relaxed wall edges | invalid (Gmsh) | volume error vs capped T0: linear / quadratic "
             "| VMTK: tets, s, invalid (Gmsh) |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        vmtk = "{:,}, {}, {}".format(*VMTK[r["model"]]) if r["model"] in VMTK else "-"
        err = [(r[k] - r["volume_T0"]) / r["volume_T0"] for k in ("volume_linear", "volume_quadratic")]
        lines.append(f"| {r['model']} | {r['layers']} | {r['tetra10']:,} / {r['wedge18']:,} | {r['cpu_seconds']:.2f} "
                     f"({r['seconds']:.2f}) | {r['certification_cpu_seconds']:.2f} | {r['projection_seconds']:.2f} "
                     f"| {r['relaxed']} of {r['wall_edges']:,} | {r['gmsh_invalid']} | {err[0]:+.2e} / {err[1]:+.2e} "
                     f"| {vmtk} |")
    return "\n".join(lines)


def main(names: list[str]) -> None:
    manifest = {m["id"]: m for m in json.loads((DATA / "manifest.json").read_text())["models"]}
    rows = [row for name in names or list(VMTK) for row in run(name, manifest)]
    print(f"\n{platform.processor() or platform.machine()}, {os.cpu_count()} cores, load average "
          f"{os.getloadavg()[0]:.1f}, {time.strftime('%Y-%m-%d')}\n")
    print(table(rows))


if __name__ == "__main__":
    main(sys.argv[1:])
