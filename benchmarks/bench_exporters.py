"""Time every writer and reader of `exporters` on a quadratic tube (tet10 core + wedge18 layers).

python benchmarks/bench_exporters.py [EDGE]   (default edge 0.15 on a tube R = 1, L = 4, 3 layers)
Prints one markdown table row per format: write seconds, read seconds, file size (with the .h5).
"""

import sys
import tempfile
import time
from pathlib import Path

import exporters
from verification.tube_mesh import quadratic_tube

CASES = [("out.msh", {}), ("bin.msh", {"binary": True}), ("out.vtu", {}), ("out.h5", {}),
         ("fenics.xdmf", {"split_prisms": True}), ("hybrid.xdmf", {"profile": "hybrid"})]


def main(edge: float) -> None:
    t0 = time.perf_counter()
    mesh = quadratic_tube(1.0, 4.0, edge, n_layers=3)
    counts = {b.type: len(b.data) for b in mesh.cells}
    print(f"tube: {counts}, {len(mesh.points)} nodes, built in {time.perf_counter() - t0:.1f} s\n")
    print("| file | options | write (s) | read (s) | size (MB) |\n|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as folder:
        for name, options in CASES:
            path = Path(folder) / name
            t0 = time.perf_counter()
            exporters.write(path, mesh, **options)
            written = time.perf_counter() - t0
            t0 = time.perf_counter()
            exporters.read(path)
            read = time.perf_counter() - t0
            size = sum(p.stat().st_size for p in (path, path.with_suffix(".h5")) if p.is_file()) if name.endswith(".xdmf") \
                else path.stat().st_size
            print(f"| {name} | {options or ''} | {written:.2f} | {read:.2f} | {size / 1e6:.1f} |")


if __name__ == "__main__":
    main(float(sys.argv[1]) if len(sys.argv) > 1 else 0.15)
