"""Which Python runs DOLFINx for the tests: the current DOLFINx where there is one, else Debian's 0.5.

DOLFINx does not install into our venv (the 0.11 wheel needs Python ≥ 3.12; Debian's 0.5 lives in the
system Python), so the tests run `dolfinx_read.py` and the example in a separate interpreter, tried in
this order:
1. $VASCFEM_DOLFINX_PYTHON (any interpreter that imports dolfinx);
2. .ci/venv312/bin/python: the venv .ci/run makes with `pip install dolfinx-solver-real` (DOLFINx 0.11)
   when it finds a Python 3.12;
3. /usr/bin/python3 with Debian's python3-dolfinx (0.5).
Tests call `dolfinx_python()` and skip when it is None.
"""

from __future__ import annotations

import functools
import os
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CANDIDATES = (os.environ.get("VASCFEM_DOLFINX_PYTHON"), str(ROOT / ".ci" / "venv312" / "bin" / "python"),
              "/usr/bin/python3")
SKIP_REASON = ("no Python that imports dolfinx: set VASCFEM_DOLFINX_PYTHON, or make .ci/venv312 "
               "(python3.12 -m venv .ci/venv312 && .ci/venv312/bin/pip install dolfinx-solver-real, as .ci/run does), "
               "or apt-get install python3-dolfinx")


@functools.cache
def _version(python: str) -> tuple[int, ...] | None:
    """Return the DOLFINx version `python` imports (mpi4py.MPI first, as the 0.11 wheel needs), or None."""
    if not python or not Path(python).is_file():
        return None
    out = subprocess.run([python, "-c", "import mpi4py.MPI, dolfinx; print(dolfinx.__version__)"],
                         capture_output=True, text=True, timeout=120)
    if out.returncode:
        return None
    return tuple(int(x) for x in out.stdout.strip().split(".")[:2])


def dolfinx_python() -> str | None:
    """Return the first interpreter of CANDIDATES that imports DOLFINx, or None."""
    return next((p for p in CANDIDATES if _version(p) is not None), None)


def dolfinx_version() -> tuple[int, ...] | None:
    """Return (major, minor) of the DOLFINx `dolfinx_python()` runs, or None."""
    python = dolfinx_python()
    return _version(python) if python else None


@functools.cache
def dolfinx_imports(module: str) -> bool:
    """Return whether the DOLFINx Python imports `module` (e.g. gmsh, for dolfinx.io.gmsh)."""
    python = dolfinx_python()
    return python is not None and not subprocess.run([python, "-c", f"import {module}"], capture_output=True,
                                                     timeout=120).returncode
