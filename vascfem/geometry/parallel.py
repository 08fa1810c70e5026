"""Independent queries on every core this process may use: a nogil kernel run over contiguous ranges of
its items in threads (the first range in the calling thread).

For kernels whose items do not interact (a closest point or a ray per query, each written to its own
row), so the result is the same, bit for bit, whatever the split. Below `MIN_ITEMS` items per thread
the thread hand-off (about 0.1 ms) costs more than it saves: one range.
"""

from __future__ import annotations

import os
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Callable, TypeVar

from vascfem.base.warmup import usable_cores

R = TypeVar("R")

MIN_ITEMS = 4096
"""Fewest items a thread is given (a closest-point query costs about 1 µs)."""

_POOL: dict = {}
"""The shared thread pool, made on the first split run (threads: `usable_cores()`)."""

if hasattr(os, "register_at_fork"):  # a forked child has none of the pool's threads: it makes its own
    os.register_at_fork(after_in_child=_POOL.clear)


def ranges(n: int, min_items: int | None = None, threads: int | None = None) -> list[tuple[int, int]]:
    """Return the contiguous ranges (lo, hi) covering 0..n, one per thread, each of at least
    `min_items` items (default `MIN_ITEMS`; one range when n is small or one core is ours)."""
    threads = usable_cores() if threads is None else threads
    k = max(1, min(threads, n // max(MIN_ITEMS if min_items is None else min_items, 1)))
    bounds = [n * i // k for i in range(k + 1)]
    return list(zip(bounds[:-1], bounds[1:]))


def run_ranges(work: Callable[[int, int], R], n: int, min_items: int | None = None) -> list[R]:
    """Return [work(lo, hi) for each of `ranges(n)`] (`run_parts`)."""
    return run_parts(work, ranges(n, min_items))


def run_parts(work: Callable[[int, int], R], parts: list[tuple[int, int]]) -> list[R]:
    """Return [work(lo, hi) for each part], the parts after the first run in the pool's threads (work must
    release the GIL to gain: a numba kernel with nogil=True)."""
    if len(parts) == 1:
        return [work(*parts[0])]
    futures = [_pool().submit(work, lo, hi) for lo, hi in parts[1:]]
    first = work(*parts[0])
    return [first] + [f.result() for f in futures]


def in_background(work: Callable[..., R], *args) -> Future:
    """Return the future of work(*args) run in a pool thread while the caller goes on (for work that releases
    the GIL: a k-d tree's build, a nogil kernel); run here at once when one core is ours."""
    if usable_cores() < 2:
        done: Future = Future()
        done.set_result(work(*args))
        return done
    return _pool().submit(work, *args)


def _pool() -> ThreadPoolExecutor:
    if "pool" not in _POOL:
        _POOL["pool"] = ThreadPoolExecutor(usable_cores(), thread_name_prefix="vascfem-query")
    return _POOL["pool"]
