"""The centerlines computed ahead by a forked child (vascfem.centerlines.ahead) are the ones the centerlines stage
computes itself, and are taken only for the very capped surface and openings the child started from."""

import os
import pickle
from pathlib import Path

import numpy as np
import pytest

from test_remesh import capped_cylinder
from vascfem.centerlines import ahead
from vascfem.centerlines.compute import compute_centerlines
from vascfem.model import Surface
from vascfem.pipeline import run_pipeline
from vascfem.surface.capping import cap_openings
from vascfem.surface.openings import assign_caps, find_openings

pytestmark = pytest.mark.skipif(not ahead.enabled(), reason="no fork here (not Linux, one core, or VASCFEM_AHEAD=0)")


@pytest.fixture(autouse=True)
def whatever_the_load(monkeypatch):
    """The tests fork on a busy machine too (VASCFEM_AHEAD=1)."""
    monkeypatch.setenv("VASCFEM_AHEAD", "1")


def same_centerlines(a, b) -> bool:
    return (np.array_equal(a.points, b.points) and np.array_equal(a.radius, b.radius) and len(a.lines) == len(b.lines)
            and all(np.array_equal(x, y) for x, y in zip(a.lines, b.lines)))


def open_tube() -> Surface:
    """A capped cylinder with its caps removed: T0 of a straight vessel, open at both ends."""
    s = capped_cylinder()
    wall = s.triangles[s.ids == 1]
    used = np.unique(wall)
    at = np.full(s.n_points, -1)
    at[used] = np.arange(len(used))
    return Surface(s.points[used], at[wall], np.ones(len(wall), dtype=np.int32))


def capped_at_openings(surface):
    openings = assign_caps(find_openings(surface))
    return cap_openings(surface, openings), openings


@pytest.mark.parametrize("model, taken", [("cerebral_aneurysm", True), ("carotid_bifurcation", True),
                                          ("ica_tube", True), ("abdominal_aorta_capped", False)])
def test_the_stage_gives_the_centerlines_it_computes_itself(data_dir, monkeypatch, model, taken):
    """A surface the check leaves as it is (the child started from the file's is taken), one whose triangles it
    reorients (the child started again from T0 as checked), and a closed one (the ends stage opens it: computed
    here)."""
    path = data_dir / f"{model}.stl"
    scale = 1.0 if model.startswith(("abdominal", "ica")) else 1000.0
    monkeypatch.setenv("VASCFEM_AHEAD", "0")
    plain = run_pipeline(path, until="centerlines", scale=scale)
    monkeypatch.setenv("VASCFEM_AHEAD", "1")
    fast = run_pipeline(path, until="centerlines", scale=scale)
    assert plain.log[-1].counts["ahead"] is False
    assert fast.log[-1].counts["ahead"] is taken
    assert (fast.log[-1].counts.get("ahead_seconds", 0) > 0) is taken
    assert fast.ahead is None
    assert same_centerlines(plain.centerlines, fast.centerlines)
    assert ahead.digest(plain.capped, plain.openings) == ahead.digest(fast.capped, fast.openings)
    assert ahead.same_surface(plain.capped, fast.capped) and np.array_equal(plain.capped.ids, fast.capped.ids)
    assert plain.warnings == fast.warnings


def test_the_child_computes_the_centerlines_before_the_parent_reads_anything(data_dir):
    """The child's first answer (the capped surface) does not fit the pipe: written before the centerlines were
    computed, it stopped the child until the parent's openings stage read it. The child must have computed them
    when it first waits on the pipe (its wait channel pipe_write): its own seconds end before that moment."""
    import time

    from vascfem.surface.io import read_surface

    surface = read_surface(data_dir / "ica_tube.stl")
    start = time.perf_counter()
    child = ahead.start(surface, None)
    wchan = Path(f"/proc/{child.pid}/wchan")
    while "pipe_write" not in wchan.read_text():
        assert time.perf_counter() - start < 120, "the child never waited to write its answer"
        time.sleep(0.01)
    blocked = time.perf_counter() - start
    capped, openings = capped_at_openings(surface)
    assert child.take(capped, openings) is not None
    assert 0 < child.seconds < blocked


def test_the_answer_is_taken_only_for_the_surface_it_was_computed_from():
    surface = open_tube()
    capped, openings = capped_at_openings(surface)
    own = compute_centerlines(capped, openings)
    child = ahead.start(surface, None)
    assert same_centerlines(child.take(capped, openings), own)
    moved = Surface(capped.points.copy(), capped.triangles, capped.ids)
    moved.points[0, 0] += 1e-12
    assert ahead.start(surface, None).take(moved, openings) is None
    swapped = [o for o in openings]
    swapped[0], swapped[1] = swapped[1], swapped[0]
    assert ahead.start(surface, None).take(capped, swapped) is None


def test_the_openings_and_caps_are_the_childs_only_for_the_surface_it_started_from():
    surface = open_tube()
    capped, openings = capped_at_openings(surface)
    child = ahead.start(surface, None)
    openings_, capped_, said = child.caps(Surface(surface.points.copy(), surface.triangles.copy(), surface.ids))
    assert ahead.digest(capped_, openings_) == ahead.digest(capped, openings) and said == []
    moved = Surface(surface.points.copy(), surface.triangles, surface.ids)
    moved.points[0, 0] += 1e-12
    assert child.caps(moved) is None
    assert same_centerlines(child.take(capped_, openings_), compute_centerlines(capped, openings))


def test_a_child_started_from_another_t0_is_stopped_unread(monkeypatch):
    """When the ends stage changed T0, the child's answers are of no use: its openings stage stops it rather than
    wait for centerlines (here they would never come) it cannot take."""
    import time

    from vascfem.centerlines import compute

    monkeypatch.setattr(compute, "compute_centerlines", lambda *args: time.sleep(600))
    monkeypatch.setattr(ahead, "WAIT_SECONDS", 5.0)  # were it read, the wait would end here
    surface = open_tube()
    child = ahead.start(surface, None)
    moved = Surface(surface.points.copy(), surface.triangles, surface.ids)
    moved.points[0, 0] += 1e-12
    assert child.caps(moved) is None
    with pytest.raises(ChildProcessError):  # stopped and collected already, not left sleeping
        os.waitpid(child.pid, os.WNOHANG)
    assert child.take(*capped_at_openings(moved)) is None


def test_a_child_that_fails_gives_no_answer():
    closed = capped_cylinder()  # no opening: find_openings gives none, compute_centerlines refuses
    child = ahead.start(Surface(closed.points, closed.triangles, np.ones(closed.n_triangles, dtype=np.int32)), None)
    assert child.take(closed, []) is None
    torn = ahead.start(open_tube(), None)
    os.close(torn.fd)  # the answer cannot be read: computed here
    torn.fd = os.open(os.devnull, os.O_RDONLY)
    assert torn.caps(torn.surface) is None and torn.take(*capped_at_openings(torn.surface)) is None


def test_an_abandoned_child_is_stopped_and_a_pickled_one_is_none():
    child = ahead.start(open_tube(), None)
    pid = child.pid
    assert pickle.loads(pickle.dumps(child)) is None
    del child  # its finalizer stops and collects it
    with pytest.raises(ChildProcessError):
        os.waitpid(pid, 0)


def test_a_child_is_kept_for_its_own_surface_and_replaced_for_another():
    surface = open_tube()
    child = ahead.start(surface, None)
    copy = Surface(surface.points.copy(), surface.triangles.copy(), surface.ids)
    assert child.for_surface(copy, None) is child
    flipped = Surface(surface.points, surface.triangles[:, ::-1].copy(), surface.ids)
    other = ahead.start(surface, None).for_surface(flipped, None)
    assert other is not None and other.surface is flipped
    capped, openings = capped_at_openings(flipped)
    assert same_centerlines(other.take(capped, openings), compute_centerlines(capped, openings))


def test_the_kernels_the_child_compiled_or_loaded_count_as_this_runs(monkeypatch):
    """The record the wheel's numba cache is built from (warmup.ENTRIES) must name the kernels the child met
    although this process never called them; one this process met too is named once."""
    from vascfem.base import warmup
    from vascfem.centerlines import compute

    plain = compute.compute_centerlines

    def compiling(capped, openings):  # in the child: as if the centerlines compiled two kernels
        warmup.ENTRIES.extend([("here.both", (), 0.1, False), ("child.only", (), 0.5, False)])
        return plain(capped, openings)

    monkeypatch.setattr(warmup, "ENTRIES", [("here.both", (), 0.1, False)])
    monkeypatch.setattr(ahead, "ENTRIES", warmup.ENTRIES)
    monkeypatch.setattr(compute, "compute_centerlines", compiling)
    surface = open_tube()
    capped, openings = capped_at_openings(surface)
    assert ahead.start(surface, None).take(capped, openings) is not None
    assert [name for name, _, _, _ in warmup.ENTRIES] == ["here.both", "child.only"]


def test_a_child_forked_after_a_parallel_kernel_still_answers():
    """numba's OpenMP layer aborts a forked child that starts a parallel region after its parent did: the child's
    steps must start none."""
    import numba

    @numba.njit(parallel=True)
    def total(a):
        s = 0.0
        for i in numba.prange(len(a)):
            s += a[i]
        return s

    assert total(np.ones(100000)) == 100000.0
    surface = open_tube()
    capped, openings = capped_at_openings(surface)
    assert ahead.start(surface, None).take(capped, openings) is not None


def test_without_an_idle_core_no_child_is_forked_unless_asked(monkeypatch, tmp_path):
    loadavg = tmp_path / "loadavg"
    real = Path

    monkeypatch.setattr(ahead, "usable_cores", lambda: 2)
    monkeypatch.setattr(ahead, "Path", lambda name: loadavg if name == "/proc/loadavg" else real(name))
    monkeypatch.delenv("VASCFEM_AHEAD")
    loadavg.write_text("0.90 1.20 1.50 2/192 21880\n")  # another thread runs beside this one
    assert not ahead.idle_core() and ahead.start(open_tube(), None) is None
    loadavg.write_text("1.90 1.20 1.50 1/192 21880\n")  # only this one: the load average does not matter
    assert ahead.idle_core()
    monkeypatch.setenv("VASCFEM_AHEAD", "1")
    loadavg.write_text("9.00 9.00 9.00 9/192 21880\n")
    assert ahead.idle_core()
    monkeypatch.setenv("VASCFEM_AHEAD", "0")
    assert ahead.start(open_tube(), None) is None


def test_a_core_busy_at_one_read_only_still_counts_as_idle(monkeypatch):
    """A thread runnable for a moment (a kernel thread, a process starting) must not cost the run its child:
    idle when one of the reads finds a core free, busy only when every read finds none."""
    reads = []

    class LoadAvg:
        def __init__(self, name):
            assert name == "/proc/loadavg"

        def read_text(self):
            reads.append(1)
            return script[min(len(reads), len(script)) - 1]

    monkeypatch.setattr(ahead, "usable_cores", lambda: 2)
    monkeypatch.setattr(ahead, "Path", LoadAvg)
    monkeypatch.delenv("VASCFEM_AHEAD")
    script = ["0.5 0.5 0.5 2/130 1\n", "0.5 0.5 0.5 1/130 1\n"]
    assert ahead.idle_core() and len(reads) == 2
    reads.clear()
    script = ["3.0 3.0 3.0 3/130 1\n"]
    assert not ahead.idle_core() and len(reads) == ahead.IDLE_SAMPLES


def test_no_child_for_a_run_that_stops_before_the_centerlines_or_reads_them(data_dir, tmp_path):
    path = data_dir / "ica_tube.stl"
    assert run_pipeline(path, until="cap").ahead is None
    constant = run_pipeline(path, until="centerlines", sizing="constant", edge_length=1.0)
    assert constant.ahead is None and constant.centerlines is None


def test_a_child_ends_with_its_parent_and_writes_nothing(tmp_path):
    """The --timeout watchdog ends the process with os._exit(3), which runs no atexit handler to reap the child:
    the child still ends with it (PR_SET_PDEATHSIG), and it writes nothing to the parent's stdout and stderr, so a
    caller reading them to their end does not wait for it. Here the child's centerlines never finish."""
    import subprocess
    import sys
    import time

    script = tmp_path / "parent.py"
    script.write_text(
        "import os, sys, time\n"
        "sys.path.insert(0, sys.argv[1])\n"
        "from test_centerlines_ahead import open_tube\n"
        "from vascfem.centerlines import ahead, compute\n"
        "flag = sys.argv[2]\n"
        "compute.compute_centerlines = lambda *args: (open(flag, 'w').close(), time.sleep(600))\n"
        "child = ahead.start(open_tube(), None)\n"
        "print(child.pid, flush=True)\n"
        "while not os.path.exists(flag):  # the child is in its centerlines\n"
        "    time.sleep(0.01)\n"
        "os._exit(3)\n")
    env = {**os.environ, "VASCFEM_AHEAD": "1", "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    done = subprocess.run([sys.executable, str(script), str(Path(__file__).parent), str(tmp_path / "started")], capture_output=True, text=True,
                          env=env, timeout=120)
    assert done.returncode == 3 and done.stderr == "" and done.stdout.strip().isdigit(), (done.stdout, done.stderr)
    pid = int(done.stdout)

    def ended() -> bool:  # gone, or a zombie until its new parent collects it
        try:
            return "\nState:\tZ" in Path(f"/proc/{pid}/status").read_text()
        except FileNotFoundError:
            return True

    try:
        for _ in range(200):  # SIGKILL at the parent's end: at once, not after the 600 s
            if ended():
                break
            time.sleep(0.05)
        assert ended()
    finally:
        try:
            os.kill(pid, 9)
        except ProcessLookupError:
            pass
