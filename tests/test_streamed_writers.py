"""Memory-bounded writing and checking (issue 33): the streamed MSH writer, int32 connectivity in every writer,
the volume check's bucketed boundary faces, the chunked boundary integrals, and the peak per stage in
`vascfem mesh --json`. Each is compared with the whole-array result it replaces: the same bytes or bits."""

import json

import numpy as np
import pytest
from test_exporters import assert_msh_is_gmsh_own_file, _gmsh_api_msh

import exporters
from exporters.gmsh import msh
from vascfem.model import CellBlock, VolumeMesh
from vascfem.volume.blocks import corner_mesh, merge_by_type
from verification.tube_mesh import quadratic_tube


@pytest.fixture(scope="module")
def hybrid():
    return quadratic_tube(1.0, 2.0, 0.35, n_layers=2)


def _interleaved(mesh: VolumeMesh) -> VolumeMesh:
    """The mesh with every third core cell moved to the layer's region: one cell block then feeds two
    entities with rows picked out of it, not one slice."""
    cells = []
    for b in mesh.cells:
        tags = b.tags.copy()
        if b.type.startswith("tetra"):
            tags[::3] = 2
        cells.append(CellBlock(b.type, b.data, tags))
    return VolumeMesh(mesh.points, cells, mesh.facets, order=mesh.order, n_vertices=mesh.n_vertices,
                      facet_names=dict(mesh.facet_names), cell_names=dict(mesh.cell_names))


def _as_int32(mesh: VolumeMesh) -> VolumeMesh:
    def cast(b):
        return CellBlock(b.type, b.data.astype(np.int32), b.tags)

    return VolumeMesh(mesh.points, [cast(b) for b in mesh.cells], [cast(b) for b in mesh.facets], order=mesh.order,
                      n_vertices=mesh.n_vertices, facet_names=dict(mesh.facet_names), cell_names=dict(mesh.cell_names))


@pytest.mark.parametrize("binary", [False, True])
@pytest.mark.parametrize("linear", [False, True])
def test_msh_streamed_in_chunks_of_7_rows_is_gmsh_own_file(tmp_path, hybrid, binary, linear, monkeypatch):
    """Every block crosses chunk boundaries (7 rows), and a block split between two entities is read
    row by row from the cells: a dropped, repeated or reordered chunk would change the bytes."""
    mesh = _interleaved(corner_mesh(hybrid) if linear else hybrid)
    assert any(len(rows) % 7 and rows.sel is not None for e in msh.msh_entities(mesh) for _, _, rows in e.blocks)
    monkeypatch.setattr(msh, "CHUNK", 7)
    assert_msh_is_gmsh_own_file(tmp_path, mesh, binary)
    exporters.write(tmp_path / "v22.msh", mesh, version="2.2")
    _gmsh_api_msh(tmp_path / "gmsh22.msh", mesh, False, version=2.2)
    assert (tmp_path / "v22.msh").read_bytes() == (tmp_path / "gmsh22.msh").read_bytes()


def test_msh_bounding_boxes_are_the_used_nodes_exact_min_and_max(hybrid, monkeypatch):
    monkeypatch.setattr(msh, "CHUNK", 7)
    mesh = _interleaved(hybrid)
    for e in msh.msh_entities(mesh):
        used = np.unique(np.concatenate([(rows.data[rows.sel] if rows.sel is not None else rows.data).ravel()
                                         for _, _, rows in e.blocks]))
        box = msh.bounding_box(mesh.points, [rows for _, _, rows in e.blocks])
        np.testing.assert_array_equal(box, np.concatenate([mesh.points[used].min(0), mesh.points[used].max(0)]))


WRITES = [("m.msh", {"binary": True}), ("m.msh", {"binary": False}), ("m.msh", {"version": "2.2"}),
          ("m.xdmf", {"profile": "hybrid"}), ("m.xdmf", {"split_prisms": True}),
          ("m.xdmf", {"split_prisms": True, "layout": "split"}), ("m.h5", {}), ("m.vtu", {}),
          ("m.vtkhdf", {"profile": "hybrid"}), ("m.vtkhdf", {"profile": "fenics"}), ("mesh-complete", {})]


@pytest.mark.parametrize("name, options", WRITES, ids=[f"{n}-{o}" for n, o in WRITES])
def test_every_writer_writes_int32_connectivity_in_pieces_as_the_same_files(tmp_path, hybrid, name, options,
                                                                           monkeypatch):
    """CellBlock keeps int32 connectivity (model.py); each writer gives the bytes it gives for int64, also
    when its tables are written in pieces of 7 rows (`exporters.rows`, the .vtu's table, the MSH's chunks)."""
    import exporters.rows
    import exporters.vtu.vtu

    small = _as_int32(hybrid)
    assert all(b.data.dtype == np.int32 for b in small.cells + small.facets)
    for folder, mesh in (("wide", hybrid), ("small", small)):
        (tmp_path / folder).mkdir()
        exporters.write(tmp_path / folder / name, mesh, **options)
        for module in (exporters.rows, exporters.vtu.vtu, msh):
            monkeypatch.setattr(module, "CHUNK", 7)
    files = sorted(p.relative_to(tmp_path / "wide") for p in (tmp_path / "wide").rglob("*") if p.is_file())
    assert files and files == sorted(p.relative_to(tmp_path / "small") for p in (tmp_path / "small").rglob("*")
                                     if p.is_file())
    for f in files:
        assert (tmp_path / "wide" / f).read_bytes() == (tmp_path / "small" / f).read_bytes(), f
    if not name.startswith("mesh-complete"):
        back = exporters.read(tmp_path / "small" / name)
        assert sum(len(b.data) for b in back.cells) == sum(len(b.data) for b in exporters.read(
            tmp_path / "wide" / name).cells)


def test_cell_block_keeps_int32_and_widens_every_other_integer_type():
    assert CellBlock("tetra", np.zeros((2, 4), np.int32), np.ones(2)).data.dtype == np.int32
    for dtype in (np.int16, np.uint32, np.int64):
        assert CellBlock("tetra", np.zeros((2, 4), dtype), np.ones(2)).data.dtype == np.int64
    assert CellBlock("tetra", [[0, 1, 2, 3]], [1]).data.dtype == np.int64


def _reference_boundary(cells):
    """The boundary faces and the over-shared count by np.unique of the sorted corners (the plain way)."""
    from vascfem.volume.measures import face_node_table

    found, over = {}, 0
    for face_type in {t for b in cells for t, _ in face_node_table(b.type)}:
        n = 3 if face_type.startswith("tri") else 4
        rows = [(b.data, local) for b in cells for t, local in face_node_table(b.type) if t == face_type]
        keys = np.concatenate([np.sort(data[:, local[:n]], axis=1) for data, local in rows])
        _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
        count = counts[inverse.ravel()]
        over += int((count > 2).sum())
        once = np.split(count == 1, np.cumsum([len(d) for d, _ in rows])[:-1])
        found[face_type] = np.concatenate([d[s][:, local] for (d, local), s in zip(rows, once)])
    return found, over


@pytest.mark.parametrize("case", ["quadratic", "linear", "repeated block", "int32 and int64 blocks"])
def test_bucketed_boundary_faces_are_the_sorted_keys_result(hybrid, case):
    from vascfem.volume.measures import boundary_faces

    cells = (corner_mesh(hybrid) if case != "quadratic" else hybrid).cells
    if case == "repeated block":
        cells = cells + [CellBlock(cells[0].type, cells[0].data[::5], cells[0].tags[::5])]
    if case == "int32 and int64 blocks":
        cells = [CellBlock(cells[0].type, cells[0].data.astype(np.int32), cells[0].tags)] + cells[1:]
    ours, over = boundary_faces(cells)
    theirs, their_over = _reference_boundary(cells)
    assert over == their_over and (over > 0) == (case == "repeated block")
    assert ours.keys() == theirs.keys()
    for k in ours:
        np.testing.assert_array_equal(ours[k], theirs[k])


def test_chunked_volume_check_and_boundary_integrals_give_the_same_bits(hybrid, monkeypatch):
    from vascfem import boundaries
    from vascfem.volume import build

    linear = corner_mesh(hybrid)
    linear.facets = merge_by_type(linear.facets)
    from vascfem.volume.measures import tet_volumes, wedge_volumes

    enclosed = sum(float((tet_volumes if b.type == "tetra" else wedge_volumes)(linear.points, b.data).sum())
                   for b in linear.cells)
    whole = build.check_volume_mesh(linear, enclosed)
    integrals = boundaries.facet_integrals(hybrid)
    monkeypatch.setattr(build, "CHECK_CHUNK", 7)
    monkeypatch.setattr(boundaries, "FACET_CHUNK", 5)
    assert build.check_volume_mesh(linear, whole["volume"]) == whole
    chunked = boundaries.facet_integrals(hybrid)
    assert chunked.keys() == integrals.keys()
    for k in integrals:
        np.testing.assert_array_equal(chunked[k], integrals[k])


def test_mesh_json_gives_each_stages_peak_and_the_verify_write_and_child_peaks(tmp_path, capsys, manifest, data_dir):
    from vascfem.app.cli import main

    model = manifest["ica_tube"]
    surface = next(s for s in model["surfaces"] if s["stats"]["boundary_loops"] > 0 and "raw" not in s["file"])
    code = main(["mesh", str(data_dir / surface["file"]), "--scale", str(model["scale_to_mm"]), "--rel", "0.5",
                 "-o", str(tmp_path / "m.msh"), "--json"])
    summary = json.loads(capsys.readouterr().out)
    assert code == 0
    assert {"volume", "quadratic"} <= {s["name"] for s in summary["stages"]}
    assert all(s["peak_mb"] > 10 for s in summary["stages"])
    after = {s["name"]: s["peak_mb"] for s in summary["after_stages"]}
    assert after.keys() == {"verify", "write", "children"} and all(v > 10 for v in after.values())


def test_the_volume_stage_hands_over_int32_when_the_quadratic_nodes_fit_and_int64_past_that():
    from vascfem.volume.build import QUADRATIC_GROWTH, index_type

    assert index_type(1000) == np.int32
    assert index_type(2 ** 31 // QUADRATIC_GROWTH - 1) == np.int32
    assert index_type(2 ** 31 // QUADRATIC_GROWTH) == np.int64


def test_the_volume_stage_gives_int32_cells_and_facets_and_the_quadratic_stage_keeps_them(manifest, data_dir):
    from vascfem.pipeline import run_pipeline

    model = manifest["ica_tube"]
    surface = next(s for s in model["surfaces"] if s["stats"]["boundary_loops"] > 0 and "raw" not in s["file"])
    linear = run_pipeline(data_dir / surface["file"], until="volume", scale=model["scale_to_mm"], rel=0.5)
    assert {b.data.dtype for b in linear.volume.cells + linear.volume.facets} == {np.dtype(np.int32)}
    quadratic = run_pipeline(data_dir / surface["file"], scale=model["scale_to_mm"], rel=0.5)
    assert {b.data.dtype for b in quadratic.volume.cells + quadratic.volume.facets} == {np.dtype(np.int32)}


def test_the_child_peak_is_the_childs_own_not_its_parents(tmp_path, monkeypatch):
    """getrusage would report the parent's 512 MB for a child that holds almost nothing."""
    from vascfem.base import memory
    from vascfem.volume.child import run_child

    (tmp_path / "tiny_child.py").write_text(
        "import sys\nimport numpy as np\nfrom pathlib import Path\n"
        "if __name__ == '__main__':\n"
        "    d = np.load(Path(sys.argv[1]) / 'in.npz')\n"
        "    np.savez(Path(sys.argv[1]) / 'out.npz', x=d['x'] + 1)\n")
    monkeypatch.setenv("PYTHONPATH", str(tmp_path))
    monkeypatch.setattr(memory, "CHILD_PEAKS", [])
    held = np.ones(2 ** 26)  # 512 MB, touched
    out = run_child("tiny_child", "Tiny", {"x": np.arange(3)}, 60, 0)
    np.testing.assert_array_equal(out["x"], [1, 2, 3])
    assert len(memory.CHILD_PEAKS) == 1 and 10 < memory.children_peak_mb() < 300 < held.nbytes / 2 ** 20
