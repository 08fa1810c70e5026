"""The one way vascfem compiles a numba kernel (`@kernel()` instead of `@numba.njit(cache=True)`), and
the background warm-up that spreads a cold cache's compilation over the machine's cores.

A kernel is a numba dispatcher, compiled on first use and cached on disk by numba (`__pycache__`
next to the module when that folder is writable, as in a virtual environment; numba's user-wide
cache otherwise; `NUMBA_CACHE_DIR` when set). Numba 0.68 keys each entry on the SHA-256 of the
source file, so a reinstall of the same sources keeps the cache (pip leaves the cache files), but a
new environment, or changed sources, start cold: the first demo of a new user compiled about 30 CPU s
of kernels. Two measures cut what that costs:

- One specialisation per argument types. Numba's type inference compiles a called kernel for the
  types it meets on the way, so a helper called with a loop counter that starts at 0 was compiled
  twice, for `Literal[int](0)` and for `int64` (six helpers, 2.6 of 30 CPU s on the demo). A kernel
  here compiles for the unliteral types only; the literal call uses the int64 code.
- Warm-up in the background. `warm_up()` (run at the start of the pipeline) starts up to two child
  processes, one per idle core, `python -m vascfem.jit warm ...`, that compile the kernels the
  later stages need, from the argument types recorded in `vascfem/kernel_signatures.py`, while this
  process compiles and runs the first stages. A kernel in a child's queue is waited for (the child
  prints each finished name), then loaded from the cache; the kernels of one module go to one
  child, since each process compiles the helpers they share for itself. Nothing is started when
  the cache is warm, no core is idle, or `VASCFEM_WARMUP=0`. `python benchmarks/cold_start.py
  --record` runs the demo and rewrites the record (needed when a kernel's arguments change: a
  stale entry is compiled in vain, never wrong).
"""

from __future__ import annotations

import atexit
import importlib
import os
import subprocess
import sys
import time
from pathlib import Path

import numba
from numba.core import sigutils, types
from numba.core.compiler_lock import global_compiler_lock

KERNELS: dict[str, numba.core.dispatcher.Dispatcher] = {}
"""'module.function' -> dispatcher of every kernel defined so far."""

ENTRIES: list[tuple[str, tuple, float]] = []
"""(kernel, argument types, CPU s) of every compilation started from Python (not from another
kernel's typing) in this process, in order; a cache hit counts with its load time."""

RECORD = Path(__file__).with_name("kernel_signatures.py")

_QUEUES: dict[subprocess.Popen, list[str]] = {}
"""Warm-up child -> the kernels it has not reported done yet, in its order (the first: compiling now)."""


def kernel(**options):
    """Return a decorator making a cached numba kernel of a function (numba.njit options, cache=True)."""

    def decorate(func):
        dispatcher = numba.njit(cache=True, **options)(func)
        name = f"{func.__module__}.{func.__name__}"
        compile_overload = dispatcher.compile

        def compile_unliteral(sig):
            args, return_type = sigutils.normalize_signature(sig)
            args = tuple(types.unliteral(a) for a in args)
            unliteral = args if return_type is None else return_type(*args)
            if global_compiler_lock.is_locked() or args in dispatcher.overloads:  # a callee, or compiled
                return compile_overload(unliteral)
            _await(name)
            start = time.process_time()
            result = compile_overload(unliteral)
            ENTRIES.append((name, args, time.process_time() - start))
            return result

        dispatcher.compile = compile_unliteral
        KERNELS[name] = dispatcher
        return dispatcher

    return decorate


def type_expr(t) -> str:
    """Return a Python expression over numba.core.types that rebuilds the type t (arrays, tuples, scalars)."""
    if isinstance(t, types.Array):
        return f"Array({type_expr(t.dtype)}, {t.ndim}, {t.layout!r}{'' if t.mutable else ', readonly=True'})"
    if isinstance(t, types.UniTuple):
        return f"UniTuple({type_expr(t.dtype)}, {t.count})"
    if isinstance(t, types.Tuple):
        return f"Tuple(({''.join(type_expr(x) + ', ' for x in t.types)}))"
    if isinstance(t, types.Boolean):
        return "boolean"
    if isinstance(t, (types.Integer, types.Float)):
        return str(t)
    raise TypeError(f"no expression for the numba type {t}")


def _parse(expr: str) -> tuple:
    return tuple(eval(expr, vars(types)))  # noqa: S307 (our own generated file)


def _cached(name: str, args: tuple) -> bool:
    """Return whether numba's disk cache holds kernel `name` for `args` (fresh for its source file)."""
    try:
        index = KERNELS[name]._cache._cache_file._load_index()
    except Exception:  # numba internals moved: treat as cold, the warm-up only costs time
        return False
    return any(key[0] == args for key in index)


def _kernel(name: str):
    importlib.import_module(name.rpartition(".")[0])
    return KERNELS[name]


def cold_kernels() -> list[tuple[str, tuple, float]]:
    """Return (kernel, argument types, recorded CPU s) of the recorded kernels missing from the cache."""
    from vascfem.kernel_signatures import SIGNATURES

    out = []
    for name, expr, seconds in SIGNATURES:
        try:
            args = _parse(expr)
            _kernel(name)
        except Exception:  # a renamed kernel or a type this numba spells differently: skip it
            continue
        if not _cached(name, args):
            out.append((name, args, seconds))
    return out


def split(jobs: list, parts: int) -> list[list]:
    """Return `jobs` (kernel, args, seconds) shared among at most `parts` runs with about equal total
    seconds, each in the jobs' order; the kernels of one module stay in one run (they share helper
    kernels, which every process would compile for itself)."""
    modules: dict[str, list] = {}
    for job in jobs:
        modules.setdefault(job[0].rpartition(".")[0], []).append(job)
    runs: list[list] = [[] for _ in range(parts)]
    for group in sorted(modules.values(), key=lambda g: -sum(s for _, _, s in g)):
        min(runs, key=lambda r: sum(s for _, _, s in r)).extend(group)
    order = {job[0]: k for k, job in enumerate(jobs)}
    return [sorted(r, key=lambda job: order[job[0]]) for r in runs if r]


def idle_cores() -> int:
    """Return the cores nobody uses now: the core count less the 1-minute load average, rounded."""
    try:
        load = os.getloadavg()[0]
    except OSError:  # no load average on this system: assume an idle machine
        load = 0.0
    return max(0, round((os.cpu_count() or 1) - load))


def warm_up(workers: int | None = None) -> int:
    """Start child processes (at most two, at most one per idle core) compiling the cold recorded
    kernels except the first (this process compiles that one now); return how many were started.

    On a busy machine the children would only take turns with this process and cost their start-up
    (about 1.2 CPU s each): on 2 cores at a load of 10–14, the first demo took 25.0 CPU s more than a
    warm one with two children, 22.8 without (benchmarks/README.md, "Cold start").
    """
    if os.environ.get("VASCFEM_WARMUP", "1") == "0" or numba.config.DISABLE_JIT or _QUEUES:
        return 0
    workers = min(2, idle_cores()) if workers is None else workers
    if workers < 1:
        return 0
    jobs = cold_kernels()[1:]
    runs = split(jobs, workers) if jobs else []
    for run in runs:
        names = [name for name, _, _ in run]
        proc = subprocess.Popen([sys.executable, "-m", "vascfem.jit", "warm", *names], stdout=subprocess.PIPE,
                                stderr=subprocess.DEVNULL, text=True)
        _QUEUES[proc] = names
    if runs:
        atexit.register(_stop, list(_QUEUES))
    return len(runs)


def _stop(procs) -> None:
    """End the warm-up children still running (numba writes each cache file whole, so none is torn)."""
    for proc in procs:
        if proc.poll() is None:
            proc.terminate()
        proc.wait()


def _await(name: str) -> None:
    """Wait until the child that has kernel `name` in its queue reports it done (or exits)."""
    for proc, queue in _QUEUES.items():
        while name in queue and _finished(proc, queue):
            pass


def _finished(proc: subprocess.Popen, queue: list[str]) -> bool:
    """Read the next name the child reports done and drop it from its queue; return False when the
    child has exited (its queue is then dropped)."""
    line = proc.stdout.readline()
    if not line:
        queue.clear()
        proc.wait()
        return False
    if line.strip() in queue:
        queue.remove(line.strip())
    return True


def write_record(path: Path = RECORD) -> None:
    """Write the kernels this process compiled from Python (ENTRIES) to `path`, the warm-up's record."""
    lines = [f"    ({name!r}, {'(' + ''.join(type_expr(a) + ', ' for a in args) + ')'!r}, {seconds:.2f}),"
             for name, args, seconds in ENTRIES]
    path.write_text('"""The kernels a demo run compiles from Python, in that order: (kernel, argument types as an\n'
                    "expression over numba.core.types, CPU s to compile from an empty cache), for the background\n"
                    'warm-up in vascfem.jit. Written by `python benchmarks/cold_start.py --record`; do not edit."""\n\n'
                    "SIGNATURES = (\n" + "\n".join(lines) + "\n)\n")


def main(argv=None) -> int:
    """`python -m vascfem.jit warm KERNEL...` compiles the kernels, printing each name when cached."""
    from vascfem import jit  # the kernels register in the imported module, not in __main__

    argv = sys.argv[1:] if argv is None else argv
    from vascfem.kernel_signatures import SIGNATURES

    recorded = {name: expr for name, expr, _ in SIGNATURES}
    for name in argv[1:]:
        try:
            jit._kernel(name).compile(jit._parse(recorded[name]))
        except Exception:  # the parent compiles it itself
            pass
        try:
            print(name, flush=True)
        except OSError:  # the parent has finished; the cache is still worth filling
            pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
