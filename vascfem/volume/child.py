"""Run a core mesher in a child Python process, so that its crash (segfault) or hang on a bad surface
becomes a MeshingError and never takes the caller down (TetGen: `tetgen_child`, HXT: `hxt_child`).

The child is `python -m vascfem.volume.child MODULE FOLDER [PRELOAD ...]`: it imports the PRELOAD modules
(numpy, Gmsh: 0.3-0.5 s), waits for a line on its stdin that says FOLDER/in.npz is written, runs MODULE
as `python -m MODULE FOLDER` would and then writes its own peak resident set to FOLDER/peak
(`vascfem.base.memory`: the kernel's account of a child's peak includes its parent's). End of input
instead of the line ends it at once. A mesher module hands its arrays back with `hand_back`: one
FOLDER/out/NAME.npy each (read here in one pass: an .npz is checksummed on both sides and copied once
more when read; 270 MB at R_el 0.1 on cerebral_arteries), its peak, and the process ends at once,
leaving the mesher's own teardown to the kernel (Gmsh freeing HXT's 13 M tets there: 0.55 CPU s).
So a caller may start the child (`Child`) before its input is ready, and its start-up runs beside the
caller's work (the volume stage starts HXT's child before it grows the layer), and the caller may do
more work while the child meshes (`Child.run`'s `meanwhile`).
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable, NoReturn

import numpy as np

from vascfem.base.memory import peak_mb, record_child_peak
from vascfem.errors import MeshingError


class MesherCrashed(MeshingError):
    """A mesher's child ended without its output: killed by a signal (a segfault) or an error in the
    mesher. Not a hang past the child's time limit, nor the run's --timeout (plain MeshingErrors)."""


class Child:
    """A started child for `module` (a mesher's child module, `mesher` its name in messages): its
    temporary FOLDER (also its working folder, where a mesher may dump files) exists, its PRELOAD imports
    run. Use it once (`run`), then `close` it (also when the input never came: the child then ends)."""

    def __init__(self, module: str, mesher: str, preload: tuple[str, ...] = ()):
        self.mesher = mesher
        self._folder = tempfile.TemporaryDirectory(prefix=f"vascfem-{mesher.lower()}-")
        self.folder = Path(self._folder.name)
        package_root = str(Path(__file__).resolve().parents[2])
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [package_root, os.environ.get("PYTHONPATH")]))}
        with open(self.folder / "log", "wb") as out, open(self.folder / "err", "wb") as err:
            self.process = subprocess.Popen([sys.executable, "-m", "vascfem.volume.child", module, str(self.folder),
                                             *preload], stdin=subprocess.PIPE, stdout=out, stderr=err, env=env,
                                            cwd=self.folder, bufsize=0)

    def run(self, arrays: dict, timeout: float, n_triangles: int, where: Callable[[str], str] = lambda log: "",
            meanwhile: Callable[[], None] | None = None) -> dict[str, np.ndarray]:
        """Return the arrays the child handed back (`hand_back`, or FOLDER/out.npz) from FOLDER/in.npz =
        `arrays`, after `meanwhile()` (if given) has run here while the child meshes.

        The child's stdout goes to FOLDER/log, read by `where(log)` for a ", near ..." hint. A crash, a
        hang past `timeout` s (from the hand-over) or an exception in the child raises MeshingError
        naming the mesher (`MesherCrashed` for a crash or an exception)."""
        result, log = self.folder / OUT, self.folder / "log"
        np.savez(self.folder / "in.npz", **arrays)
        try:
            self.process.stdin.write(b"go\n")
            self.process.stdin.close()
        except BrokenPipeError:  # the child ended before its input: its exit code and stderr tell why
            pass
        handed = time.monotonic()
        if meanwhile is not None:
            meanwhile()
        try:
            self.process.wait(timeout=max(timeout - (time.monotonic() - handed), 0))
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
            raise MeshingError(f"{self.mesher} did not finish within {timeout:.0f} s on {n_triangles} triangles; "
                               "the surface may be degenerate (check it with `vascfem info`)") from None
        code = self.process.returncode
        if code != 0 or not (result.is_dir() or result.with_suffix(".npz").is_file()):
            stderr = (self.folder / "err").read_bytes().decode(errors="replace")
            tail = stderr.strip().splitlines()[-1:] or [f"exit code {code}"]
            raise MesherCrashed(f"{self.mesher} failed on {n_triangles} triangles ({tail[0]})"
                                f"{where(log.read_text(errors='replace'))}; "
                                "check the surface for self-intersections, duplicate points and slivers")
        peak = self.folder / "peak"
        record_child_peak(float(peak.read_text()) if peak.is_file() else None)
        if result.is_dir():
            return {path.stem: np.load(path) for path in sorted(result.glob("*.npy"))}
        with np.load(result.with_suffix(".npz")) as out:  # a module that writes FOLDER/out.npz itself
            return {name: out[name] for name in out.files}

    def close(self) -> None:
        """End the child if it still runs (it waits for input, or the caller gave up) and remove FOLDER."""
        if self.process.poll() is None:
            self.process.kill()
            self.process.wait()
        if self.process.stdin and not self.process.stdin.closed:
            self.process.stdin.close()
        self._folder.cleanup()

    def __enter__(self) -> "Child":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def run_child(module: str, mesher: str, arrays: dict, timeout: float, n_triangles: int,
              where: Callable[[str], str] = lambda log: "", child: Child | None = None,
              meanwhile: Callable[[], None] | None = None) -> dict[str, np.ndarray]:
    """Return the arrays of FOLDER/out.npz written by `python -m module FOLDER` from FOLDER/in.npz = `arrays`
    (`Child.run`), in `child` when given (started for `module`; closed here), else in one started now."""
    with child or Child(module, mesher) as started:
        return started.run(arrays, timeout, n_triangles, where, meanwhile)


OUT = "out"
"""FOLDER/OUT/: the arrays a child hands back, NAME.npy each (`hand_back`)."""


def hand_back(folder: str, **arrays: np.ndarray) -> NoReturn:
    """Write the arrays to FOLDER/OUT/NAME.npy (complete or absent: written beside, then renamed) and
    this process's peak MB to FOLDER/peak, then end the process with exit code 0 at once (os._exit:
    no teardown of the mesher's data, no interpreter shutdown)."""
    partial = Path(folder) / f"{OUT}.partial"
    partial.mkdir()
    for name, array in arrays.items():
        np.save(partial / f"{name}.npy", array)
    partial.rename(Path(folder) / OUT)
    _write_peak(folder)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)


def _write_peak(folder: str) -> None:
    mb = peak_mb()
    if mb is not None:
        (Path(folder) / "peak").write_text(f"{mb:.3f}")


def main(module: str, folder: str, *preload: str) -> None:
    """Import `preload`, wait for the go line, run `module` as __main__ with argv [module, folder], then
    write this process's peak MB to folder/peak (unless the module ended the process in `hand_back`);
    return at once on end of input."""
    import importlib
    import runpy

    for name in preload:
        importlib.import_module(name)
    if not sys.stdin.readline():
        return
    sys.argv = [module, folder]
    try:
        runpy.run_module(module, run_name="__main__", alter_sys=True)
    finally:
        _write_peak(folder)


if __name__ == "__main__":
    main(*sys.argv[1:])
