"""Cold start: a fresh virtual environment made the way a user makes one, then `vascfem demo` twice.

    python benchmarks/cold_start.py                       # new venv in a temporary folder
    python benchmarks/cold_start.py --venv /tmp/cold1     # reuse (or create) this venv
    python benchmarks/cold_start.py --no-warmup           # the same with VASCFEM_WARMUP=0
    python benchmarks/cold_start.py --no-build-kernels    # a wheel without numba's cache (VASCFEM_BUILD_KERNELS=0)
    python benchmarks/cold_start.py --checkout ../main    # another source tree (e.g. before a change)
    python benchmarks/cold_start.py --here                # this interpreter, an empty NUMBA_CACHE_DIR
    python benchmarks/cold_start.py --record              # rewrite vascfem/base/kernel_signatures.py

The package is installed with `pip install CHECKOUT` (not editable, so the kernels' numba cache
lands in the venv's site-packages as a user's does). Every numba cache file of the installed package
is deleted, then the package is reinstalled: what is left is what the wheel ships (its build compiles
the recorded kernels, _build/vascfem_build.py; none with --no-build-kernels or a tree before that),
so the first demo compiles what a new user's would (`--here`: no install, the interpreter running
this script, a new empty NUMBA_CACHE_DIR; quicker, for development). Prints per stage the first and the second (warm)
demo's seconds, and per run the wall seconds, the CPU seconds of the whole process tree (warm-up
child included) and the load average before and after (compilation is CPU-bound: on a loaded
machine the wall time grows, the CPU time much less). From the warm-up's trace (VASCFEM_JIT_TRACE,
vascfem.base.warmup), per run: whether a child started and why, when it started and finished (seconds
after the demo was launched), its CPU s, the main process's CPU s and its seconds waiting for the
child, and which kernels the main process compiled itself (the rest it loaded from the cache).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
import venv
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def make_venv(path: Path, checkout: Path = ROOT, env: dict | None = None) -> tuple[Path, int, int, float]:
    """Return the bin folder of a venv at `path` with `checkout` installed (non-editable) from no numba
    cache but the wheel's, the number of cache files removed and shipped, and the CPU s of the final install."""
    if not (path / "bin" / "python").exists():
        venv.create(path, with_pip=True)
    bin_dir = path / "bin"
    subprocess.run([bin_dir / "pip", "install", "-q", str(checkout)], check=True, env=env)  # the dependencies
    removed = clear_numba_cache(installed(bin_dir))  # an earlier run's, and the first install's
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    subprocess.run([bin_dir / "pip", "install", "-q", "--force-reinstall", "--no-deps", "--no-cache-dir", str(checkout)],
                   check=True, env=env)  # pip's wheel cache would install the wheel of an earlier tree of the same version
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    shipped = len([p for p in installed(bin_dir).rglob("__pycache__/*") if p.suffix in (".nbi", ".nbc")])
    return bin_dir, removed, shipped, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def installed(bin_dir: Path) -> Path:
    """Return the folder of the vascfem package that the venv imports."""
    return Path(subprocess.run([bin_dir / "python", "-c", "import vascfem, os; print(os.path.dirname(vascfem.__file__))"],
                               capture_output=True, text=True, check=True, cwd="/").stdout.strip())


def clear_numba_cache(site: Path) -> int:
    """Delete the numba cache files under the installed package `site`; return how many there were."""
    files = [p for p in Path(site).rglob("__pycache__/*") if p.suffix in (".nbi", ".nbc")]
    for p in files:
        p.unlink()
    return len(files)


def run_demo(command: list, out: Path, env: dict) -> dict:
    """Return the stage seconds, wall and CPU seconds (process tree), loads and warm-up of one `vascfem demo`."""
    trace = out.with_suffix(".trace.json")
    load0 = os.getloadavg()[0]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    launched, start = time.time(), time.perf_counter()
    done = subprocess.run([*command, "demo", "--json", "-o", str(out)], capture_output=True, text=True,
                          env={**env, "VASCFEM_JIT_TRACE": str(trace)}, check=True)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    stages = {s["name"]: s["seconds"] for s in json.loads(done.stdout)["stages"]}
    return {"stages": stages, "wall": wall, "cpu": cpu, "load": (load0, os.getloadavg()[0]),
            "warmup": warmup_summary(json.loads(trace.read_text()), launched) if trace.exists() else None}


def warmup_summary(trace: dict, launched: float) -> dict:
    """Return the warm-up's numbers from a vascfem.base.warmup trace, times in seconds after `launched`."""
    def after(t):
        return None if t is None else round(t - launched, 2)

    return {"reason": trace["reason"], "child_start": after(trace["child_start"]), "child_end": after(trace["child_end"]),
            "child_cpu": trace["child_cpu"], "child_compiled": sorted(trace["child_done"]),
            "main_cpu": round(trace["main_cpu"], 2), "main_wait": round(sum(trace["waits"].values()), 2),
            "waits": {k: round(v, 2) for k, v in trace["waits"].items()},
            "main_compiled": {name: round(s, 2) for name, s, how in trace["main_entries"] if how == "compiled"}}


def record() -> None:
    """Run the demo from an empty numba cache in this process and rewrite vascfem/base/kernel_signatures.py."""
    with tempfile.TemporaryDirectory() as cache, tempfile.TemporaryDirectory() as out:
        os.environ["NUMBA_CACHE_DIR"] = cache  # before numba is imported: compile times, not loads
        os.environ["VASCFEM_WARMUP"] = "0"
        from vascfem.base import jit
        from vascfem.app.example import run_demo as demo

        demo(out)
        jit.write_record()
    print(f"wrote {jit.RECORD}: {len(jit.ENTRIES)} kernels, {sum(s for _, _, s, _ in jit.ENTRIES):.1f} CPU s")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--venv", type=Path, help="venv folder (default: a new temporary one)")
    p.add_argument("--checkout", type=Path, default=ROOT, help="source tree to install (default: this one)")
    p.add_argument("--no-warmup", action="store_true", help="run with VASCFEM_WARMUP=0")
    p.add_argument("--no-build-kernels", action="store_true", help="install with VASCFEM_BUILD_KERNELS=0")
    p.add_argument("--here", action="store_true", help="no install: this interpreter, an empty NUMBA_CACHE_DIR")
    p.add_argument("--record", action="store_true", help="rewrite vascfem/base/kernel_signatures.py and stop")
    args = p.parse_args(argv)
    if args.record:
        record()
        return 0
    folder = Path(tempfile.mkdtemp(prefix="vascfem-cold-"))
    try:
        env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "VIRTUAL_ENV", "PYTHONPATH")}
        if args.no_warmup:
            env["VASCFEM_WARMUP"] = "0"
        if args.here:
            env["NUMBA_CACHE_DIR"] = str(folder / "numba-cache")
            command, where = [sys.executable, "-m", "vascfem.app.cli"], f"{sys.executable}, empty NUMBA_CACHE_DIR"
        else:
            build_env = {**env, "VASCFEM_BUILD_KERNELS": "0"} if args.no_build_kernels else env
            bin_dir, removed, shipped, install_cpu = make_venv(args.venv or folder / "venv", args.checkout, build_env)
            env["PATH"] = f"{bin_dir}{os.pathsep}{env.get('PATH', '')}"
            command, where = [bin_dir / "vascfem"], (f"{installed(bin_dir)}: cache files removed {removed}, shipped "
                                                     f"{shipped}; install CPU {install_cpu:.1f} s")
        runs = [run_demo(command, folder / f"demo{k}", env) for k in (1, 2)]
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    first, warm = runs
    print(f"{where}; warm-up {'off' if args.no_warmup else 'on'}; {os.cpu_count()} cores")
    print(f"{'stage':<12}{'first s':>9}{'warm s':>9}{'extra s':>9}")
    for name, seconds in first["stages"].items():
        w = warm["stages"].get(name, 0.0)
        print(f"{name:<12}{seconds:>9.2f}{w:>9.2f}{seconds - w:>9.2f}")
    for label, r in (("first", first), ("warm", warm)):
        print(f"{label:<6} wall {r['wall']:6.1f} s  CPU {r['cpu']:6.1f} s  load {r['load'][0]:.2f} -> {r['load'][1]:.2f}")
    print(f"extra  wall {first['wall'] - warm['wall']:6.1f} s  CPU {first['cpu'] - warm['cpu']:6.1f} s")
    for label, r in (("first", first), ("warm", warm)):
        w = r["warmup"]
        if w is None:  # a tree before vascfem.base.warmup
            continue
        child = (f"child {w['child_start']} -> {w['child_end']} s, CPU {w['child_cpu']} s, "
                 f"{len(w['child_compiled'])} kernels" if w["child_start"] is not None else "no child")
        compiled = ", ".join(f"{name.rpartition('.')[2]} {s}" for name, s in w["main_compiled"].items()) or "none"
        print(f"{label:<6} warm-up: {w['reason']}; {child}; main CPU {w['main_cpu']} s, waited {w['main_wait']} s; "
              f"main compiled: {compiled}")
    print(json.dumps({"first": first, "warm": warm}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
