"""The HXT child's hand-back (int32 tets over the input points first) and HXT with two threads."""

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
