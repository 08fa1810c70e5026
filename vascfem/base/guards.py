"""Resource guards: refuse a run whose mesh would not fit in memory before any heavy work, and stop
a whole run at a time limit.

The cell budget: a run of `vascfem mesh` peaks at about 2 KB of memory per volume cell above its
~250 MB of libraries on a small mesh (carotid, 110k quadratic cells: 486 MB resident) and at 0.2-0.3 KB
per cell at scale (cerebral_arteries, issue 33: R_el 0.15 1.3 GB for 4.5 M cells, R_el 0.1 3.0 GB for
15.0 M cells in the main process, at most 1.6 + 2.4 GB with the core mesher's child beside it: 0.29
KB per cell of the sizing stage's 13.6 M estimate); BYTES_PER_CELL doubles that for headroom, and the
default budget is the machine's physical memory over it (a 16 GB laptop: 26 M cells).
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time
from contextlib import contextmanager

from vascfem.errors import BadInputError, MeshingError
from vascfem.options import Param, ParamGroup

PARAMS = ParamGroup("guards", "Resource guards", (
    Param("max_cells", int, None, "refuse, before remeshing, a run whose sizing field asks for more volume cells",
          low=1, none="from the machine's memory"),
    Param("timeout", float, None, "seconds for the whole run; then exit 3 with nothing written", low=0,
          low_open=True, none="no limit"),
))
"""Read by `vascfem.pipeline` (the cell budget after the sizing stage, the time limit around the run)."""

BYTES_PER_CELL = 640
"""Memory allowed per volume cell when the budget comes from the machine's memory."""


def default_max_cells() -> int:
    """Return the default cell budget: physical memory / BYTES_PER_CELL (10 million if unknown)."""
    try:
        memory = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return 10_000_000
    return max(int(memory // BYTES_PER_CELL), 1)


def check_cell_budget(estimate: int, max_cells: int | None) -> None:
    """Raise BadInputError when the estimated cell count exceeds max_cells (None: the default budget)."""
    limit = default_max_cells() if max_cells is None else int(max_cells)
    if estimate > limit:
        origin = "--max-cells" if max_cells is not None else "the default --max-cells (from this machine's memory)"
        raise BadInputError(
            f"the sizing field asks for about {estimate:,} volume cells, more than {origin} allows ({limit:,}); "
            "coarsen the mesh (a larger --rel or --edge-length, a --min-edge, fewer --boundary-layer sublayers) "
            "or raise --max-cells if the machine has the memory")


_active_deadline: list[tuple[float, object]] = []
"""The running limit: (deadline on time.monotonic, the function that raises its error)."""


HARD_STOP_GRACE = 10.0
"""Seconds past the limit after which a `hard` limit ends the process (the body is stuck in C code)."""


@contextmanager
def time_limit(seconds: float | None, what: str = "the run", hard: bool = False):
    """Run the body under a wall-clock limit: MeshingError (exit 3) when it is exceeded.

    SIGALRM, so only in the main thread (elsewhere, e.g. a Dask worker thread, the body runs
    unlimited; batch runs each case in its own process, under its own timeout). Nested limits keep
    the outer deadline. A signal handler runs only between Python bytecodes, so a call stuck in a
    library (gmsh looping on a polygon) is not interrupted: with `hard` (the command line) a
    watchdog thread then prints the error line and exits with code 3 HARD_STOP_GRACE s later; the
    outputs are kill-safe (vascfem.base.atomic), so nothing partial is left.
    """
    if not seconds or _active_deadline or threading.current_thread() is not threading.main_thread():
        yield
        return
    start = time.monotonic()

    def expired(signum=None, frame=None):
        raise MeshingError(f"{what} did not finish within --timeout {seconds:g} s (stopped after "
                           f"{time.monotonic() - start:.0f} s, nothing written); raise --timeout or coarsen "
                           "the mesh (a larger --rel)")

    def stuck():
        sys.stderr.write(f"vascfem: error: {what} did not finish within --timeout {seconds:g} s and was stopped "
                         "inside a library call (nothing written); raise --timeout or check the surface with "
                         "`vascfem info`\n")
        sys.stderr.flush()
        os._exit(MeshingError.exit_code)

    watchdog = threading.Timer(seconds + HARD_STOP_GRACE, stuck)
    watchdog.daemon = True
    previous = signal.signal(signal.SIGALRM, expired)
    _active_deadline.append((start + seconds, expired))
    signal.setitimer(signal.ITIMER_REAL, float(seconds))
    if hard:
        watchdog.start()
    try:
        yield
    finally:
        watchdog.cancel()
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, previous)
        _active_deadline.pop()


def check_deadline() -> None:
    """Raise the running time limit's MeshingError when its deadline has passed. The signal's own
    raise is lost when it lands inside a library's Python callback (gmsh's size callback: ctypes
    prints and drops it), so the pipeline also checks between stages and before writing."""
    if _active_deadline and time.monotonic() > _active_deadline[0][0]:
        _active_deadline[0][1]()
