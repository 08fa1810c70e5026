"""What `vascfem mesh` does not load at start-up: rich without a terminal or with --json (the progress line's
only use), meshio for a binary STL (numpy reads it)."""

import subprocess
import sys

from conftest import DATA, ROOT


def _modules_after(code: str) -> set[str]:
    out = subprocess.run([sys.executable, "-c", code + "\nimport sys; print(' '.join(sys.modules))"], cwd=ROOT,
                         capture_output=True, text=True, check=True, env={"VASCFEM_WARMUP": "0", "PATH": ""})
    return set(out.stdout.split())


def test_quiet_progress_imports_no_rich():
    loaded = _modules_after("from vascfem.app.mesh_command import _Progress\n_Progress(quiet=True).start('check')")
    assert "vascfem.app.mesh_command" in loaded and not any(m.startswith("rich") for m in loaded)


def test_a_binary_stl_is_read_without_meshio():
    path = DATA / "carotid_bifurcation.stl"
    if not path.is_file():
        import pytest

        pytest.skip(f"shared data not found at {DATA}")
    loaded = _modules_after(f"from vascfem.surface.io import read_surface\nread_surface({str(path)!r})")
    assert "vascfem.surface.io" in loaded and "meshio" not in loaded
