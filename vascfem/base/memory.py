"""The peak resident memory of this process over a span of work (a stage, a write).

Linux keeps the peak resident set of a process (`VmHWM` in /proc/self/status) and resets it when
"5" is written to /proc/self/clear_refs; a span resets it at its start and reads it at its end, so
each stage's figure is its own peak, not the run's so far. Elsewhere (no /proc) the figures are None.
"""

from __future__ import annotations

import resource
import time
from contextlib import contextmanager
from pathlib import Path

_STATUS, _CLEAR = Path("/proc/self/status"), Path("/proc/self/clear_refs")


def reset_peak() -> None:
    """Start a new peak at the current resident set (no-op where the kernel does not offer it)."""
    try:
        _CLEAR.write_text("5")
    except OSError:
        pass


def peak_mb() -> float | None:
    """Return the peak resident set in MB since the last `reset_peak` (None where unknown)."""
    try:
        for line in _STATUS.read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return None


def children_peak_mb() -> float:
    """Return the largest peak resident set in MB of the finished child processes (getrusage)."""
    return resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024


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
