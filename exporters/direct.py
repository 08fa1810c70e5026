"""A large output file written past the page cache (Linux O_DIRECT) where the file system allows it.

On the project's 2-core VM a page-cache page costs a host fault when it is first touched: a buffered write of
2 GB took 8.4 s wall (3 s system), the same 2 GB by O_DIRECT 1.1 s (0.1 s). O_DIRECT needs the memory, the
file offset and the length aligned to the device's block: the bytes go through an aligned staging buffer
written whole, and the last partial block by an ordinary write. Where O_DIRECT is unknown (macOS, Windows)
or refused (tmpfs, some network file systems) the file is an ordinary buffered one; a write refused
half-way goes on buffered from where it stands.
"""

from __future__ import annotations

import errno
import mmap
import os

import numpy as np

ALIGN = 4096
"""Block the offsets and lengths of direct writes are multiples of (a page: any device's logical block)."""

STAGE = 16 << 20
"""Bytes per direct write (the staging buffer, page-aligned by mmap)."""


def open_output(path):
    """Return a new binary file at `path` for writing (`write`, `close`, a context manager): direct where the
    system allows it, else `open(path, "wb")`."""
    if hasattr(os, "O_DIRECT"):
        try:
            return DirectFile(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_DIRECT, 0o666))
        except OSError as exc:
            if exc.errno != errno.EINVAL:
                raise
    return open(path, "wb")


class DirectFile:
    """A file opened with O_DIRECT, written through a page-aligned staging buffer of STAGE bytes."""

    def __init__(self, fd: int):
        self.fd = fd
        self.memory = mmap.mmap(-1, STAGE)
        self.stage = np.frombuffer(self.memory, np.uint8)
        self.used = 0
        self.direct = True

    def write(self, data) -> int:
        """Copy `data` (any contiguous buffer) to the stage, writing the stage whenever it is full."""
        source = np.frombuffer(data, np.uint8) if not isinstance(data, np.ndarray) else data.reshape(-1).view(np.uint8)
        done = 0
        while done < len(source):
            n = min(len(source) - done, STAGE - self.used)
            self.stage[self.used:self.used + n] = source[done:done + n]  # numpy copies without the GIL
            self.used, done = self.used + n, done + n
            if self.used == STAGE:
                self._write(STAGE)
        return len(source)

    def _write(self, n: int) -> None:
        """Write the stage's first n bytes (a multiple of ALIGN while direct), keep the rest at its start."""
        view, written = memoryview(self.memory)[:n], 0
        try:
            while written < n:
                try:
                    written += os.write(self.fd, view[written:])
                except OSError as exc:
                    if exc.errno != errno.EINVAL or not self.direct:
                        raise
                    self._buffered()  # this file system refuses direct writes (or a short one unaligned them)
        finally:
            view.release()
        rest = self.used - n
        self.stage[:rest] = self.stage[n:self.used]
        self.used = rest

    def _buffered(self) -> None:
        import fcntl

        fcntl.fcntl(self.fd, fcntl.F_SETFL, fcntl.fcntl(self.fd, fcntl.F_GETFL) & ~os.O_DIRECT)
        self.direct = False

    def close(self) -> None:
        """Write what is staged (the whole blocks directly, the last partial one buffered) and close."""
        if self.fd < 0:
            return
        try:
            whole = self.used - self.used % ALIGN
            if whole:
                self._write(whole)
            if self.used:
                if self.direct:
                    self._buffered()
                self._write(self.used)
        finally:
            os.close(self.fd)
            self.fd = -1
            del self.stage
            self.memory.close()

    def __enter__(self):
        return self

    def __exit__(self, failed, *_) -> None:
        if failed:  # the file is being given up: nothing more is written
            self.used = 0
        self.close()
