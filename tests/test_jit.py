"""The kernels' compilation: one specialisation per argument types, the record the warm-up compiles
from, and the warm-up child filling the cache that another process then loads."""

import inspect
import json
import os
import subprocess
import sys

from vascfem import jit
from vascfem.kernel_signatures import SIGNATURES


def _python(code: str, cache_dir) -> str:
    """Return the stdout of `code` run by a fresh interpreter with numba's cache in cache_dir."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache_dir), "VASCFEM_WARMUP": "0"}
    return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True).stdout


def test_int32_and_int64_triangles_compile_each_intersection_kernel_once(tmp_path):
    # a loop counter starting at 0 used to give helpers a second, Literal[int](0), specialisation
    code = """
import json
import numpy as np
from vascfem import jit
from vascfem.geometry.intersections import self_intersections
from vascfem.model import Surface
p = np.array([[0, 0, 0], [2, 0, 0], [0, 2, 0], [0.5, 0.5, -1], [0.5, 0.5, 1], [1.5, 1.5, 0]], dtype=float)
for dtype in (np.int32, np.int64):
    print(len(self_intersections(Surface(p, np.array([[0, 1, 2], [3, 4, 5]], dtype=dtype)))))
print(json.dumps({n: [str(a) for a in d.overloads] for n, d in jit.KERNELS.items() if ".intersections." in n}))
"""
    lines = _python(code, tmp_path).splitlines()
    assert lines[:2] == ["1", "1"]
    overloads = json.loads(lines[2])
    compiled = {name: sigs for name, sigs in overloads.items() if sigs}
    assert len(compiled) >= 7, compiled
    assert all(len(sigs) == 1 and "Literal" not in sigs[0] for sigs in compiled.values()), compiled


def test_the_record_names_existing_kernels_with_their_arity():
    assert SIGNATURES
    for name, expr, seconds in SIGNATURES:
        params = inspect.signature(jit._kernel(name).py_func).parameters.values()
        arity = sum(p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD, p.VAR_POSITIONAL) for p in params)
        assert len(jit._parse(expr)) == arity, f"{name}: rerun `python benchmarks/cold_start.py --record`"
        assert seconds >= 0


def test_split_keeps_modules_together_and_balances_the_seconds():
    jobs = [("a.k0", (), 4.0), ("b.k1", (), 1.0), ("a.k2", (), 1.0), ("c.k3", (), 2.0), ("b.k4", (), 1.5)]
    runs = jit.split(jobs, 2)
    assert [[n for n, _, _ in r] for r in runs] == [["a.k0", "a.k2"], ["b.k1", "c.k3", "b.k4"]]
    assert jit.split(jobs, 1) == [jobs]
    assert jit.split(jobs[:1], 2) == [jobs[:1]]


def test_a_warm_up_child_fills_the_cache_that_a_second_process_loads(tmp_path):
    name = "vascfem.remesh.kernels.turned_triangles"
    check = f"""
from vascfem import jit
print(sorted(n for n, _, _ in jit.cold_kernels()).count({name!r}))
"""
    assert _python(check, tmp_path).split() == ["1"]
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}
    done = subprocess.run([sys.executable, "-m", "vascfem.jit", "warm", name], env=env, capture_output=True,
                          text=True, check=True)
    assert done.stdout.split() == [name]
    assert _python(check, tmp_path).split() == ["0"]
    load = f"""
from vascfem import jit
from vascfem.kernel_signatures import SIGNATURES
d = jit._kernel({name!r})
d.compile(jit._parse(dict((n, e) for n, e, _ in SIGNATURES)[{name!r}]))
print(sum(d.stats.cache_hits.values()), sum(d.stats.cache_misses.values()))
"""
    assert _python(load, tmp_path).split() == ["1", "0"]


def test_no_warm_up_when_switched_off(monkeypatch):
    monkeypatch.setenv("VASCFEM_WARMUP", "0")
    assert jit.warm_up() == 0
