"""The peak resident memory of this process over a span of work (a stage, a write).

Linux keeps the peak resident set of a process (`VmHWM` in /proc/self/status). By default a span
reads it at its end: the peak of the run so far. With VASCFEM_PEAK_PER_SPAN=1 (the benchmarks) a
span also resets it at its start (writing "5" to /proc/self/clear_refs), so each stage's figure is
its own peak; then the kernel's own account of the process's peak (getrusage, GNU time's %M) only
covers the last span, which is why it is not the default. Elsewhere (no /proc) the figures are None.
"""

from __future__ import annotations

import os
import time
from contextlib import contextmanager
from pathlib import Path

_STATUS, _CLEAR = Path("/proc/self/status"), Path("/proc/self/clear_refs")


def reset_peak() -> None:
    """Start a new peak at the current resident set when VASCFEM_PEAK_PER_SPAN=1 (no-op otherwise, or where
    the kernel does not offer it)."""
    if os.environ.get("VASCFEM_PEAK_PER_SPAN") != "1":
        return
    try:
        _CLEAR.write_text("5")
    except OSError:
        pass


def peak_mb() -> float | None:
    """Return the peak resident set in MB since the start or the last effective `reset_peak` (None where unknown)."""
    try:
        for line in _STATUS.read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return None


CHILD_PEAKS: list[float] = []
"""The own peak resident set (MB) of each child process run so far that reported it (`record_child_peak`)."""


def record_child_peak(mb: float | None) -> None:
    """Keep a child process's own peak (MB, read by the child itself: `peak_mb()` at its end)."""
    if mb is not None:
        CHILD_PEAKS.append(float(mb))


def children_peak_mb(since: int = 0) -> float | None:
    """Return the largest own peak resident set in MB of the child processes that reported one (the core
    mesher's: `vascfem.volume.child`) since the `since`-th report (len(CHILD_PEAKS) when a run began), None
    when none did.

    Not getrusage's RUSAGE_CHILDREN: Linux counts in a child's maxrss the parent's peak at the time it
    spawned it (a child that runs `pass`, spawned by a process holding 1 GB, reports 1 GB)."""
    return max(CHILD_PEAKS[since:], default=None)


@contextmanager
def span():
    """Yield a dict that gets the span's `seconds` and `peak_mb` (this process) when it ends."""
    record: dict = {}
    reset_peak()
    t0 = time.perf_counter()
    try:
        yield record
    finally:
        record.update(seconds=time.perf_counter() - t0, peak_mb=peak_mb())
