"""The one way vascfem compiles a numba kernel (`@kernel()` instead of `@numba.njit(cache=True)`), and
the record of what a run compiles, from which the wheel's build step and the background warm-up
(vascfem.base.warmup) work.

A kernel is a numba dispatcher, compiled on first use and cached on disk by numba (`__pycache__`
next to the module when that folder is writable, as in a virtual environment; numba's user-wide
cache otherwise; `NUMBA_CACHE_DIR` when set). Numba 0.68 keys each entry on the SHA-256 of the
source file (not its mtime), the numba version, the bytecode and the CPU, so a cache compiled
elsewhere for the same sources loads wherever those match. Without one, a new environment starts
cold: the first demo of a new user compiled 29 kernels, about 27 CPU s. Three measures:

- The wheel ships the cache. `pip install .` builds a wheel through _build/vascfem_build.py, which
  compiles the record (compile_all) into the staged package; the installed package loads it. Where
  it does not fit (another numba, another CPU), numba compiles on first use, as without it.
- One specialisation per argument types. Numba's type inference compiles a called kernel for the
  types it meets on the way, so a helper called with a loop counter that starts at 0 was compiled
  twice, for `Literal[int](0)` and for `int64` (six helpers, 2.6 of 30 CPU s on the demo). A kernel
  here compiles for the unliteral types only; the literal call uses the int64 code.
- Warm-up in the background (vascfem.base.warmup), for a cache that looks cold (an editable
  install, a changed source): a child process compiles the kernels of the record,
  `vascfem/base/kernel_signatures.py` (their argument types, in the order a demo compiles them), while
  this process runs the first stages. Before compiling a kernel from Python, this process claims it
  or waits for the child that has it, then loads it from the cache. `python benchmarks/cold_start.py
  --record` runs the demo and rewrites the record (needed when a kernel is added or its arguments
  change: tests/test_jit.py checks that the demo compiles nothing the record lacks).
"""

from __future__ import annotations

import importlib
import os
import sys
import time
from pathlib import Path

import numba
from numba.core import sigutils, types
from numba.core.compiler_lock import global_compiler_lock

from vascfem.base import warmup
from vascfem.base.warmup import ENTRIES

KERNELS: dict[str, numba.core.dispatcher.Dispatcher] = {}
"""'module.function' -> dispatcher of every kernel defined so far."""


RECORD = Path(__file__).with_name("kernel_signatures.py")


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
            warmup.before_compile(name)
            start, hits = time.process_time(), sum(dispatcher.stats.cache_hits.values())
            result = compile_overload(unliteral)
            loaded = sum(dispatcher.stats.cache_hits.values()) > hits
            ENTRIES.append((name, args, time.process_time() - start, loaded))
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
    if isinstance(t, types.ListType):  # numba.typed.List
        return f"ListType({type_expr(t.item_type)})"
    if isinstance(t, types.Boolean):
        return "boolean"
    if isinstance(t, (types.Integer, types.Float)):
        return str(t)
    raise TypeError(f"no expression for the numba type {t}")


def _parse(expr: str) -> tuple:
    return tuple(eval(expr, vars(types)))  # noqa: S307 (our own generated file)


def _index(name: str):
    """Return numba's cache index of kernel `name` (numba internals: the caller copes with their moving)."""
    return KERNELS[name]._cache._cache_file


def cached(name: str, args: tuple) -> bool:
    """Return whether numba's disk cache holds kernel `name` for `args` (fresh for its source file)."""
    try:
        return any(key[0] == args for key in _index(name)._load_index())
    except Exception:  # numba internals moved: treat as cold, the warm-up only costs time
        return False


def _kernel(name: str):
    importlib.import_module(name.rpartition(".")[0])
    return KERNELS[name]


def compile_recorded(name: str, expr: str) -> None:
    """Compile kernel `name` for the recorded argument types `expr`, unless numba's cache holds it; then
    mark its index file fresh (warmup.looks_cold compares its time with the source's)."""
    dispatcher, args = _kernel(name), _parse(expr)
    if not cached(name, args):
        dispatcher.compile(args)
    try:
        os.utime(_index(name)._index_path)
    except Exception:  # no index written (numba could not cache it) or internals moved: the test stays cold
        pass


def write_record(path: Path = RECORD) -> None:
    """Write the kernels this process compiled from Python (ENTRIES) to `path`, the warm-up's record."""
    lines = [f"    ({name!r}, {'(' + ''.join(type_expr(a) + ', ' for a in args) + ')'!r}, {seconds:.2f}),"
             for name, args, seconds, _ in ENTRIES]
    path.write_text('"""The kernels a demo run compiles from Python, in that order: (kernel, argument types as an\n'
                    "expression over numba.core.types, CPU s to compile from an empty cache), for the background\n"
                    'warm-up in vascfem.base.warmup. Written by `python benchmarks/cold_start.py --record`; do not edit."""\n\n'
                    "SIGNATURES = (\n" + "\n".join(lines) + "\n)\n")


def compile_all(record: str = warmup.RECORD) -> tuple[int, int]:
    """Compile every kernel of the module `record`'s SIGNATURES into numba's cache, then drop from that
    module's file the entries numba did not cache (the wheel's build step, _build/vascfem_build.py, on the
    staged copy: a renamed kernel, changed arguments, or dynamic globals numba cannot cache would keep
    warmup.looks_cold true, and start a child, on every run); return (kernels cached, entries dropped)."""
    module = importlib.import_module(record)
    missed = []
    for name, expr, _ in module.SIGNATURES:
        try:
            compile_recorded(name, expr)
            ok = cached(name, _parse(expr))
        except Exception:  # a stale record entry: the kernel compiles on first use, as without the build step
            ok = False
        if not ok:
            missed.append(f"    ({name!r}, {expr!r}, ")
    if missed:
        path = Path(module.__file__)
        path.write_text("".join(line for line in path.read_text().splitlines(keepends=True)
                                if not line.startswith(tuple(missed))))
    return len(module.SIGNATURES) - len(missed), len(missed)


def main(argv=None) -> int:
    """`python -m vascfem.base.jit CLAIMS RECORD`, the warm-up child (vascfem.base.warmup): compiles the kernels of
    the module RECORD's SIGNATURES from the last one backwards, each it can claim in the folder CLAIMS,
    printing `done KERNEL CPU TIME` after each and `end CPU TIME` last (its CPU s so far, time.time()).
    `python -m vascfem.base.jit --all [RECORD]` compiles the whole record (compile_all) and prints `cached N dropped M`."""
    from vascfem.base import jit  # the kernels register in the imported module, not in __main__

    args = sys.argv[1:] if argv is None else argv
    if args[:1] == ["--all"]:
        done, dropped = jit.compile_all(*args[1:2])
        _say(f"cached {done} dropped {dropped}")
        return 0
    claims, record = args[:2]
    for name, expr, _ in reversed(importlib.import_module(record).SIGNATURES):
        if not warmup.claim(name, Path(claims)):
            continue
        try:
            jit.compile_recorded(name, expr)
        except Exception:  # a renamed kernel or a type this numba spells differently: the parent compiles it
            pass
        _say(f"done {name} {time.process_time():.2f} {time.time():.3f}")
    _say(f"end {time.process_time():.2f} {time.time():.3f}")
    return 0


def _say(line: str) -> None:
    try:
        print(line, flush=True)
    except OSError:  # the parent has finished; the cache is still worth filling
        pass


if __name__ == "__main__":
    sys.exit(main())
