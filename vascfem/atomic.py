"""Atomic file output: write to a temporary file beside the target, rename when complete."""

from __future__ import annotations

import os
import tempfile
from contextlib import contextmanager
from pathlib import Path

from vascfem.errors import BadInputError


@contextmanager
def atomic_output(path, *, extra_suffixes: tuple[str, ...] = ()):
    """Yield a temporary path with the same suffix as `path`; rename it to `path` on success.

    `extra_suffixes` names companion files written beside the main one (e.g. ".h5" beside an
    ".xdmf"): the writer writes `tmp.with_suffix(s)` and they are renamed together. On any error
    every temporary file is removed and nothing appears at `path`.
    """
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise BadInputError(f"cannot write {path}: folder {folder} does not exist; create it or choose another path")
    if not os.access(folder, os.W_OK):
        raise BadInputError(f"cannot write {path}: folder {folder} is not writable; choose another path")
    fd, name = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=path.suffix, dir=folder)
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(name, 0o666 & ~umask)
    tmp = Path(name)
    companions = [(tmp.with_suffix(s), path.with_suffix(s)) for s in extra_suffixes]
    try:
        yield tmp
        for t, final in companions:
            os.replace(t, final)
        os.replace(tmp, path)
    finally:
        for t in [tmp] + [t for t, _ in companions]:
            if t.exists():
                t.unlink()
