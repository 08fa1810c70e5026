"""The write step made faster (issue 33): the MSH entities' bounding boxes, the writer thread with its reused
buffers, the boundary metadata integrated beside the mesh write, its passes split between threads. Each is
compared with the plain result it replaces: the same bytes or bits."""

import threading
import time

import numpy as np
import pytest
from test_exporters import assert_msh_is_gmsh_own_file

import exporters
from exporters.gmsh import msh
from vascfem import boundaries
from vascfem.model import CellBlock, MeshModel, Surface, VolumeMesh
from verification.tube_mesh import quadratic_tube


@pytest.fixture(scope="module")
def hybrid():
    return quadratic_tube(1.0, 2.0, 0.35, n_layers=2)


def _interleaved(mesh: VolumeMesh) -> VolumeMesh:
    """Every third core cell in the layer's region: one block feeds two entities with rows picked out of it."""
    cells = [CellBlock(b.type, b.data, np.where(np.arange(len(b.data)) % 3 == 0, 2, b.tags)
                       if b.type.startswith("tetra") else b.tags) for b in mesh.cells]
    return VolumeMesh(mesh.points, cells, mesh.facets, order=mesh.order, n_vertices=mesh.n_vertices,
                      facet_names=dict(mesh.facet_names), cell_names=dict(mesh.cell_names))


@pytest.mark.parametrize("marked", [False, True])
def test_msh_boxes_by_marked_nodes_and_by_gathered_references_are_the_used_nodes_min_and_max(hybrid, marked,
                                                                                            monkeypatch):
    """Both ways of taking a box (marks over every point for a volume, the gathered references of a boundary),
    in chunks of 7, with the points moved so that the nodes no element uses hold the extremes."""
    monkeypatch.setattr(msh, "CHUNK", 7)
    monkeypatch.setattr(msh, "_marked", lambda blocks, n: marked)
    mesh = _interleaved(hybrid)
    points = np.vstack([mesh.points, [[50.0, -50.0, 50.0], [-50.0, 50.0, -50.0]]])  # used by no element
    entities = msh.msh_entities(mesh)
    for e, box in zip(entities, msh.bounding_boxes(points, entities)):
        used = np.unique(np.concatenate([(rows.data if rows.sel is None else rows.data[rows.sel]).ravel()
                                         for _, _, rows in e.blocks]))
        np.testing.assert_array_equal(box, np.concatenate([points[used].min(0), points[used].max(0)]))


class _SlowFile:
    """A file that copies what it is given only after a pause: a buffer refilled before its write is done
    would be read changed."""

    def __init__(self):
        self.parts, self.threads = [], set()

    def write(self, data):
        time.sleep(0.002)
        self.threads.add(threading.get_ident())
        self.parts.append(bytes(memoryview(data).cast("B")))


def test_the_writer_thread_writes_in_order_and_refills_a_buffer_only_once_written():
    f = _SlowFile()
    expected = []
    with msh._Background(f) as out:
        for k in range(20):
            table = out.table((3 + k % 4, 5), "<u8")
            table[:] = k
            expected.append(table.tobytes())
            out.write(table)
            if k % 5 == 0:
                out.write(b"header %d" % k)
                expected.append(b"header %d" % k)
    assert f.parts == expected
    assert f.threads and threading.get_ident() not in f.threads


def test_a_failed_write_in_the_writer_thread_raises_and_leaves_no_file(tmp_path, hybrid, monkeypatch):
    class Full:
        def __init__(self, path, mode):
            self.f, self.written = open(path, mode), 0

        def write(self, data):
            self.written += memoryview(data).nbytes
            if self.written > 5000:
                raise OSError("disk full")
            return self.f.write(data)

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.f.close()

    monkeypatch.setattr(msh, "CHUNK", 7)
    monkeypatch.setattr(msh, "open_output", lambda path: Full(path, "wb"))
    with pytest.raises(OSError, match="disk full"):
        exporters.write(tmp_path / "m.msh", hybrid, binary=True)
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("binary", [False, True])
def test_msh_with_one_queued_write_and_chunks_of_7_rows_is_gmsh_own_file(tmp_path, hybrid, binary, monkeypatch):
    monkeypatch.setattr(msh, "CHUNK", 7)
    monkeypatch.setattr(msh, "PENDING", 1)  # two buffers taking turns
    assert_msh_is_gmsh_own_file(tmp_path, _interleaved(hybrid), binary)


def _model(mesh):
    empty = Surface(np.zeros((0, 3)), np.zeros((0, 3)))
    return MeshModel(reference=empty, surface=empty, volume=mesh)


def test_write_model_integrates_the_metadata_while_the_msh_is_written_and_returns_it(tmp_path, hybrid, monkeypatch):
    model = _model(hybrid)
    metadata = exporters.write_model(tmp_path / "m.msh", model)
    expected = boundaries.mesh_boundaries(hybrid)
    assert metadata == expected
    assert (tmp_path / "m.boundaries.json").read_text() == boundaries.to_json(expected) + "\n"
    assert exporters.write_model(tmp_path / "n.h5", model, boundaries=metadata) is metadata

    def broken(*_):
        raise OSError("disk full")

    monkeypatch.setattr(exporters, "write_boundaries", broken)
    with pytest.raises(OSError):
        exporters.write_model(tmp_path / "other.msh", model)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.boundaries.json", "m.msh", "n.boundaries.json", "n.h5"]


def test_boundary_integrals_split_between_threads_are_the_serial_bits(hybrid, monkeypatch):
    monkeypatch.setattr(boundaries, "FACET_CHUNK", 5)
    calls = []

    def recorded(work, n, min_items=None):
        from vascfem.geometry.parallel import ranges, run_parts

        calls.append(ranges(n, min_items, threads=2))
        return run_parts(work, calls[-1])

    monkeypatch.setattr(boundaries, "run_ranges", recorded)
    split = boundaries.facet_integrals(hybrid)
    assert any(len(parts) == 2 for parts in calls)
    monkeypatch.setattr(boundaries, "run_ranges", lambda work, n, min_items=None: [work(0, n)])
    serial = boundaries.facet_integrals(hybrid)
    assert split.keys() == serial.keys()
    for k in serial:
        np.testing.assert_array_equal(split[k], serial[k])


def _pieces(seed: int) -> list[bytes]:
    rng = np.random.default_rng(seed)
    sizes = [0, 1, 4095, 4096, 4097, 8191, 20000, 3, 12288, 100_001] + list(rng.integers(0, 9000, 30))
    return [rng.integers(0, 256, int(n), dtype=np.uint8).tobytes() for n in sizes]


@pytest.mark.parametrize("refuse", [None, "open", "write"])
def test_the_direct_file_holds_the_bytes_written_whatever_their_sizes_and_if_direct_io_is_refused(
        tmp_path, refuse, monkeypatch):
    """Pieces of every size across a small stage's ends (4 blocks); O_DIRECT refused at the open (tmpfs) or at
    the third write (then buffered from there): the same file as a plain write of the pieces."""
    from exporters import direct

    monkeypatch.setattr(direct, "STAGE", 4 * direct.ALIGN)
    real_open, real_write, writes = direct.os.open, direct.os.write, []

    def fake_open(path, flags, mode=0o777):
        if refuse == "open" and flags & getattr(direct.os, "O_DIRECT", 0):
            raise OSError(direct.errno.EINVAL, "no direct I/O here")
        return real_open(path, flags, mode)

    def fake_write(fd, data):
        writes.append(len(data))
        if refuse == "write" and len(writes) == 3:
            raise OSError(direct.errno.EINVAL, "refused")
        return real_write(fd, data)

    monkeypatch.setattr(direct.os, "open", fake_open)
    monkeypatch.setattr(direct.os, "write", fake_write)
    pieces = _pieces(1)
    with direct.open_output(tmp_path / "f.bin") as f:
        assert isinstance(f, direct.DirectFile) == (refuse != "open" and hasattr(direct.os, "O_DIRECT"))
        for k, piece in enumerate(pieces):
            f.write(np.frombuffer(piece, np.uint8).reshape(-1, 1) if k % 2 else piece)
    assert (tmp_path / "f.bin").read_bytes() == b"".join(pieces)
    if isinstance(f, direct.DirectFile) and refuse is None:
        assert all(n % direct.ALIGN == 0 for n in writes[:-1])  # whole blocks but the tail


def test_a_direct_file_given_up_writes_nothing_more(tmp_path):
    from exporters import direct

    with pytest.raises(RuntimeError):
        with direct.open_output(tmp_path / "f.bin") as f:
            if not isinstance(f, direct.DirectFile):
                pytest.skip("no O_DIRECT here: an ordinary file")
            f.write(b"x" * 10)
            raise RuntimeError("the writer failed")
    assert (tmp_path / "f.bin").read_bytes() == b""
