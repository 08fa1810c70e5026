"""The kernels' compilation: one specialisation per argument types, the record the warm-up compiles
from, and the warm-up: when it starts a child, and that each kernel is then compiled by one process
and loaded from the cache by the other."""

import inspect
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from vascfem.base import jit, warmup
from vascfem.base.kernel_signatures import SIGNATURES


def _python(code: str, cache_dir) -> str:
    """Return the stdout of `code` run by a fresh interpreter with numba's cache in cache_dir."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache_dir), "VASCFEM_WARMUP": "0"}
    return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True).stdout


def test_int32_and_int64_triangles_compile_each_intersection_kernel_once(tmp_path):
    # a loop counter starting at 0 used to give helpers a second, Literal[int](0), specialisation
    code = """
import json
import numpy as np
from vascfem.base import jit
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


TINY = ("vascfem.remesh.relax.turned_triangles", "vascfem.geometry.projection.closest_on_segments")
"""Two small recorded kernels (about 1 CPU s together), from different modules."""


def _tiny_record(folder) -> None:
    """Write a record module `tiny_record` with the TINY kernels into `folder`."""
    recorded = {name: (expr, seconds) for name, expr, seconds in SIGNATURES}
    (folder / "tiny_record.py").write_text(f"SIGNATURES = {tuple((n, *recorded[n]) for n in TINY)!r}\n")


WARM_UP = """
import json, sys, time
from vascfem.base import warmup
warmup.RECORD = "tiny_record"
from tiny_record import SIGNATURES
started = warmup.start("demo")
if started:  # let the child claim the last kernel first, as it does while this process imports the stages
    deadline = time.time() + 120
    while not (warmup.STATE["claims"] / SIGNATURES[-1][0]).exists() and time.time() < deadline:
        time.sleep(0.02)
from vascfem.base import jit
for name, expr, _ in SIGNATURES:
    jit._kernel(name).compile(jit._parse(expr))
warmup._finish()
print(json.dumps({"started": started, "reason": warmup.STATE["reason"], "child_done": sorted(warmup.STATE["done"]),
                  "entries": {name: loaded for name, _, _, loaded in jit.ENTRIES},
                  "misses": {n: sum(jit.KERNELS[n].stats.cache_misses.values()) for n, _, _ in SIGNATURES}}))
"""


def _warm_up_run(tmp_path, switch: str | None = None) -> dict:
    """Return what WARM_UP reports, run by a fresh interpreter with the tiny record, its own numba
    cache and VASCFEM_WARMUP=switch (unset for None)."""
    env = {k: v for k, v in os.environ.items() if k != "VASCFEM_WARMUP"}
    env.update(NUMBA_CACHE_DIR=str(tmp_path / "cache"), PYTHONPATH=os.pathsep.join([str(tmp_path), env.get("PYTHONPATH", "")]))
    if switch is not None:
        env["VASCFEM_WARMUP"] = switch
    done = subprocess.run([sys.executable, "-c", WARM_UP], env=env, capture_output=True, text=True, check=True,
                          cwd=tmp_path)
    return json.loads(done.stdout.splitlines()[-1])


@pytest.mark.skipif(warmup.usable_cores() < 2, reason="the warm-up starts a child on two cores or more")
def test_a_cold_cache_starts_a_child_whose_kernels_the_main_process_loads_then_a_warm_one_none(tmp_path):
    _tiny_record(tmp_path)
    cold = _warm_up_run(tmp_path)
    assert cold["started"] and cold["reason"].startswith("cache cold"), cold
    assert TINY[-1] in cold["child_done"], cold  # the child starts from the last kernel
    for name in TINY:  # each kernel compiled once, by one process: what the child did, this one loaded
        assert cold["entries"][name] == (name in cold["child_done"]), cold
        assert cold["misses"][name] == (name not in cold["child_done"]), cold
    warm = _warm_up_run(tmp_path)
    assert not warm["started"] and warm["reason"] == "cache warm", warm
    assert all(warm["entries"].values()) and not any(warm["misses"].values()), warm


def test_no_child_when_switched_off_on_one_core_or_for_a_command_without_remeshing(tmp_path, monkeypatch):
    _tiny_record(tmp_path)
    off = _warm_up_run(tmp_path, "0")
    assert not off["started"] and off["reason"] == "VASCFEM_WARMUP=0" and off["child_done"] == [], off
    monkeypatch.delenv("VASCFEM_WARMUP", raising=False)
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "empty"))
    monkeypatch.setattr(warmup, "RECORD", "vascfem.base.kernel_signatures")
    assert warmup.looks_cold()
    for command, cores, reason in (("demo", 1, "one core"), ("verify", 2, "command 'verify' does not remesh")):
        monkeypatch.setattr(warmup, "STATE", {**warmup.STATE, "child": None, "reason": "not asked"})
        monkeypatch.setattr(warmup, "usable_cores", lambda: cores)
        assert not warmup.start(command)
        assert warmup.STATE["reason"] == reason and warmup.STATE["child"] is None


def test_the_child_imports_the_parents_vascfem_not_one_in_the_working_folder(tmp_path):
    """Run from inside another source tree (a decoy `vascfem` in the working folder), the warm-up child
    must import the package the parent runs: `-m` alone would put the working folder first."""
    from vascfem.base import warmup

    decoy = tmp_path / "vascfem"
    decoy.mkdir()
    (decoy / "__init__.py").write_text("raise SystemExit('the decoy vascfem was imported')\n")
    (decoy / "jit.py").write_text("")
    probe = warmup.child_command()[:-2] + ["-c", "import vascfem; print(vascfem.__file__)"]
    done = subprocess.run(probe, cwd=tmp_path, env=warmup.child_env(), capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert Path(done.stdout.strip()).parent == warmup.PACKAGE


ROOT = Path(__file__).resolve().parents[1]


def _build_backend():
    """Return the in-tree build backend, _build/vascfem_build.py (not a package: pyproject's backend-path)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("vascfem_build", ROOT / "_build" / "vascfem_build.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_wheels_numba_cache_loads_after_an_install_that_does_not_keep_mtimes(tmp_path, monkeypatch):
    """The build step compiles the record into the staged package's __pycache__; a copy of that tree whose
    sources have other mtimes (pip sets them to the install time) loads every kernel: numba keys its cache
    on the source's content, the bytecode, the numba version and the CPU, not on the file's time."""
    import shutil

    staged, site = tmp_path / "build" / "lib", tmp_path / "site"
    shutil.copytree(warmup.PACKAGE, staged / "vascfem", ignore=shutil.ignore_patterns("__pycache__"))
    recorded = {name: (expr, seconds) for name, expr, seconds in SIGNATURES}
    stale = (TINY[0], "(float64, )", 0.1)  # arguments that changed since the record: dropped from the wheel's
    lines = [f"    {(n, *recorded[n])!r}," for n in TINY] + [f"    {stale!r},"]
    (tmp_path / "tiny_record.py").write_text("SIGNATURES = (\n" + "\n".join(lines) + "\n)\n")
    monkeypatch.setenv("PYTHONPATH", str(tmp_path))  # the record module
    line = _build_backend().compile_kernels(staged, "tiny_record")
    assert "cached 2 dropped 1" in line, line
    assert "(float64, )" not in (tmp_path / "tiny_record.py").read_text()
    for name in TINY:
        module, _, func = name.rpartition(".")
        folder = staged / Path(*module.split(".")).parent / "__pycache__"
        assert list(folder.glob(f"{module.rpartition('.')[2]}.{func}-*.nbi")), (name, line)
    assert list((staged / "vascfem" / "volume" / "__pycache__").glob("hxt_size.*.nbi")), line  # the cfunc too
    shutil.copytree(staged, site, copy_function=shutil.copyfile)  # new mtimes, as pip's
    for source in site.rglob("*.py"):
        os.utime(source, (1e9, 1e9))
    code = ("import json, vascfem\nfrom vascfem.base import jit\nfrom tiny_record import SIGNATURES\n"
            "for name, expr, _ in SIGNATURES:\n    jit._kernel(name).compile(jit._parse(expr))\n"
            "print(json.dumps({'file': vascfem.__file__, 'hits': {n: sum(jit.KERNELS[n].stats.cache_hits.values()) "
            "for n, _, _ in SIGNATURES}, 'misses': {n: sum(jit.KERNELS[n].stats.cache_misses.values()) "
            "for n, _, _ in SIGNATURES}}))")
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env.update(VASCFEM_WARMUP="0", PYTHONPATH=os.pathsep.join([str(site), str(tmp_path)]))
    done = subprocess.run([sys.executable, "-P", "-c", code], env=env, capture_output=True, text=True, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    loaded = json.loads(done.stdout.splitlines()[-1])
    assert Path(loaded["file"]).is_relative_to(site), loaded
    assert all(loaded["hits"].values()) and not any(loaded["misses"].values()), loaded


def test_a_wheel_built_with_the_step_switched_off_or_failing_still_builds(tmp_path, monkeypatch):
    backend = _build_backend()
    (tmp_path / "vascfem").mkdir()
    (tmp_path / "vascfem" / "__init__.py").write_text("raise ImportError('a broken tree')\n")
    line = backend.compile_kernels(tmp_path)  # the step fails, the build goes on
    assert line.startswith("vascfem: kernels not precompiled") and "the first run compiles them" in line, line
    monkeypatch.setenv("VASCFEM_BUILD_KERNELS", "0")
    command = backend.BuildPy.__new__(backend.BuildPy)
    monkeypatch.setattr(backend.build_py, "run", lambda self: None)
    monkeypatch.setattr(backend, "compile_kernels", lambda *a: pytest.fail("compiled with VASCFEM_BUILD_KERNELS=0"))
    stale = tmp_path / "vascfem" / "__pycache__" / "old.kernel-1.py311.nbi"  # an earlier build's
    stale.parent.mkdir()
    stale.write_bytes(b"")
    command.editable_mode, command.build_lib = False, str(tmp_path)
    command.run()
    assert not stale.exists()
    assert {r.split(">")[0] for r in backend._dependencies()} == set(backend.KERNEL_DEPENDENCIES)


def test_a_record_entry_whose_kernel_is_gone_does_not_keep_the_cache_cold(tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    _python("from vascfem.base import jit\nfrom vascfem.base.kernel_signatures import SIGNATURES\n"
            f"for n, e, _ in SIGNATURES:\n    if n in {TINY!r}: jit._kernel(n).compile(jit._parse(e))\n", cache)
    recorded = {name: (expr, seconds) for name, expr, seconds in SIGNATURES}
    entries = tuple((n, *recorded[n]) for n in TINY)
    gone = ("vascfem.remesh.relax.no_such_kernel", recorded[TINY[0]][0], 0.1)
    (tmp_path / "stale_record.py").write_text(f"SIGNATURES = {entries + (gone,)!r}\n")
    (tmp_path / "other_record.py").write_text(f"SIGNATURES = {entries + (SIGNATURES[0],)!r}\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(cache))
    monkeypatch.setattr(warmup, "RECORD", "stale_record")
    assert not warmup.looks_cold()
    monkeypatch.setattr(warmup, "RECORD", "other_record")  # a kernel that exists but was never compiled
    assert warmup.looks_cold() == (SIGNATURES[0][0] not in TINY)


def test_the_record_holds_every_kernel_the_demo_compiles_with_its_types_and_numba_caches_each(tmp_path):
    """The wheel ships (and the warm-up compiles) only the record: a kernel the demo compiles that the
    record lacks, or with other argument types, is compiled by a new user's first run; one numba
    cannot cache, by every run."""
    code = f"""
import json
from vascfem.base import jit
from vascfem.app.example import run_demo
run_demo({str(tmp_path / 'demo')!r})
print(json.dumps([[name, '(' + ''.join(jit.type_expr(a) + ', ' for a in args) + ')', jit.cached(name, args)]
                  for name, args, _, _ in jit.ENTRIES]))
"""
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}  # the tree's own cache: warm after once
    done = subprocess.run([sys.executable, "-c", code], env={**env, "VASCFEM_WARMUP": "0"}, capture_output=True,
                          text=True, cwd=ROOT)
    assert done.returncode == 0, done.stderr[-2000:]
    entries = json.loads(done.stdout.splitlines()[-1])
    compiled = {(name, expr) for name, expr, _ in entries}
    recorded = {(name, expr) for name, expr, _ in SIGNATURES}
    assert compiled and compiled <= recorded, f"rerun `python benchmarks/cold_start.py --record`: {compiled - recorded}"
    # numba caches no kernel with dynamic globals (`numba.get_num_threads()` inside one): every run compiles it
    assert all(is_cached for _, _, is_cached in entries), [name for name, _, is_cached in entries if not is_cached]


def test_every_recorded_kernels_module_imports_in_the_wheels_build_environment():
    """The build environment holds only the build backend's KERNEL_DEPENDENCIES: a recorded kernel whose
    module imports another dependency (vtk, meshio, ...) would be dropped from the wheel's cache."""
    import importlib.metadata
    import tomllib

    backend = _build_backend()
    declared = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    others = {d.split(">")[0].split("=")[0].split("[")[0].strip().lower() for d in declared} - set(backend.KERNEL_DEPENDENCIES)
    blocked = sorted(top for top, dists in importlib.metadata.packages_distributions().items()
                     if top.isidentifier() and any(d.lower() in others for d in dists))
    assert "vtk" in blocked and "meshio" in blocked, blocked
    code = f"""
import importlib, importlib.abc, sys
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.partition(".")[0] in {blocked!r}:
            raise ImportError("not in the wheel's build environment: " + name)
sys.meta_path.insert(0, Block())
from vascfem.base.kernel_signatures import SIGNATURES
for name, _, _ in SIGNATURES:
    importlib.import_module(name.rpartition(".")[0])
print("ok")
"""
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                          env={**os.environ, "VASCFEM_WARMUP": "0"})
    assert done.stdout.strip() == "ok", done.stderr[-1500:]


def test_a_kernel_claimed_here_is_not_waited_for_when_it_compiles_again_for_other_types(tmp_path, monkeypatch):
    """The main process claimed a kernel and compiled it; another signature of it must not wait for a report
    the child never sends (it skips what is claimed): the wait would last until the child's end."""
    class Silent:  # a child that has not reported anything yet
        returncode = None

        class stdout:
            @staticmethod
            def readline():
                raise AssertionError("waited for the child")

    monkeypatch.setattr(warmup, "STATE", {**warmup.STATE, "child": Silent(), "claims": tmp_path, "mine": set(),
                                          "done": {}, "waits": {}})
    warmup.before_compile("vascfem.x.kernel")  # claimed here
    warmup.before_compile("vascfem.x.kernel")  # again, other argument types: no wait
    assert (tmp_path / "vascfem.x.kernel").is_dir() and warmup.STATE["waits"] == {}
    (tmp_path / "vascfem.x.other").mkdir()  # the child's claim: this one is waited for
    with pytest.raises(AssertionError, match="waited for the child"):
        warmup.before_compile("vascfem.x.other")
