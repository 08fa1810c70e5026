"""Bad input: exit code 2, one clear line on stderr, no output file."""

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from test_check import icosphere, tube
from vascfem.app.cli import main
from vascfem.model import Surface
from vascfem.surface.io import write_surface

LINES_VTK = """# vtk DataFile Version 3.0
lines only
ASCII
DATASET POLYDATA
POINTS 3 float
0 0 0 1 0 0 1 1 0
LINES 1 4
3 0 1 2
"""


def _bent_sphere() -> Surface:
    s = icosphere(2, radius=5.0)
    s.points[int(np.argmax(s.points[:, 2]))] = [0.37, 0.21, -7.5]  # generic: through the far side
    return s


BAD_INPUTS = {
    "empty.stl": (lambda p: p.write_bytes(b""), "empty"),
    "garbage.stl": (lambda p: p.write_bytes(np.random.default_rng(1).bytes(3000)), "not a readable .stl"),
    "text.stl": (lambda p: p.write_text("hello, this is not a mesh\n"), "not a readable .stl"),
    "no_triangles.stl": (lambda p: p.write_text("solid x\nendsolid x\n"), "no triangles"),
    "lines.vtk": (lambda p: p.write_text(LINES_VTK), "no triangles"),
    "garbage.vtp": (lambda p: p.write_text("<not xml"), "not a readable .vtp"),
    "garbage.vtk": (lambda p: p.write_bytes(np.random.default_rng(2).bytes(2000)), "not a readable .vtk"),
    "garbage.vtu": (lambda p: p.write_text("<not xml"), "not a readable .vtu"),
    "garbage.ply": (lambda p: p.write_bytes(np.random.default_rng(3).bytes(500)), "not a readable .ply"),
    "points.obj": (lambda p: p.write_text("v 0 0 0\nv 1 0 0\n"), "no triangles"),
    "surface.xyz": (lambda p: p.write_text("1 2 3\n"), "unknown surface format"),
    "missing.stl": (lambda p: None, "no such file"),
    "crossing.stl": (lambda p: write_surface(p, _bent_sphere()), r"intersects itself.*near \("),
}


def _run(argv, capsys):
    code = main([str(a) for a in argv])
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.mark.parametrize("name", list(BAD_INPUTS))
def test_bad_input_exits_2_with_one_line_and_no_output(tmp_path, capsys, name):
    make, message = BAD_INPUTS[name]
    path = tmp_path / name
    make(path)
    code, out, err = _run(["info", path], capsys)
    assert code == 2 and out == ""
    assert len(err.strip().splitlines()) == 1
    assert err.startswith("vascfem info: error: ") and name in err
    assert re.search(message, err)
    target = tmp_path / "out.vtp"
    code, _, err = _run(["centerlines", path, "-o", target], capsys)
    assert code == 2 and len(err.strip().split("\n")) == 1
    assert not target.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ([name] if path.exists() else [])


def test_closed_surface_is_described_but_cannot_be_meshed(tmp_path, capsys):
    path = tmp_path / "closed.stl"
    write_surface(path, icosphere(2, radius=5.0))
    code, out, err = _run(["info", path], capsys)
    assert code == 0 and "no openings" in out and err == ""
    target = tmp_path / "closed.msh"
    code, _, err = _run(["mesh", path, "-o", target], capsys)
    assert code == 2 and "closed" in err and len(err.strip().split("\n")) == 1  # after a progress line ending in \r
    assert not target.exists()


def test_bad_inlet_index_is_refused(tmp_path, capsys):
    path = tmp_path / "tube.stl"
    write_surface(path, tube())
    code, out, err = _run(["info", path, "--inlet", "5"], capsys)
    assert code == 2 and "--inlet 5" in err
    code, out, _ = _run(["info", path, "--json"], capsys)
    assert code == 0 and '"role": "inlet"' in out


def test_entry_point_exit_code(tmp_path):
    path = tmp_path / "empty.stl"
    path.write_bytes(b"")
    script = Path(sys.executable).parent / "vascfem"
    command = [str(script)] if script.exists() else [sys.executable, "-c", "import sys; from vascfem.app.cli import main; sys.exit(main())"]
    done = subprocess.run(command + ["info", str(path)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    assert done.stdout == "" and done.stderr.strip().splitlines() == [f"vascfem info: error: {path}: the file is empty"]


def _command_line(tmp_path, before_main: str) -> subprocess.CompletedProcess:
    """Run `vascfem info TUBE --json` as the command line (main() reads sys.argv) after the Python `before_main`."""
    path = tmp_path / "tube.stl"
    write_surface(path, tube())
    code = f"import atexit, sys, threading\n{before_main}\nfrom vascfem.app.cli import main\nmain()\n"
    return subprocess.run([sys.executable, "-c", code, "info", str(path), "--json"], capture_output=True, text=True,
                          timeout=120)


def test_command_line_exit_runs_atexit_and_flushes(tmp_path):
    """The command line ends by os._exit (cli.exit_now): the atexit handlers have run and the output is whole."""
    done = _command_line(tmp_path, "atexit.register(lambda: print('atexit ran', file=sys.stderr))")
    assert done.returncode == 0
    assert json.loads(done.stdout)["openings"]
    assert done.stderr.splitlines()[-1:] == ["atexit ran"]


def test_command_line_exit_joins_a_running_thread(tmp_path):
    """A thread that is not a daemon and still runs at the end is joined, as by the interpreter's own exit (this one
    waits for the main thread to finish, which only the interpreter's exit marks: os._exit would kill it first)."""
    done = _command_line(tmp_path, "threading.Thread(target=lambda: (threading.main_thread().join(), "
                                   "print('joined', file=sys.stderr))).start()")
    assert done.returncode == 0 and done.stderr.splitlines()[-1:] == ["joined"]
