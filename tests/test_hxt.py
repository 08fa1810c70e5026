"""The HXT child's hand-back (int32 tets over the input points first) and HXT with two threads (valid, reproducible)."""

import numpy as np
import pytest
from volume_fixtures import bifurcation

from vascfem.model import CellBlock
from vascfem.volume.core import mean_edge_lengths
from vascfem.volume.hxt import run_hxt
from vascfem.volume.measures import boundary_faces, tet_dihedral_angles, tet_volumes


def sorted_rows(a):
    return np.unique(np.sort(a, axis=1), axis=0)


def hxt(surface, threads):
    return run_hxt(surface.points, surface.triangles, 0.8 * mean_edge_lengths(surface.points, surface.triangles),
                   timeout=120, threads=threads)


def test_hxt_child_hands_back_int32_tets_over_the_input_points():
    surface = bifurcation(size=0.3)
    nodes, tets = hxt(surface, 1)
    assert tets.dtype == np.int32 and tets.shape[1] == 4
    assert np.array_equal(nodes[:surface.n_points], surface.points) and tets.max() == len(nodes) - 1
    bnd, over = boundary_faces([CellBlock("tetra", tets, np.ones(len(tets)))])
    assert over == 0 and np.array_equal(sorted_rows(bnd["triangle"]), sorted_rows(surface.triangles))


def test_two_threads_give_a_valid_core_of_the_same_size():
    """HXT with 2 threads: the surface kept exactly, every tet positive, no dihedral angle under 10°,
    within 2 % of the tets of one thread (its parallel insertion need not give the same mesh)."""
    surface = bifurcation(size=0.2)
    _, one = hxt(surface, 1)
    nodes, two = hxt(surface, 2)
    assert np.array_equal(nodes[:surface.n_points], surface.points)
    bnd, over = boundary_faces([CellBlock("tetra", two, np.ones(len(two)))])
    assert over == 0 and np.array_equal(sorted_rows(bnd["triangle"]), sorted_rows(surface.triangles))
    assert (tet_volumes(nodes, two) > 0).all() and tet_dihedral_angles(nodes, two).min() > 10
    assert abs(len(two) / len(one) - 1) < 0.02


@pytest.mark.slow
def test_two_threads_give_the_same_mesh_every_run():
    """Two 2-thread runs of a 0.55 M-tet core: the same nodes and tets (Mesh.Reproducible; without it three runs
    there gave three different meshes, 548 121-548 888 tets)."""
    surface = bifurcation(size=0.07)
    nodes, tets = hxt(surface, 2)
    again_nodes, again = hxt(surface, 2)
    assert np.array_equal(again_nodes, nodes) and np.array_equal(again, tets)


def test_the_thread_count_is_one_for_small_cores_every_core_for_large_ones_and_a_given_count_wins(monkeypatch):
    import vascfem.volume.hxt as hxt_module
    from vascfem.volume.core import tetrahedralize

    assert hxt_module.hxt_threads(hxt_module.HXT_PARALLEL_ABOVE) == 1
    assert hxt_module.hxt_threads(hxt_module.HXT_PARALLEL_ABOVE + 1) == 0
    assert hxt_module.hxt_threads(10 ** 7, threads=1) == 1 and hxt_module.hxt_threads(10, threads=2) == 2
    seen = []
    real = hxt_module.run_child

    def spy(module, mesher, arrays, *args, **kwargs):
        seen.append(dict(zip(arrays["option_names"], arrays["option_values"]))["General.NumThreads"])
        return real(module, mesher, arrays, *args, **kwargs)

    monkeypatch.setattr(hxt_module, "run_child", spy)
    surface = bifurcation(size=0.3)
    tetrahedralize(surface)
    tetrahedralize(surface, core_threads=2)
    monkeypatch.setattr(hxt_module, "HXT_PARALLEL_ABOVE", 10)
    tetrahedralize(surface)
    assert seen == [1, 2, 0]


@pytest.mark.parametrize("narrow_pass", [1 << 20, 7])
def test_the_renumbering_of_gmsh_tags_in_order_is_the_general_one(monkeypatch, narrow_pass):
    """Gmsh tags HXT's nodes 1..N in order (one pass: tags − 1, written over its buffer in passes of
    NARROW_PASS tags: one, or many, the first overlapping its input); nodes handed back in another
    order give the same mesh through the general renumbering (the input points first, then by tag)."""
    from vascfem.volume import hxt_child
    from vascfem.volume.hxt_child import renumbered

    monkeypatch.setattr(hxt_child, "NARROW_PASS", narrow_pass)

    rng = np.random.default_rng(3)
    n, count = 40, 300
    coords = rng.random((count, 3))
    tets = rng.integers(1, count + 1, (50, 4)).astype(np.uint64)
    tags = np.arange(1, count + 1, dtype=np.uint64)
    buffer = tets.ravel().copy()
    nodes, fast = renumbered(n, tags, coords.ravel(), buffer)
    assert np.shares_memory(fast, buffer)  # written over Gmsh's own buffer: no second table
    shuffle = rng.permutation(count)
    shuffled_nodes, general = renumbered(n, tags[shuffle], coords[shuffle].ravel(), tets.ravel().copy())
    assert fast.dtype == general.dtype == np.int32
    np.testing.assert_array_equal(fast, tets.astype(np.int64) - 1)
    np.testing.assert_array_equal(general, fast)
    np.testing.assert_array_equal(shuffled_nodes, nodes)


def _postview_list_data(axes, values):
    """Gmsh "SH" list data of the grid: one hexahedron per cell (corners in Gmsh's order), trilinear inside."""
    from vascfem.volume.hxt_size import CORNER

    dims = values.shape
    ijk = np.stack(np.meshgrid(*[np.arange(d - 1) for d in dims], indexing="ij"), axis=-1).reshape(-1, 1, 3)
    corner = ijk + CORNER
    xyz = [axes[k][corner[..., k]] for k in range(3)]
    data = np.concatenate([*xyz, values[corner[..., 0], corner[..., 1], corner[..., 2]]], axis=1)
    return len(corner), data.ravel()


def test_the_compiled_size_is_gmshs_postview_field_over_the_grid_bit_for_bit():
    """hxt_size's callback against Gmsh's PostView field over the same grid (as list data, probed): the
    same bits at random points inside the cells; on a grid plane (two cells hold the point, Gmsh's pick
    follows its octree) the same value to rounding, and counted; outside the grid, counted."""
    import ctypes

    from vascfem.base.gmsh_session import gmsh_model
    from vascfem.volume import hxt_size
    from vascfem.volume.hxt import size_grid

    surface = bifurcation(size=0.3)
    axes, values = size_grid(surface.points, 0.8 * mean_edge_lengths(surface.points, surface.triangles), 2000)
    values = values * np.random.default_rng(5).uniform(0.5, 1.5, values.shape)  # no smooth field: every corner counts
    grid = hxt_size.packed(axes, values)
    size_at = ctypes.CFUNCTYPE(ctypes.c_double, ctypes.c_int, ctypes.c_int, ctypes.c_double, ctypes.c_double,
                               ctypes.c_double, ctypes.c_double, ctypes.c_void_p)(hxt_size.grid_size.address)
    lo, hi = np.array([a[0] for a in axes]), np.array([a[-1] for a in axes])
    rng = np.random.default_rng(7)
    inside = lo + rng.random((3000, 3)) * (hi - lo)
    on_plane = lo + rng.random((50, 3)) * (hi - lo)
    on_plane[:, 0] = axes[0][rng.integers(1, len(axes[0]) - 1, len(on_plane))]
    with gmsh_model("probe") as gmsh:
        view = gmsh.view.add("size")
        gmsh.view.addListData(view, "SH", *_postview_list_data(axes, values))
        for points, exact in ((inside, True), (on_plane, False)):
            gmsh_values = np.array([gmsh.view.probe(view, *p)[0][0] for p in points])
            ours = np.array([size_at(3, 1, *p, 1e22, grid.ctypes.data) for p in points])
            if exact:
                np.testing.assert_array_equal(ours, gmsh_values)
            else:
                np.testing.assert_allclose(ours, gmsh_values, rtol=1e-14)
    assert hxt_size.events(grid)[1] == 0 and 0 < hxt_size.events(grid)[0] <= len(on_plane)
    corner = size_at(3, 1, *(hi + 1), 1e22, grid.ctypes.data)  # moved onto the grid's far corner
    assert corner == pytest.approx(values[-1, -1, -1], rel=1e-14)
    assert hxt_size.events(grid)[1] == 1
    assert size_at(3, 1, *inside[0], 0.01, grid.ctypes.data) == 0.01  # the smaller of Gmsh's other size and the grid's
