"""The binary STL reader (`vascfem.surface.io._read_binary_stl`) gives meshio's arrays: the shared models, and
a file with shared corners, -0 beside 0 and a header that starts with "solid"; ASCII goes to meshio."""

import numpy as np
import pytest

from conftest import DATA
from vascfem.surface import io


def _write_binary(path, corners, header=b"binary"):
    records = np.zeros(len(corners), dtype=io.STL_RECORD)
    records["facet"] = corners
    with open(path, "wb") as f:
        f.write(header.ljust(80, b" "))
        f.write(np.uint32(len(corners)).tobytes())
        records.tofile(f)


def _same(a, b):
    return (np.array_equal(a[0], b[0]) and a[0].dtype == b[0].dtype and np.array_equal(a[1], b[1])
            and a[1].dtype == b[1].dtype and a[2] is None and b[2] is None)


def test_shared_corners_and_signed_zeros_read_as_meshio_reads_them(tmp_path):
    rng = np.random.default_rng(0)
    pool = rng.integers(-3, 4, size=(40, 3)).astype(np.float32) / 2  # few distinct points: many shared corners
    pool[:5] = -pool[:5] * 0.0  # signed zeros: -0.0 where the value was positive, equal to 0.0 as floats
    corners = pool[rng.integers(0, len(pool), size=(300, 3))]
    path = tmp_path / "shared.stl"
    _write_binary(path, corners, header=b"solid but binary")
    ours = io._read_binary_stl(path)
    assert ours is not None and len(ours[0]) < 40
    assert _same(io._read_meshio(path), ours)
    assert np.array_equal(ours[0][ours[1]], corners.astype(np.float64))


def test_ascii_and_short_files_are_left_to_meshio(tmp_path):
    ascii_stl = tmp_path / "a.stl"
    ascii_stl.write_text("solid t\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 0 1 0\n"
                         "endloop\nendfacet\nendsolid t\n")
    assert io._read_binary_stl(ascii_stl) is None
    assert io.read_surface(ascii_stl).n_triangles == 1
    truncated = tmp_path / "t.stl"
    _write_binary(truncated, np.zeros((2, 3, 3), dtype=np.float32))
    truncated.write_bytes(truncated.read_bytes()[:-10])
    assert io._read_binary_stl(truncated) is None


@pytest.mark.parametrize("name", ["cerebral_arteries", "carotid_bifurcation", "abdominal_aorta_capped"])
def test_shared_models_read_as_meshio_reads_them(name):
    path = DATA / f"{name}.stl"
    if not path.is_file():
        pytest.skip(f"shared data not found at {DATA}")
    assert _same(io._read_meshio(path), io._read_binary_stl(path))
