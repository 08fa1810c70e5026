"""The linear volume mesh (prism layer + TetGen or HXT core): validity, conformity, exact boundary,
exact volume, on gmsh tubes and on real vessels, plus the refusals of bad input."""

import json

import numpy as np
import pytest

from vascfem.errors import BadInputError, MeshingError, VerificationError
from vascfem.model import CellBlock, Surface
from vascfem.geometry.topology import signed_volume, triangle_areas, unique_edges
from vascfem.volume.build import build_volume
from vascfem.volume.child import MesherCrashed
from vascfem.volume.core import mean_edge_lengths, tetrahedralize
from vascfem.volume.hxt import run_hxt
from vascfem.volume.measures import (boundary_faces, tet_dihedral_angles, tet_volumes, wedge_jacobian_lower_bound,
                                     wedge_volumes)
from vascfem.volume.tetgen import run_tetgen

from volume_fixtures import bent_tube, bifurcation, cylinder, graded_cylinder, pymeshlab_capped


def sorted_rows(a):
    s = np.sort(a, axis=1)
    return s[np.lexsort(s.T[::-1])]


def assert_valid_mesh(mesh, surface, n_layers, split=False):
    """Check everything issue 5 asks of a linear volume mesh of `surface`."""
    x = mesh.points
    volume = 0.0
    for b in mesh.cells:
        if b.type == "tetra":
            v = tet_volumes(x, b.data)
        else:
            assert (wedge_jacobian_lower_bound(x, b.data) > 0).all()
            v = wedge_volumes(x, b.data)
        assert (v > 0).all(), f"non-positive {b.type}"
        volume += v.sum()
    # Conforming: no face in more than two cells; the one-cell faces are exactly the facets.
    bnd, over = boundary_faces(mesh.cells)
    assert over == 0
    for face_type, faces in bnd.items():
        block = mesh.block(face_type)
        facets = block.data if block is not None else faces[:0]
        assert np.array_equal(sorted_rows(faces), sorted_rows(facets)), face_type
        # oriented outward: each facet appears with the winding of its cell's outward face
        key = {tuple(r) for r in faces.tolist()}
        rolled = {tuple(np.roll(r, k)) for r in facets.tolist() for k in range(len(r))}
        assert key <= rolled
    # Wall facets are the input wall triangles, row for row; caps are covered.
    tri = mesh.block("triangle")
    wall_in = surface.triangles[surface.ids == 1]
    assert np.array_equal(tri.data[tri.tags == 1], wall_in)
    for cap in np.unique(surface.ids[surface.ids > 1]):
        area_in = triangle_areas(surface.points, surface.triangles[surface.ids == cap]).sum()
        area = triangle_areas(x, tri.data[tri.tags == cap]).sum()
        quads = mesh.block("quad")
        if quads is not None:
            q = quads.data[quads.tags == cap]
            area += triangle_areas(x, q[:, [0, 1, 2]]).sum() + triangle_areas(x, q[:, [0, 2, 3]]).sum()
        assert area == pytest.approx(area_in, rel=1e-9)
    assert volume == pytest.approx(signed_volume(surface.points, surface.triangles), rel=1e-9)
    # Every wall triangle carries a full column of n_layers prisms (3 tets each when split).
    layer_cells = sum(int((b.tags == 2).sum()) for b in mesh.cells)
    assert layer_cells == (3 if split else 1) * n_layers * len(wall_in)
    if n_layers and not split:
        wedges = mesh.block("wedge").data
        assert np.array_equal(wedges[:len(wall_in), [0, 2, 1]], wall_in)


@pytest.fixture(scope="module", params=["cylinder", "bent_tube", "bifurcation"])
def fixture_surface(request):
    make = {"cylinder": lambda: cylinder(size=0.3), "bent_tube": lambda: bent_tube(size=0.15),
            "bifurcation": lambda: bifurcation(size=0.25)}[request.param]
    return make()


@pytest.mark.parametrize("core_mesher", ["tetgen", "hxt"])
def test_prism_layer_and_core_on_gmsh_tubes(fixture_surface, core_mesher):
    mesh, report = build_volume(fixture_surface, boundary_layer=3, core_mesher=core_mesher)
    assert_valid_mesh(mesh, fixture_surface, 3)
    assert {"wedge", "tetra"} == {b.type for b in mesh.cells}
    assert report["n_wedge"] == 3 * int((fixture_surface.ids == 1).sum())
    assert report["volume_rel_error"] < 1e-9
    assert report["core_tet_min_dihedral_deg"] > 0 and 0 < report["prism_min_scaled_jacobian"] <= 1
    json.dumps(report)


def test_split_layer_is_all_tets_and_conforming(fixture_surface):
    mesh, report = build_volume(fixture_surface, boundary_layer=2, tetrahedralize_bl=True)
    assert [b.type for b in mesh.cells] == ["tetra"] and [b.type for b in mesh.facets] == ["triangle"]
    assert_valid_mesh(mesh, fixture_surface, 2, split=True)
    assert report["layer_tet_min_dihedral_deg"] > 0


def test_no_layer_gives_an_all_tet_mesh_on_the_input_surface():
    surface = cylinder(size=0.35)
    mesh, report = build_volume(surface, boundary_layer=0)
    assert_valid_mesh(mesh, surface, 0)
    assert np.array_equal(mesh.points[:surface.n_points], surface.points)
    assert sorted_rows(mesh.block("triangle").data).tolist() == sorted_rows(surface.triangles).tolist()


@pytest.mark.parametrize("core_mesher", ["tetgen", "hxt"])
def test_core_follows_the_local_surface_edge_length(core_mesher):
    """A tube whose wall edges grow 3x from one end to the other: the core tets away from the wall
    are about 2x shorter at the fine end than at the coarse end (under one global size bound they
    would be alike), and at both ends their edges are 1.0-1.6x the size volume_factor x the nearest
    surface point's mean edge length (TetGen's size bounds the circumradius; median 1.27x; HXT's
    size is scaled to match), whichever core mesher."""
    from scipy.spatial import cKDTree

    surface = graded_cylinder(radius=1.0, length=4.0, fine=0.12, coarse=0.36)
    mesh, _ = build_volume(surface, boundary_layer=3, volume_factor=0.8, core_mesher=core_mesher)
    tets = mesh.block("tetra")
    p = mesh.points[tets.data[tets.tags == 1]]
    centre = p.mean(axis=1)
    edge = np.linalg.norm(p[:, [0, 0, 0, 1, 1, 2]] - p[:, [1, 2, 3, 2, 3, 3]], axis=2).mean(axis=1)
    edges, _ = unique_edges(surface.triangles)
    length = np.linalg.norm(surface.points[edges[:, 0]] - surface.points[edges[:, 1]], axis=1)
    local_h = (np.bincount(edges.ravel(), np.repeat(length, 2), surface.n_points)
               / np.bincount(edges.ravel(), minlength=surface.n_points))
    ratio = edge / (0.8 * local_h[cKDTree(surface.points).query(centre)[1]])
    inside = np.hypot(centre[:, 0], centre[:, 1]) < 0.6
    fine, coarse = inside & (centre[:, 2] < 1.0), inside & (centre[:, 2] > 3.0)
    assert np.median(edge[fine]) < 0.6 * np.median(edge[coarse])
    for end in (fine, coarse):
        assert 1.0 < np.median(ratio[end]) < 1.6


def test_tetgen_crash_and_hang_become_meshing_errors(monkeypatch):
    import subprocess
    import sys

    surface = cylinder(size=0.5)
    broken = surface.triangles.copy()
    broken[0, 0] = 10**7  # a vertex id out of range: TetGen makes no mesh
    with pytest.raises(MeshingError, match="TetGen"):
        run_tetgen(surface.points, broken, "pYQ", timeout=60)
    popen = subprocess.Popen
    with monkeypatch.context() as patch:  # a child that dies of a segfault, as TetGen may
        patch.setattr(subprocess, "Popen", lambda command, **kw: popen(
            [sys.executable, "-c", "import ctypes; ctypes.string_at(0)"], **kw))
        with pytest.raises(MeshingError, match="TetGen failed .*exit code -11"):
            run_tetgen(surface.points, surface.triangles, "pYQ", timeout=60)
    with pytest.raises(MeshingError, match="did not finish"):
        run_tetgen(surface.points, surface.triangles, "pq1.1/10YQa0.000001", timeout=0.5)


def test_hxt_core_keeps_the_surface_exactly_with_no_slivers():
    """HXT on a bifurcation: the surface points come back first and bitwise unchanged, the boundary
    faces are exactly the input triangles (no Steiner point on the surface), every tet is positive,
    the mesh is conforming and fills the enclosed volume; its least dihedral angle is over 10°; it
    has about as many tets as TetGen's core (the same size semantics)."""
    surface = bifurcation(size=0.25)
    nodes, tets = tetrahedralize(surface, core_mesher="hxt")
    assert np.array_equal(nodes[:surface.n_points], surface.points)
    bnd, over = boundary_faces([CellBlock("tetra", tets, np.ones(len(tets)))])
    assert over == 0 and np.array_equal(sorted_rows(bnd["triangle"]), sorted_rows(surface.triangles))
    volume = tet_volumes(nodes, tets)
    assert (volume > 0).all()
    assert volume.sum() == pytest.approx(signed_volume(surface.points, surface.triangles), rel=1e-12)
    assert tet_dihedral_angles(nodes, tets).min() > 10
    _, tetgen_tets = tetrahedralize(surface, core_mesher="tetgen")
    assert 0.7 < len(tets) / len(tetgen_tets) < 1.3


def test_hxt_crash_and_hang_become_meshing_errors(monkeypatch):
    import subprocess
    import sys

    surface = cylinder(size=0.5)
    sizes = 0.8 * mean_edge_lengths(surface.points, surface.triangles)
    broken = surface.triangles.copy()
    broken[0, 0] = 10**7  # a vertex id out of range
    with pytest.raises(MeshingError, match="HXT failed"):
        run_hxt(surface.points, broken, sizes, timeout=60)
    popen = subprocess.Popen
    with monkeypatch.context() as patch:
        patch.setattr(subprocess, "Popen", lambda command, **kw: popen(
            [sys.executable, "-c", "import ctypes; ctypes.string_at(0)"], **kw))
        with pytest.raises(MesherCrashed, match="HXT failed .*exit code -11"):
            run_hxt(surface.points, surface.triangles, sizes, timeout=60)
    with pytest.raises(MeshingError, match="HXT did not finish") as hang:
        run_hxt(surface.points, surface.triangles, sizes / 50, timeout=0.5)
    assert not isinstance(hang.value, MesherCrashed)  # a hang is not a crash: no fallback to TetGen


def test_a_crashed_hxt_falls_back_to_tetgen_with_a_warning_and_a_hang_does_not(monkeypatch):
    """Never refuse a vessel for HXT's crash: TetGen meshes the core (the mesh it makes itself) and a
    warning names the fallback; HXT's timeout is not a crash and stays an error."""
    from vascfem.volume import hxt

    surface = cylinder(radius=1.0, length=2.0, size=0.4)
    _, tetgen_tets = tetrahedralize(surface, core_mesher="tetgen")

    def crashed(*args, **kwargs):
        raise MesherCrashed("HXT failed on 100 triangles (exit code -11); check the surface for self-intersections")

    monkeypatch.setattr(hxt, "run_hxt", crashed)
    said = []
    nodes, tets = tetrahedralize(surface, warn=said.append)
    np.testing.assert_array_equal(tets, tetgen_tets)
    assert len(said) == 1 and "HXT failed" in said[0] and "meshed with TetGen instead" in said[0]
    mesh, report = build_volume(surface, boundary_layer=2)
    assert_valid_mesh(mesh, surface, 2)
    assert "HXT failed" in report["core_fallback"] and "meshed with TetGen instead" in report["core_fallback"]
    with pytest.warns(UserWarning, match="meshed with TetGen instead"):  # the default warn
        tetrahedralize(surface)

    def hung(*args, **kwargs):
        raise MeshingError("HXT did not finish within 1 s on 100 triangles")

    monkeypatch.setattr(hxt, "run_hxt", hung)
    with pytest.raises(MeshingError, match="HXT did not finish"):
        tetrahedralize(surface, warn=said.append)
    assert len(said) == 1


def test_the_pipeline_warns_of_the_tetgen_fallback(monkeypatch, manifest, data_dir):
    """HXT's crash in a pipeline run: the mesh is made (TetGen's core) and the run's warnings name the fallback."""
    from vascfem.pipeline import run_pipeline
    from vascfem.volume import hxt

    def crashed(*args, **kwargs):
        raise MesherCrashed("HXT failed on 100 triangles (exit code -11)")

    monkeypatch.setattr(hxt, "run_hxt", crashed)
    model = manifest["ica_tube"]
    surface = next(s for s in model["surfaces"] if s["stats"]["boundary_loops"] > 0 and "raw" not in s["file"])
    run = run_pipeline(data_dir / surface["file"], until="volume", scale=model["scale_to_mm"], rel=0.5)
    assert run.volume.block("tetra") is not None
    assert [w for w in run.warnings if "meshed with TetGen instead" in w]


def test_bad_input_is_refused_with_a_clear_error():
    surface = cylinder(size=0.35)
    with pytest.raises(BadInputError, match="not closed"):
        build_volume(Surface(surface.points, surface.triangles[surface.ids != 3], surface.ids[surface.ids != 3]))
    crossing = surface.copy()
    wall_vertex = surface.triangles[surface.ids == 1][0, 0]
    crossing.points[wall_vertex, :2] *= -1.5  # pushed through the opposite wall
    with pytest.raises(BadInputError, match="self-intersects"):
        build_volume(crossing)
    with pytest.raises(VerificationError, match="less than --layer-coverage-min 0.5"):
        build_volume(surface, bl_thickness=40.0, layer_coverage_min=0.5)
    with pytest.raises(BadInputError):
        build_volume(surface, boundary_layer=-1)


# --- real vessels: capped by vascfem.surface.capping, remeshed isotropically by pymeshlab -----------------

def prepared_vessel(data_dir, manifest, model, coarsen):
    """Return the capped, outward, isotropically remeshed surface of a shared model."""
    m = manifest[model]
    return pymeshlab_capped(data_dir / m["surfaces"][0]["file"], m["scale_to_mm"], coarsen)


@pytest.mark.slow
@pytest.mark.parametrize("model, coarsen", [("carotid_bifurcation", 1.6), ("abdominal_aorta", 2.0)])
def test_real_vessels_with_three_sublayers(data_dir, manifest, model, coarsen):
    surface = prepared_vessel(data_dir, manifest, model, coarsen)
    mesh, report = build_volume(surface, boundary_layer=3)
    assert_valid_mesh(mesh, surface, 3)
    assert report["bl_min_factor"] >= 0.1
    if model == "carotid_bifurcation":
        split, _ = build_volume(surface, boundary_layer=3, tetrahedralize_bl=True)
        assert_valid_mesh(split, surface, 3, split=True)


def test_gmsh_reads_our_msh_and_agrees(tmp_path):
    gmsh = pytest.importorskip("gmsh")
    exporters = pytest.importorskip("exporters")
    surface = cylinder(size=0.4)
    mesh, _ = build_volume(surface, boundary_layer=2)
    mesh.facet_names = {1: "wall", 2: "inlet", 3: "outlet_1"}
    path = tmp_path / "tube.msh"
    exporters.write(path, mesh)
    gmsh.initialize(["-noenv"])
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.open(str(path))
        counts = {}
        for dim in (2, 3):
            types, tags, _ = gmsh.model.mesh.getElements(dim)
            for t, tg in zip(types, tags):
                name = gmsh.model.mesh.getElementProperties(t)[0].split()[0].lower()
                counts[name] = counts.get(name, 0) + len(tg)
                if dim == 3:
                    q = gmsh.model.mesh.getElementQualities(tg, "minDetJac")
                    assert (np.asarray(q) > 0).all()
        groups = {gmsh.model.getPhysicalName(d, t) for d, t in gmsh.model.getPhysicalGroups()}
    finally:
        gmsh.finalize()
    assert counts["tetrahedron"] == len(mesh.block("tetra").data)
    assert counts["prism"] == len(mesh.block("wedge").data)
    assert counts["triangle"] == len(mesh.block("triangle").data)
    assert counts["quadrilateral"] == len(mesh.block("quad").data)
    assert {"wall", "inlet", "outlet_1"} <= groups


def test_closed_surface_without_caps_gets_a_layer_and_no_quads():
    from volume_fixtures import _occ_surface

    sphere = _occ_surface(lambda occ: occ.addSphere(0, 0, 0, 1.0), 0.35)
    mesh, _ = build_volume(sphere, boundary_layer=2)
    assert_valid_mesh(mesh, sphere, 2)
    assert [b.type for b in mesh.facets] == ["triangle"]


@pytest.mark.parametrize("boundary_layer", [0, 2])
def test_a_core_that_loses_a_tet_fails_the_mesh_check_and_is_named(monkeypatch, boundary_layer):
    """build_volume leaves the core's surface test to the whole-mesh check, which must catch the loss
    and then name the core mesher."""
    from vascfem.volume import hxt

    def lossy(*args, **kwargs):
        nodes, tets = run_hxt(*args, **kwargs)
        return nodes, tets[1:]

    monkeypatch.setattr(hxt, "run_hxt", lossy)
    with pytest.raises(MeshingError, match="HXT did not keep the surface"):
        build_volume(cylinder(radius=1.0, length=2.0, size=0.4), boundary_layer=boundary_layer)


@pytest.mark.parametrize("boundary_layer", [0, 2])
def test_the_core_orientation_is_read_off_its_first_tet_and_an_inverted_tet_fails_the_mesh_check(monkeypatch,
                                                                                                   boundary_layer):
    """build_volume leaves the tets' signs to the whole-mesh check (their volumes computed once): a core
    handed back inverted as a whole gives the same cells, flipped; one inverted tet fails the check."""
    from vascfem.volume import hxt

    surface = cylinder(radius=1.0, length=2.0, size=0.4)
    mesh, _ = build_volume(surface, boundary_layer=boundary_layer)

    def inverted(*args, **kwargs):
        nodes, tets = run_hxt(*args, **kwargs)
        return nodes, tets[:, [1, 0, 2, 3]]

    monkeypatch.setattr(hxt, "run_hxt", inverted)
    again, _ = build_volume(surface, boundary_layer=boundary_layer)
    assert_valid_mesh(again, surface, boundary_layer)
    np.testing.assert_array_equal(again.points, mesh.points)
    np.testing.assert_array_equal(sorted_rows(again.block("tetra").data), sorted_rows(mesh.block("tetra").data))

    def one_inverted(*args, **kwargs):
        nodes, tets = run_hxt(*args, **kwargs)
        tets = tets.copy()
        tets[len(tets) // 2] = tets[len(tets) // 2, [1, 0, 2, 3]]
        return nodes, tets

    monkeypatch.setattr(hxt, "run_hxt", one_inverted)
    with pytest.raises(MeshingError, match="non-positive cells"):
        build_volume(surface, boundary_layer=boundary_layer)


def test_boundary_faces_are_the_faces_of_one_cell_in_table_order():
    """Two tets sharing face (1, 2, 3) and a wedge on tet 0's face (0, 1, 2): the boundary faces are the
    faces met once, listed face by face of the table over the cells (a plain loop gives the reference)."""
    from vascfem.volume.measures import face_node_table

    cells = [CellBlock("tetra", np.array([[0, 1, 2, 3], [4, 1, 3, 2]]), np.ones(2, dtype=np.int32)),
             CellBlock("wedge", np.array([[0, 1, 2, 5, 6, 7]]), np.full(1, 2, dtype=np.int32))]
    listed = [(t, tuple(b.data[i, local])) for b in cells for t, local in face_node_table(b.type) for i in range(len(b.data))]
    seen = [tuple(sorted(f)) for _, f in listed]
    faces, over = boundary_faces(cells)
    assert over == 0 and set(faces) == {"triangle", "quad"}
    for face_type in faces:
        expected = [f for (t, f), key in zip(listed, seen) if t == face_type and seen.count(key) == 1]
        np.testing.assert_array_equal(faces[face_type], expected)
    assert len(faces["triangle"]) == 2 * 4 - 2 - 1 + 1 and len(faces["quad"]) == 3
    _, over = boundary_faces(cells + [cells[0]])
    assert over == 4 + 3  # the rows of face (1, 2, 3), now in four tets, and of (0, 1, 2), in two tets and the wedge


def test_face_counts_split_over_threads_are_the_counts_of_the_sorted_corners(monkeypatch):
    """face_counts buckets the instances in ranges of cells (one per thread): with ranges of a few cells
    each, the counts are those of a plain sort of the corner sets, and the boundary faces the same."""
    from vascfem.geometry import parallel
    from vascfem.volume import measures

    surface = bifurcation(size=0.4)
    mesh, _ = build_volume(surface, boundary_layer=2)
    faces = [(b.data, local[:3]) for b in mesh.cells for t, local in measures.face_node_table(b.type) if t == "triangle"]
    keys = np.sort(np.concatenate([data[:, corners] for data, corners in faces]).astype(np.int64), axis=1)
    _, inverse, count = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    whole = measures.face_counts(faces)
    np.testing.assert_array_equal(whole, count[inverse.ravel()])
    twice = mesh.cells + [mesh.cells[-1]]  # the wedges twice: faces in three and four cells
    results = [measures.boundary_faces(mesh.cells), measures.boundary_faces(twice)]
    assert results[0][1] == 0 < results[1][1]
    monkeypatch.setattr(measures, "ranges", lambda n: parallel.ranges(n, min_items=1, threads=7))
    np.testing.assert_array_equal(measures.face_counts(faces), whole)
    for cells, (bnd, over) in zip([mesh.cells, twice], results):
        split, split_over = measures.boundary_faces(cells)
        assert split_over == over and split.keys() == bnd.keys()
        assert all(np.array_equal(split[t], bnd[t]) for t in bnd)


def test_threaded_and_fused_cell_measures_equal_the_plain_ones(monkeypatch):
    """tet_volumes over ranges of tets and the least dihedral angle per tet (one pass; 0° for a flat
    tet) equal the whole-table volumes and the row minima of all six angles, also both from one pass."""
    from vascfem.geometry import parallel
    from vascfem.volume import measures

    surface = bifurcation(size=0.3)
    nodes, tets = tetrahedralize(surface)
    tets = np.concatenate([tets, [[0, 0, 1, 2]]])  # a flat tet
    whole = tet_volumes(nodes, tets)
    least = measures.tet_min_dihedral_angles(nodes, tets)
    angles = tet_dihedral_angles(nodes, tets).min(axis=1)
    np.testing.assert_array_equal(least, angles)
    assert least[-1] == 0 and (least[:-1] > 10).all()
    volumes, least_too = measures.tet_volumes_and_min_dihedral_angles(nodes, tets)  # one pass for both
    np.testing.assert_array_equal(volumes, whole)
    np.testing.assert_array_equal(least_too, least)
    monkeypatch.setattr(measures, "run_ranges", lambda work, n: parallel.run_parts(
        work, parallel.ranges(n, min_items=1, threads=5)))
    np.testing.assert_array_equal(tet_volumes(nodes, tets), whole)


def test_the_layer_measured_while_the_core_meshes_gives_the_same_check():
    """build_volume measures the prisms while HXT runs: check_volume_mesh with those measures gives
    the report it gives measuring everything itself."""
    from vascfem.volume import build

    surface = cylinder(size=0.4)
    mesh, report = build_volume(surface, boundary_layer=2)
    enclosed = signed_volume(surface.points, surface.triangles)
    own = build.check_volume_mesh(mesh, enclosed)
    layer = build.cell_measures(mesh.points, mesh.block("wedge"))
    assert build.check_volume_mesh(mesh, enclosed, layer) == own
    assert {k: report[k] for k in own} == own


def test_the_size_grid_carries_the_size_of_the_nearest_point():
    """The sliding-midpoint k-d tree's nearest surface point per grid node is the brute-force one."""
    from vascfem.volume.hxt import size_grid

    surface = bifurcation(size=0.3)
    sizes = np.random.default_rng(0).uniform(0.1, 1.0, surface.n_points)
    axes, values = size_grid(surface.points, sizes, 2000)
    nodes = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    nearest = np.argmin(((nodes[:, None] - surface.points[None]) ** 2).sum(axis=2), axis=1)
    np.testing.assert_array_equal(values.ravel(), sizes[nearest])


def test_an_early_child_waits_for_its_input_and_ends_when_closed_without_it():
    """HXT's child starts before its input exists (its imports beside the layer's growth): given the
    input later it meshes, `meanwhile` runs while it does; closed without input it ends at once."""
    from vascfem.volume import hxt

    unused = hxt.start_child()
    unused.close()
    assert unused.process.returncode is not None and not unused.folder.exists()
    surface = cylinder(size=0.5)
    child = hxt.start_child()
    seen = []
    nodes, tets = hxt.run_hxt(surface.points, surface.triangles, 0.8 * mean_edge_lengths(surface.points, surface.triangles),
                              timeout=120, child=child, meanwhile=lambda: seen.append(child.process.poll()))
    assert seen == [None] and child.process.returncode == 0 and not child.folder.exists()
    assert np.array_equal(nodes[:surface.n_points], surface.points) and (tet_volumes(nodes, tets) > 0).all()
