"""HDF5 datasets filled chunk by chunk: a writer's table (connectivity in a file's node order and
dtype) is made CHUNK rows at a time from the cells, never whole beside them (issue 33: at 15 M cells
a whole int64 tet10 table is 1.1 GB, and the writers made two or three of them).

The file is byte for byte the one `group[name] = whole` makes: h5py creates that dataset anonymous,
writes it, then links it; so does `write_rows` (linking first lays the objects out differently)."""

from __future__ import annotations

from typing import Callable

import numpy as np

CHUNK = 1 << 18
"""Rows per piece of a table."""


def write_rows(group, name: str, shape: tuple[int, ...], dtype, rows: Callable[[int, int], np.ndarray]):
    """Write `group[name]` (contiguous, `shape`, `dtype`), rows start:stop being `rows(start, stop)`, for
    consecutive pieces of CHUNK rows; return the dataset."""
    dataset = group.create_dataset(None, shape=shape, dtype=dtype)
    for start in range(0, shape[0], CHUNK):
        stop = min(shape[0], start + CHUNK)
        dataset[start:stop] = np.asarray(rows(start, stop), dtype=dtype)
    group[name] = dataset
    return dataset


def write_flat(group, name: str, dtype, pieces: list[tuple[int, int, Callable[[int, int], np.ndarray]]]):
    """Write the 1-D `group[name]` of the pieces one after another, each (rows, width, rows(start, stop) -> the
    (stop - start, width) table), CHUNK rows at a time and flattened; return the dataset."""
    dataset = group.create_dataset(None, shape=(sum(n * width for n, width, _ in pieces),), dtype=dtype)
    offset = 0
    for n, width, rows in pieces:
        for start in range(0, n, CHUNK):
            stop = min(n, start + CHUNK)
            dataset[offset + start * width: offset + stop * width] = np.asarray(rows(start, stop), dtype=dtype).ravel()
        offset += n * width
    group[name] = dataset
    return dataset
