"""Atomic file output: write to a temporary file beside the target, rename when complete.

A process killed at any moment (kill -9) leaves at the target the previous complete file or
nothing, and at most a temporary file named `.STEM.vascfem-PID-XXXX.SUFFIX` beside it; the next
write to the same target removes those whose process PID is gone.
"""

from __future__ import annotations

import glob
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path

from vascfem.errors import BadInputError


TEMP_PREFIX = ".{stem}.vascfem-"
"""Temporary files are `.STEM.vascfem-PID-XXXX.SUFFIX` (hidden, named after the target and the writer)."""


def remove_stale_temporaries(path: Path, extra_suffixes: tuple[str, ...] = ()) -> list[Path]:
    """Remove and return the temporary files of `path` left by writers that no longer run."""
    removed = []
    prefix = TEMP_PREFIX.format(stem=path.stem)
    for suffix in (path.suffix, *extra_suffixes):
        for stray in path.parent.glob(f"{glob.escape(prefix)}*{suffix}"):
            pid = stray.name[len(prefix):].split("-", 1)[0]
            if pid.isdigit() and not _running(int(pid)):
                stray.unlink(missing_ok=True)
                removed.append(stray)
    return removed


def _running(pid: int) -> bool:
    """Return whether process `pid` exists."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


@contextmanager
def atomic_output(path, *, extra_suffixes: tuple[str, ...] = ()):
    """Yield a temporary path with the same suffix as `path`; rename it to `path` on success.

    `extra_suffixes` names companion files written beside the main one (e.g. ".h5" beside an
    ".xdmf"): the writer writes `tmp.with_suffix(s)` and they are renamed together, companions first.
    On any error, a rename's included, every temporary file is removed, nothing appears at `path`, and
    a companion already renamed into place is undone (the file it replaced, if any, comes back).
    """
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise BadInputError(f"cannot write {path}: folder {folder} does not exist; create it or choose another path")
    if not os.access(folder, os.W_OK):
        raise BadInputError(f"cannot write {path}: folder {folder} is not writable; choose another path")
    remove_stale_temporaries(path, extra_suffixes)
    fd, name = tempfile.mkstemp(prefix=f"{TEMP_PREFIX.format(stem=path.stem)}{os.getpid()}-", suffix=path.suffix,
                                dir=folder)
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(name, 0o666 & ~umask)
    tmp = Path(name)
    companions = [(tmp.with_suffix(s), path.with_suffix(s)) for s in extra_suffixes]
    placed: list[tuple[Path, Path | None]] = []  # companions moved into place, with the file each replaced
    try:
        yield tmp
        for t, final in companions:
            placed.append((final, _set_aside(final, tmp)))
            os.replace(t, final)
        os.replace(tmp, path)
    except BaseException:
        _put_back(placed)
        raise
    else:
        for _, old in placed:
            if old is not None:
                old.unlink(missing_ok=True)
    finally:
        for t in [tmp] + [t for t, _ in companions]:
            if t.exists():
                t.unlink()


def _set_aside(final: Path, tmp: Path) -> Path | None:
    """Rename an existing `final` to a temporary name beside `tmp` and return it (None when there is none)."""
    if not final.exists():
        return None
    old = tmp.with_name(tmp.name + ".old" + final.suffix)
    os.replace(final, old)
    return old


def _put_back(placed: list[tuple[Path, Path | None]]) -> None:
    """Undo the companions already moved into place: each final gets back the file it replaced, or goes."""
    for final, old in reversed(placed):
        if old is not None:
            os.replace(old, final)
        else:
            final.unlink(missing_ok=True)
