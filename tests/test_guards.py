"""Resource guards: the cell estimate, --max-cells refusing before heavy work, --timeout."""

import time

import pytest

import vascfem.pipeline as pipeline
from vascfem.app.cli import main
from vascfem.errors import BadInputError, MeshingError
from vascfem.base.guards import check_cell_budget, default_max_cells


def test_a_sizing_asking_far_too_many_cells_is_refused_before_remeshing(data_dir, monkeypatch, tmp_path, capsys):
    def heavy(*args, **kwargs):
        raise AssertionError("the remesher ran")

    monkeypatch.setattr("vascfem.remesh.driver.remesh", heavy)
    target = tmp_path / "out.msh"
    code = main(["mesh", str(data_dir / "abdominal_aorta.stl"), "-o", str(target), "--sizing", "constant",
                 "--edge-length", "0.01", "--json"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "default --max-cells" in err[0] and "--rel" in err[0]
    assert not target.exists()


def test_max_cells_names_itself_and_the_estimate_is_close(data_dir):
    with pytest.raises(BadInputError, match=r"more than --max-cells allows \(1,000\)"):
        pipeline.mesh_vessel(data_dir / "abdominal_aorta.stl", rel=0.6, max_cells=1000)
    model = pipeline.mesh_vessel(data_dir / "abdominal_aorta.stl", rel=0.6, boundary_layer=1, order=1)
    estimate = next(r.counts["estimated_cells"] for r in model.log if r.name == "sizing")
    actual = sum(len(b.data) for b in model.volume.cells)
    assert 0.7 < actual / estimate < 1.3


def test_budget_from_memory():
    assert default_max_cells() > 100_000
    check_cell_budget(10, 10)
    with pytest.raises(BadInputError, match="about 11 volume cells"):
        check_cell_budget(11, 10)


def test_timeout_stops_the_run_with_exit_3_and_nothing_written(data_dir, tmp_path):
    """In its own process, as a user runs it: with a cold kernel cache the limit can fall while a kernel
    compiles in a worker thread, and then the watchdog ends the process (os._exit(3)), which would take a
    test worker down with it; either way the user sees exit 3, one error line and no file."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    target = tmp_path / "out" / "out.msh"
    target.parent.mkdir()
    root = str(Path(__file__).resolve().parents[1])
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [root, os.environ.get("PYTHONPATH")]))}
    done = subprocess.run([sys.executable, "-m", "vascfem.app.cli", "mesh", str(data_dir / "ica_tube.stl"), "-o",
                           str(target), "--timeout", "1", "--json"], capture_output=True, text=True, env=env,
                          cwd=tmp_path, timeout=120)
    err = done.stderr.strip().splitlines()
    assert done.returncode == 3 and len(err) == 1 and "--timeout 1 s" in err[0], err
    assert list(target.parent.iterdir()) == []


def test_a_timeout_lost_in_a_library_callback_is_raised_at_the_next_check():
    """The signal's MeshingError is dropped when it lands in a ctypes callback (gmsh's size callback);
    `check_deadline` (between stages, before writing) raises it again; before the deadline it is quiet."""
    from vascfem.base.guards import check_deadline, time_limit

    with pytest.raises(MeshingError, match="--timeout 0.2 s"):
        with time_limit(0.2):
            check_deadline()  # not yet
            try:  # what ctypes does with an exception raised in a callback
                time.sleep(1.0)
            except MeshingError:
                pass
            check_deadline()
    check_deadline()  # no limit running: nothing to raise
