"""vascfem's build backend: setuptools', plus numba's cache of the recorded kernels inside the wheel.

A wheel built here (`pip install .` builds one) carries, beside each module with kernels, numba's
cache files (`__pycache__/*.nbi` and `*.nbc`) for every kernel of vascfem/base/kernel_signatures.py
(vascfem.base.jit.compile_all), compiled on this machine while the wheel is built. Numba >= 0.68
keys a cache entry on the SHA-256 of the source file (not its mtime, which pip does not keep), on
the numba version, the Python bytecode and the CPU (name and features), so the installed package
loads each kernel as it is and the first run compiles nothing. Where a key does not fit (the
installed numba is another version, the wheel was built on another CPU) numba compiles the kernel
on first use and adds it to the cache, as without this step. Measured in benchmarks/README.md,
"Cold start"; the build costs the compilation once (about 20 CPU s) plus installing the kernels'
dependencies into pip's build environment.

Editable installs (`pip install -e .`) and `VASCFEM_BUILD_KERNELS=0` skip the step: the source
tree's `__pycache__` fills on first use and stays warm between edits of other files.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
import tomllib
from pathlib import Path

from setuptools import build_meta
from setuptools.build_meta import *  # the backend's other hooks are setuptools'
from setuptools.command.build_py import build_py

KERNEL_DEPENDENCIES = ("numba", "numpy", "scipy", "threadpoolctl", "gmsh")
"""The distributions the kernels' modules import (gmsh: surface.closed_ends through surface.capping):
the wheel's build environment needs them, their version bounds from pyproject.toml's dependencies;
tests/test_jit.py checks that every recorded kernel's module imports without the others."""


def _dependencies() -> list[str]:
    """Return pyproject.toml's dependency strings of the KERNEL_DEPENDENCIES."""
    declared = tomllib.loads(Path("pyproject.toml").read_text())["project"]["dependencies"]
    return [d for d in declared if d.split(">")[0].split("=")[0].split("[")[0].strip() in KERNEL_DEPENDENCIES]


def get_requires_for_build_wheel(config_settings=None):
    """Return setuptools' wheel requirements plus the kernels' dependencies."""
    return build_meta.get_requires_for_build_wheel(config_settings) + _dependencies()


CFUNC_MODULES = ("vascfem.volume.hxt_size",)
"""Modules whose numba cfuncs (not recorded kernels: C callbacks, compiled when the module is imported) the wheel's
cache also holds: importing them in the staged package compiles and caches them."""


def remove_cache_files(build_lib: Path) -> None:
    """Delete the numba cache files an earlier build left in `build_lib` (pip builds in the source
    tree's build/ folder; setuptools would copy them into this wheel)."""
    for stale in build_lib.rglob("__pycache__/*.nb[ic]"):
        stale.unlink()


def compile_kernels(build_lib: Path, record: str | None = None) -> str:
    """Compile the recorded kernels of the package staged in `build_lib` into its `__pycache__` folders
    (stale cache files of an earlier build removed first; `record`: a module other than the package's
    record, for tests); return one line saying what happened. A failure leaves a wheel without the
    cache, never a failed build."""
    remove_cache_files(build_lib)
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "VASCFEM_WARMUP")}
    env.update(VASCFEM_WARMUP="0", PYTHONPATH=os.pathsep.join(p for p in (str(build_lib), env.get("PYTHONPATH")) if p))
    start = time.perf_counter()
    try:
        done = subprocess.run([sys.executable, "-P", "-m", "vascfem.base.jit", "--all", *([record] if record else [])],
                              cwd=build_lib, env=env, capture_output=True, text=True, timeout=1800)
        if done.returncode == 0:
            imported = subprocess.run([sys.executable, "-P", "-c", "".join(f"import {m}\n" for m in CFUNC_MODULES)],
                                      cwd=build_lib, env=env, capture_output=True, text=True, timeout=600)
    except (OSError, subprocess.TimeoutExpired) as error:
        return f"vascfem: kernels not precompiled ({error}); the first run compiles them"
    if done.returncode != 0 or imported.returncode != 0:
        last = ((done if done.returncode else imported).stderr.strip().splitlines() or ["no message"])[-1]
        return f"vascfem: kernels not precompiled ({last}); the first run compiles them"
    files = len(list(build_lib.rglob("__pycache__/*.nb[ic]")))
    if not files:  # another vascfem was imported (an editable install without build isolation)
        return f"vascfem: kernels not precompiled (no numba cache file under {build_lib}); the first run compiles them"
    return f"vascfem: {done.stdout.strip()} kernels, {files} numba cache files, {time.perf_counter() - start:.1f} s"


class BuildPy(build_py):
    """setuptools' build_py, then (for a wheel) compile_kernels into the staged package."""

    def run(self):
        super().run()
        build_lib = Path(self.build_lib).resolve()
        if getattr(self, "editable_mode", False) or os.environ.get("VASCFEM_BUILD_KERNELS", "1") == "0":
            remove_cache_files(build_lib)
            return
        print(compile_kernels(build_lib), flush=True)
