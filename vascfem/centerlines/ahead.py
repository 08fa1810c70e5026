"""Centerlines computed ahead: a forked child computes them from the surface as read, while this process runs
the check and the ends stage; the centerlines stage takes them when its capped surface and openings are the
ones the child computed, and computes them itself otherwise.

Why. The centerlines (`vascfem.centerlines.compute`, 0.9 s on cerebral_arteries' 41k points) wait for the
check (0.55 s), the ends stage (0.4 s) and the openings and caps (0.1 s), although on most surfaces the
check repairs nothing and the ends stage changes nothing (T0 is already open and planar). Most of their time
is TetGen's Delaunay, which holds the GIL (MeshPy), so a thread would not run beside those stages; a forked
child does, on the other core. When the check does change the surface (`Ahead.for_surface`: it reoriented or
removed triangles), the child is stopped and another started from T0 as checked, beside the ends stage.

Bit for bit. The child runs the pipeline's own calls (`find_openings`, `assign_caps`, `cap_openings`,
`compute_centerlines`) on the same arrays in a copy of this process, so its centerlines are the ones this
process would compute from the same capped surface and openings. `take` uses them only when the SHA-256 of
the capped surface (points, triangles, ids) and of every field of every opening equals the child's (`digest`);
when the ends stage cut or opened an end, or the child failed, this process computes them as before (and
raises what compute_centerlines raises). The openings and the capped surface (with the cap stage's warnings)
come from the child too when the ends stage left T0 as the child had it (`Ahead.caps`: the same points,
triangles and point data), so that they are not computed twice. The kernels the child compiled or loaded
count as this run's (`vascfem.base.warmup.ENTRIES`: the record the wheel's cache is built from lists them).

When. Linux (os.fork; macOS's fork is unsafe with its system libraries, Windows has none), in the main
thread (a fork from a worker thread of a host such as Dask could copy a lock that another thread holds),
with at least two usable cores, and `VASCFEM_AHEAD` not 0; unless it is 1, only when a core is idle at the
fork (`idle_core`): on a machine busy with others' work the child only shares this process's CPU time (Linux
schedules a session's processes as one group), and costs its own overhead. A child that has not answered within
`WAIT_SECONDS` is stopped and the centerlines computed here. The child's steps call no parallel numba kernel
(numba's OpenMP layer aborts a forked child that starts a parallel region after its parent did).
"""

from __future__ import annotations

import hashlib
import os
import pickle
import select
import signal
import sys
import threading
import time
import warnings
import weakref
from dataclasses import fields
from pathlib import Path

import numpy as np

from vascfem.base.warmup import ENTRIES, STATE, usable_cores
from vascfem.model import Opening, Surface

WAIT_SECONDS = 120.0
"""Longest wait for the child's answer (it takes about 1 s on 41k points; a child stuck on a lock copied by
the fork must not stop the run)."""


def digest(capped: Surface, openings: list[Opening]) -> str:
    """Return the SHA-256 of what compute_centerlines reads: the capped surface's points, triangles and ids,
    and every field of every opening."""
    h = hashlib.sha256()
    for a in (capped.points, capped.triangles, capped.ids):
        a = np.ascontiguousarray(a)
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
    for o in openings:
        for f in fields(o):
            value = getattr(o, f.name)
            h.update(np.ascontiguousarray(value).tobytes() if isinstance(value, np.ndarray) else repr(value).encode())
    return h.hexdigest()


def enabled() -> bool:
    """Return whether a child may be forked here (module docstring, "When"; the load aside)."""
    return (sys.platform.startswith("linux") and hasattr(os, "fork") and os.environ.get("VASCFEM_AHEAD", "1") != "0"
            and threading.current_thread() is threading.main_thread() and usable_cores() >= 2)


IDLE_SAMPLES, IDLE_SAMPLE_GAP = 5, 0.002
"""Reads of the runnable count (`idle_core`) and the seconds between them."""


def idle_core() -> bool:
    """Return whether fewer threads are runnable than this process may use cores (/proc/loadavg's fourth
    field, this thread included: not the load average, which still counts the run that just ended) at one of
    `IDLE_SAMPLES` reads `IDLE_SAMPLE_GAP` s apart, or VASCFEM_AHEAD=1 asks for the child whatever the load.
    One read was not enough: an idle machine showed a second runnable thread (a kernel thread, a process
    starting) at 1 read in 20, and that run computed its centerlines after the ends stage (1.2 s on
    cerebral_arteries' defaults). A machine that others keep busy shows it at every read (≈ 8 ms)."""
    if os.environ.get("VASCFEM_AHEAD") == "1":
        return True
    cores = usable_cores()
    for k in range(IDLE_SAMPLES):
        try:
            runnable = int(Path("/proc/loadavg").read_text().split()[3].split("/")[0])
        except (OSError, ValueError, IndexError):
            return True
        if runnable < cores:
            return True
        if k + 1 < IDLE_SAMPLES:
            time.sleep(IDLE_SAMPLE_GAP)
    return False


class Ahead:
    """A forked child computing the openings, caps and centerlines of a surface (`start`): `caps` and `take` read
    its two answers, in that order."""

    def __init__(self, pid: int, fd: int, surface: Surface):
        self.pid, self.fd, self.surface = pid, fd, surface
        self.seconds: float | None = None
        """The child's wall seconds from its start to its answer (openings, caps and centerlines), once taken."""
        self._caps = _UNREAD
        self._reap = weakref.finalize(self, _reap, pid, fd)

    def for_surface(self, surface: Surface, inlet: int | None) -> Ahead | None:
        """Return this child if it started from `surface` (`same_surface`), else stop it and return a child
        started from `surface` (the check repaired what this one started from)."""
        if same_surface(self.surface, surface):
            return self
        self._reap()
        return start(surface, inlet)

    def __reduce__(self):  # a pickled or copied model carries no child: its centerlines are computed
        return _nothing, ()

    def caps(self, reference: Surface) -> tuple[list[Opening], Surface, list[str]] | None:
        """Return (openings, capped surface, the cap stage's warnings) as the child computed them, if it started
        from `reference` (`same_surface`: the ends stage left T0 as it was), else None, and then the child is
        stopped unread (its centerlines are of another T0, and it answers only once they are computed)."""
        if self._caps is _UNREAD:
            if not same_surface(self.surface, reference):
                self._caps = None
                self._reap()
                return None
            self._caps = self._answer()
        return self._caps if self._caps is not None and same_surface(self.surface, reference) else None

    def take(self, capped: Surface, openings: list[Opening]):
        """Return the child's centerlines if it computed them from this capped surface and these openings,
        else None; the child is finished either way."""
        try:
            if self._caps is _UNREAD:
                self._caps = self._answer()
            answer = self._answer() if self._caps is not None else None
        finally:
            self._reap()
        if answer is None or answer[0] != digest(capped, openings):
            return None
        self.seconds = answer[3]
        known = {(name, args) for name, args, _, _ in ENTRIES}  # the child's compilations count as this run's
        ENTRIES.extend(entry for entry in answer[2] if entry[:2] not in known)
        return answer[1]

    def _answer(self):
        """Return the child's next answer, None when it failed, died or did not answer within WAIT_SECONDS."""
        try:
            head = self._read(8)
            body = head and self._read(int.from_bytes(head, "little"))
            return pickle.loads(body) if body else None
        except Exception:  # a torn answer: compute here
            return None

    def _read(self, n: int) -> bytes | None:
        data = bytearray()
        while len(data) < n:
            if not select.select([self.fd], [], [], WAIT_SECONDS)[0]:
                return None
            chunk = os.read(self.fd, n - len(data))
            if not chunk:
                return None
            data += chunk
        return bytes(data)


_UNREAD = object()


def same_surface(a: Surface, b: Surface) -> bool:
    """Return whether a and b have equal points, triangles and point data (what the openings and caps read)."""
    return (np.array_equal(a.points, b.points) and np.array_equal(a.triangles, b.triangles)
            and a.point_data.keys() == b.point_data.keys()
            and all(np.array_equal(a.point_data[k], b.point_data[k]) for k in a.point_data))


def start(surface: Surface, inlet: int | None) -> Ahead | None:
    """Fork a child that computes the centerlines of `surface` opened at its openings (the inlet by `inlet`)
    and capped, as the openings, cap and centerlines stages would if the ends stage left it as it is; return
    it, or None when no child may be forked (`enabled`) or no core is idle (`idle_core`)."""
    if not (enabled() and idle_core()):
        return None
    import vascfem.centerlines.compute  # noqa: F401  imported here: the child imports nothing (see `_child`)
    import vascfem.surface.capping  # noqa: F401
    import vascfem.surface.openings  # noqa: F401

    parent, prctl = os.getpid(), _libc_prctl()
    read, write = os.pipe()
    with warnings.catch_warnings():  # Python >= 3.12 warns of forking with threads: ours are idle pool threads
        warnings.simplefilter("ignore", DeprecationWarning)
        pid = os.fork()
    if pid == 0:  # the child: answer, then leave without the parent's atexit handlers or buffered output
        try:
            os.close(read)
            _child(parent, prctl)
            _answer(surface, inlet, write)
        finally:
            os._exit(0)
    os.close(write)
    return Ahead(pid, read, surface)


def _child(parent: int, prctl) -> None:
    """In the child, first: write nothing where the parent writes (stdin, stdout and stderr on /dev/null: the
    parent reports what the steps warn, once, and a caller reading the parent's pipes to their end must not wait
    for the child), end with the parent (Linux's PR_SET_PDEATHSIG: SIGKILL when the parent ends, whichever way:
    os._exit from the --timeout watchdog too, which runs no atexit handler to reap it), and leave at once if the
    parent has ended already. What the child runs was imported before the fork: an import in the child could
    wait forever on a module lock that a thread of the parent, absent from the child, held at the fork."""
    quiet = os.open(os.devnull, os.O_RDWR)
    for fd in (0, 1, 2):
        os.dup2(quiet, fd)
    signal.signal(signal.SIGINT, signal.SIG_DFL)  # Ctrl-C: the parent says it, the child just ends
    signal.signal(signal.SIGALRM, signal.SIG_DFL)
    if prctl is not None:  # else (no prctl in the C library) the parent's atexit handler reaps the child
        prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    if os.getppid() != parent:
        os._exit(0)


PR_SET_PDEATHSIG = 1
"""prctl(2)'s option: the signal the calling process gets when its parent ends."""


def _libc_prctl():
    """Return the C library's prctl, None where there is none."""
    try:
        import ctypes

        return ctypes.CDLL(None, use_errno=True).prctl
    except (ImportError, OSError, AttributeError):
        return None


def _answer(surface: Surface, inlet: int | None, fd: int) -> None:
    """In the child: write two answers to fd, each an 8-byte length and a pickle: (openings, capped surface,
    the cap stage's warnings), then (digest, centerlines, kernel entries, seconds); None for a step that fails
    (and nothing after it).

    Both are written once both are computed: the first (the capped surface, 1-3 MB) does not fit a pipe's
    buffer (64 kB), and written first it stopped the child until the parent read it, at its openings stage:
    the centerlines then started only there (0.7 s later on cerebral_arteries), not beside the check and the
    ends stage. The parent needs the two at stages that follow each other (openings, cap, centerlines)."""
    from vascfem.centerlines.compute import compute_centerlines
    from vascfem.surface.capping import cap_openings
    from vascfem.surface.openings import assign_caps, find_openings

    warnings.simplefilter("ignore")
    STATE["child"] = None  # the warm-up child's reports are the parent's to read: compile here, unclaimed
    compiled, start = len(ENTRIES), time.perf_counter()
    try:  # what the openings and cap stages do (pipeline.find_openings, pipeline.cap)
        said: list[str] = []
        openings = assign_caps(find_openings(surface), inlet=inlet)
        capped = cap_openings(surface, openings, warn=said.append)
    except BaseException:  # the parent computes them itself and reports what goes wrong
        _write(fd, None)
        return
    try:
        centerlines = (digest(capped, openings), compute_centerlines(capped, openings), ENTRIES[compiled:],
                       time.perf_counter() - start)
    except BaseException:
        centerlines = None
    _write(fd, (openings, capped, said))
    _write(fd, centerlines)


def _write(fd: int, answer) -> None:
    body = pickle.dumps(answer, protocol=pickle.HIGHEST_PROTOCOL)
    data = memoryview(len(body).to_bytes(8, "little") + body)
    while len(data):
        data = data[os.write(fd, data):]


def _nothing() -> None:
    return None


def _reap(pid: int, fd: int) -> None:
    """Stop the child if it still runs, collect it and close the pipe."""
    try:
        os.kill(pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    try:
        os.waitpid(pid, 0)
    except ChildProcessError:
        pass
    try:
        os.close(fd)
    except OSError:
        pass
