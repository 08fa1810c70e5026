"""The background warm-up: on a cold numba cache, one child process compiles the recorded kernels
while this process runs the first stages, so that the first run pays about half of the compilation
(vascfem.base.jit explains the kernels, the cache and the record). After `pip install .` the cache
is the wheel's and warm (_build/vascfem_build.py); the child is for an editable install or a
changed source.

Who compiles what. The record (`vascfem/base/kernel_signatures.py`) lists the kernels a demo compiles, in
the order the pipeline reaches them. The child compiles them from the last one backwards; this
process compiles them from the first one forwards, as it reaches them. Each kernel is claimed by
whoever starts it first (an atomic `mkdir` in a folder the two share), so they meet in the middle:
when this process reaches a kernel the child has claimed, it waits for the child to report it done
(one line on the child's stdout), then loads it from the cache; it never waits for more than the one
kernel the child is compiling, since every later one was claimed earlier.

When. One child, started at the command line's entry (`vascfem mesh|demo|remesh`, before the heavy
imports: about 3 CPU s that the child then spends compiling) or when a pipeline run starts, if the
cache looks cold, at least two cores are ours (`os.sched_getaffinity`), and `VASCFEM_WARMUP` is not
0. The load average is not asked: right after `pip install` it is about 1 on an idle machine, and the
warm-up of the previous version, which started a child per idle core by it, never started one there.
"Looks cold" is the cheap test, with no numba import: some recorded kernel has no index file in
numba's cache folder that is at least as new as its source. The child then tests exactly (numba
keys the cache on the source's SHA-256) and, finding a kernel cached, marks its index file fresh so
that a reinstall of the same sources does not start a child on every run.

Measured (benchmarks/README.md, "Third session", idle 2 cores, before the wheel shipped the cache):
the first demo after an install cost 12.0-12.7 s more than a warm one, against 20.4 s without the
child; the whole process tree paid about 2 CPU s more (the child's imports, helpers both compile).

`VASCFEM_JIT_TRACE=FILE` writes, at exit, what happened (`trace()`): when the child started and
finished, its CPU s, the kernels each process compiled or loaded, and the seconds spent waiting.
"""

from __future__ import annotations

import atexit
import hashlib
import importlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1]
"""The vascfem package this warm-up belongs to (its parent is on the child's path)."""

RECORD = "vascfem.base.kernel_signatures"
"""The module whose SIGNATURES the warm-up compiles (vascfem.base.jit.write_record writes it)."""

COMMANDS = ("mesh", "demo", "remesh")
"""The subcommands that run the remesher (most of the recorded kernels): the CLI starts the child for these."""

ENTRIES: list[tuple[str, tuple, float, bool]] = []
"""(kernel, argument types, CPU s, loaded from the cache) of every compilation started from Python
(not from another kernel's typing) in this process, in order; a cache hit counts with its load time.
vascfem.base.jit appends to it; its record and the trace read it."""

STATE: dict = {"child": None, "claims": None, "mine": set(), "done": {}, "waits": {}, "start": None, "end": None,
               "child_cpu": None, "reason": "not asked"}
"""This process's warm-up: the child (Popen), the claims folder, the kernels this process claimed, kernel ->
(time, child CPU s) reported done, kernel -> seconds waited, the child's start and end times (time.time()),
its last reported CPU s, and why a child was or was not started."""


def usable_cores() -> int:
    """Return the number of cores this process may run on (its affinity mask, else the core count)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # macOS, Windows
        return os.cpu_count() or 1


def _cache_folder(source: Path) -> Path:
    """Return the folder numba caches the kernels of `source` in (numba.core.caching's locators, in
    their order: NUMBA_CACHE_DIR, `__pycache__` beside the source if writable, the user-wide cache)."""
    parent = source.parent
    subpath = f"{parent.name}_{hashlib.sha1(str(parent).encode()).hexdigest()}"
    if os.environ.get("NUMBA_CACHE_DIR"):
        return Path(os.environ["NUMBA_CACHE_DIR"]) / subpath
    tree = parent / "__pycache__"
    if os.access(tree if tree.is_dir() else parent, os.W_OK):
        return tree
    user = Path.home() / "Library" / "Caches" if sys.platform == "darwin" else \
        Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return user / "numba" / subpath


def looks_cold() -> bool:
    """Return whether some recorded kernel has no index file in numba's cache at least as new as its source
    (a kernel the record names but its module no longer defines does not count: no run compiles it)."""
    version = f"py{sys.version_info[0]}{sys.version_info[1]}{getattr(sys, 'abiflags', '')}"
    for name, _, _ in importlib.import_module(RECORD).SIGNATURES:
        module, _, func = name.rpartition(".")
        source = PACKAGE.parent / f"{module.replace('.', '/')}.py"
        try:
            fresh = source.stat().st_mtime
        except OSError:  # a renamed module: the record is stale, the child would skip it too
            continue
        indexes = _cache_folder(source).glob(f"{source.stem}.{func}-*.{version}.nbi")
        if not any(index.stat().st_mtime >= fresh for index in indexes) and f"def {func}(" in source.read_text():
            return True
    return False


def start(command: str | None = None) -> bool:
    """Start the warm-up child if none was asked for yet in this process and the rules above allow it
    (`command`: the CLI's subcommand, None from the library); return whether a child runs now."""
    if STATE["reason"] != "not asked":
        return STATE["child"] is not None
    if command is not None and command not in COMMANDS:
        STATE["reason"] = f"command {command!r} does not remesh"
    elif os.environ.get("VASCFEM_WARMUP", "1") == "0":
        STATE["reason"] = "VASCFEM_WARMUP=0"
    elif os.environ.get("NUMBA_DISABLE_JIT", "0") not in ("", "0"):
        STATE["reason"] = "NUMBA_DISABLE_JIT"
    elif usable_cores() < 2:
        STATE["reason"] = "one core"
    elif not looks_cold():
        STATE["reason"] = "cache warm"
    else:
        STATE["claims"] = Path(tempfile.mkdtemp(prefix="vascfem-warmup-"))
        STATE["child"] = subprocess.Popen(child_command(str(STATE["claims"]), RECORD), env=child_env(),
                                          stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        STATE["start"], STATE["reason"] = time.time(), "cache cold"
    atexit.register(_finish)
    return STATE["child"] is not None


def child_command(*args: str) -> list[str]:
    """Return the child's command line: `python -P -m vascfem.base.jit ARGS`. -P keeps the working folder off
    its path: from inside a source checkout, `-m` would import that tree and warm its cache, not ours."""
    return [sys.executable, "-P", "-m", "vascfem.base.jit", *args]


def child_env() -> dict[str, str]:
    """Return the child's environment: ours, with the folder this vascfem was imported from first on
    PYTHONPATH, so the child compiles into the cache of the package the parent runs."""
    home = str(PACKAGE.parent)
    return {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (home, os.environ.get("PYTHONPATH")) if p)}


def claim(name: str, claims: Path | None = None) -> bool:
    """Return True if kernel `name` is now claimed by the caller, False if the other process had it
    (`claims`: the folder; this process's warm-up's by default)."""
    folder = claims or STATE["claims"]
    if folder is None:
        return True
    try:
        os.mkdir(folder / name)
    except FileExistsError:
        return False
    except OSError:  # the folder is gone (the warm-up ended): compile it here
        return True
    return True


def before_compile(name: str) -> None:
    """Claim kernel `name` for this process, or wait until the child has compiled it (it is then in the cache).
    A kernel this process claimed before (compiled here for other argument types) is its own: no wait (the
    child skips a claimed kernel and never reports it, so the wait lasted until the child's end: 130 s of a
    first demo at load 10, its check stage waiting on the second signature of `_crossing_pairs`)."""
    if STATE["child"] is None or name in STATE["mine"]:
        return
    if claim(name):
        STATE["mine"].add(name)
        return
    start = time.perf_counter()
    while name not in STATE["done"] and _read_report():
        pass
    STATE["waits"][name] = time.perf_counter() - start


def _read_report() -> bool:
    """Read the child's next line (`done KERNEL CPU TIME` or `end CPU TIME`, vascfem.base.jit.main); return
    False when it has exited."""
    line = STATE["child"].stdout.readline()
    words = line.split()
    if len(words) == 4 and words[0] == "done":
        STATE["done"][words[1]] = (float(words[3]), float(words[2]))
        STATE["child_cpu"] = float(words[2])
        return True
    if len(words) == 3 and words[0] == "end":
        STATE["child_cpu"], STATE["end"] = float(words[1]), float(words[2])
    elif line:  # not ours (a library's print): skip it
        return True
    STATE["child"].wait()
    return False


def _finish() -> None:
    """At exit: collect the child's reports if it has finished, else stop it (numba writes each cache
    file whole, so none is torn), remove the claims folder and write the trace if asked."""
    child = STATE["child"]
    if child is not None and child.returncode is None:
        if child.poll() is None:
            child.terminate()
            STATE["end"] = time.time()
            STATE["reason"] += "; stopped at exit"
        while _read_report():
            pass
    if STATE["claims"] is not None:
        shutil.rmtree(STATE["claims"], ignore_errors=True)
    if os.environ.get("VASCFEM_JIT_TRACE"):
        Path(os.environ["VASCFEM_JIT_TRACE"]).write_text(json.dumps(trace(), indent=1))


def trace() -> dict:
    """Return this process's warm-up and compilations: times are time.time() seconds, CPU in CPU s."""
    return {"reason": STATE["reason"], "child_start": STATE["start"], "child_end": STATE["end"],
            "child_cpu": STATE["child_cpu"], "child_done": STATE["done"], "waits": STATE["waits"],
            "main_cpu": time.process_time(), "now": time.time(),
            "main_entries": [[name, seconds, "loaded" if loaded else "compiled"]
                             for name, _, seconds, loaded in ENTRIES]}
