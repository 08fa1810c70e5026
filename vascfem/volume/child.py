"""Run a core mesher in a child Python process, so that its crash (segfault) or hang on a bad surface
becomes a MeshingError and never takes the caller down (TetGen: `tetgen_child`, HXT: `hxt_child`).

The child is `python -m vascfem.volume.child MODULE FOLDER`, which runs MODULE as `python -m MODULE
FOLDER` would and then writes its own peak resident set to FOLDER/peak (`vascfem.base.memory`: the
kernel's account of a child's peak includes its parent's)."""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Callable

import numpy as np

from vascfem.base.memory import peak_mb, record_child_peak
from vascfem.errors import MeshingError


def run_child(module: str, mesher: str, arrays: dict, timeout: float, n_triangles: int,
              where: Callable[[str], str] = lambda log: "") -> dict[str, np.ndarray]:
    """Return the arrays of FOLDER/out.npz written by `python -m module FOLDER` from FOLDER/in.npz = `arrays`.

    FOLDER is a temporary folder, also the child's working folder (where a mesher may dump files);
    the child's stdout goes to FOLDER/log, read by `where(log)` for a ", near ..." hint. A crash, a
    hang past `timeout` s or an exception in the child raises MeshingError naming `mesher`.
    """
    with tempfile.TemporaryDirectory(prefix=f"vascfem-{mesher.lower()}-") as folder:
        result, log = Path(folder) / "out.npz", Path(folder) / "log"
        np.savez(Path(folder) / "in.npz", **arrays)
        command = [sys.executable, "-m", "vascfem.volume.child", module, folder]
        package_root = str(Path(__file__).resolve().parents[2])
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [package_root, os.environ.get("PYTHONPATH")]))}
        try:
            with open(log, "wb") as out:
                done = subprocess.run(command, stdout=out, stderr=subprocess.PIPE, timeout=timeout, env=env,
                                      cwd=folder)
        except subprocess.TimeoutExpired:
            raise MeshingError(f"{mesher} did not finish within {timeout:.0f} s on {n_triangles} triangles; "
                               "the surface may be degenerate (check it with `vascfem info`)") from None
        if done.returncode != 0 or not result.is_file():
            tail = done.stderr.decode(errors="replace").strip().splitlines()[-1:] or [f"exit code {done.returncode}"]
            raise MeshingError(f"{mesher} failed on {n_triangles} triangles ({tail[0]}){where(log.read_text(errors='replace'))}; "
                               "check the surface for self-intersections, duplicate points and slivers")
        peak = Path(folder) / "peak"
        record_child_peak(float(peak.read_text()) if peak.is_file() else None)
        with np.load(result) as out:
            return {name: out[name] for name in out.files}


def main(module: str, folder: str) -> None:
    """Run `module` as __main__ with argv [module, folder], then write this process's peak MB to folder/peak."""
    import runpy

    sys.argv = [module, folder]
    try:
        runpy.run_module(module, run_name="__main__", alter_sys=True)
    finally:
        mb = peak_mb()
        if mb is not None:
            (Path(folder) / "peak").write_text(f"{mb:.3f}")


if __name__ == "__main__":
    main(*sys.argv[1:3])
