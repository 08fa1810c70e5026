"""Reference elements and certified det J bounds: exact reproduction, exact bounds of affine
elements, an inversion that sampling misses, and agreement with Gmsh's own bound."""

import gmsh
import numpy as np
import pytest

from vascfem.model import CellBlock, VolumeMesh
from vascfem.highorder import bernstein
from vascfem.highorder import tetra
from vascfem.highorder import wedge
from vascfem.highorder.jacobian import det_jacobian, element_volumes, jacobian_bounds, local_bounds
from verification.jacobian import jacobian_suite

FAMILY = {"tetra": tetra, "tetra10": tetra, "wedge": wedge, "wedge18": wedge}
GMSH_TYPE = {"tetra": 4, "tetra10": 11, "wedge": 6, "wedge18": 13}

HIDDEN_INVERSION = np.array([
    [0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0],
    [0.49, -1.14, 0.02], [0.66, 0.91, 0.55], [0.4, 0.91, -0.62],
    [0.08, -0.34, 0.3], [-0.01, 0.17, -0.24], [0.74, -0.58, 1.1],
])
"""A tet10 with det J > 0 at its 10 nodes and at the 4- and 5-point quadrature points, inverted between them."""


def reference_points(cell_type, n, rng):
    """Return n random points of the reference element."""
    p = rng.random((4 * n, 3))
    if FAMILY[cell_type] is tetra:
        p = p[p.sum(axis=1) <= 1]
    else:
        p = p[p[:, :2].sum(axis=1) <= 1]
        p[:, 2] = 2 * p[:, 2] - 1
    return p[:n]


def gmsh_min_det_jacobian(points, blocks):
    """Return Gmsh's minDetJac per cell of each (cell_type, cells) block, loaded through the API."""
    gmsh.initialize(["-noenv"])
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add("check")
        tag = gmsh.model.addDiscreteEntity(3)
        gmsh.model.mesh.addNodes(3, tag, np.arange(1, len(points) + 1), np.asarray(points).ravel())
        out, first = [], 1
        for cell_type, cells in blocks:
            tags = np.arange(first, first + len(cells))
            gmsh.model.mesh.addElementsByType(tag, GMSH_TYPE[cell_type], tags, np.asarray(cells).ravel() + 1)
            out.append(tags)
            first += len(cells)
        return [np.array(gmsh.model.mesh.getElementQualities(t, "minDetJac")) for t in out]
    finally:
        gmsh.finalize()


@pytest.mark.parametrize("cell_type", ["tetra", "tetra10", "wedge", "wedge18"])
def test_shape_functions_interpolate_and_sum_to_one(cell_type):
    family, rng = FAMILY[cell_type], np.random.default_rng(0)
    nodes = family.NODES[cell_type]
    assert np.allclose(family.shape(cell_type, nodes), np.eye(len(nodes)), atol=1e-14)
    xi = reference_points(cell_type, 50, rng)
    assert np.allclose(family.shape(cell_type, xi).sum(axis=1), 1.0)
    assert np.allclose(family.shape_grad(cell_type, xi).sum(axis=1), 0.0, atol=1e-12)


@pytest.mark.parametrize("cell_type", ["tetra10", "wedge18"])
def test_quadratic_fields_reproduced_exactly(cell_type):
    """Every polynomial of total degree 2 in the physical coordinates of an affine element, and its
    gradient, is reproduced exactly by the nodal interpolant."""
    family, rng = FAMILY[cell_type], np.random.default_rng(1)
    a, b = rng.standard_normal((3, 3)) + 2 * np.eye(3), rng.standard_normal(3)
    c, g, h = rng.standard_normal(), rng.standard_normal(3), rng.standard_normal((3, 3))
    h = h + h.T

    def field(x):
        return c + x @ g + np.einsum("...i,ij,...j->...", x, h, x)

    xi = reference_points(cell_type, 40, rng)
    x = xi @ a.T + b
    nodal = field(family.NODES[cell_type] @ a.T + b)
    assert np.allclose(family.shape(cell_type, xi) @ nodal, field(x), atol=1e-12)
    grad_ref = np.einsum("sn,n->s", family.shape_grad(cell_type, xi)[..., 0], nodal)
    assert np.allclose(grad_ref, (g + 2 * x @ h) @ a[:, 0], atol=1e-11)


@pytest.mark.parametrize("cell_type", ["tetra", "tetra10", "wedge", "wedge18"])
def test_bound_of_affine_element_is_its_constant_det(cell_type):
    family, rng = FAMILY[cell_type], np.random.default_rng(2)
    maps = rng.standard_normal((20, 3, 3)) + 3 * np.eye(3)
    x = np.einsum("eij,nj->eni", maps, family.NODES[cell_type]) + rng.standard_normal((20, 1, 3))
    lower, upper, sampled = local_bounds(x, cell_type)
    det = np.linalg.det(maps)
    assert np.allclose(lower, det, rtol=1e-12) and np.allclose(upper, det, rtol=1e-12)
    assert np.allclose(sampled, det, rtol=1e-12)


def test_hidden_inversion_is_caught():
    """Sampling det J at the nodes and at the quadrature points finds it positive everywhere; the
    element is inverted in between, and its Bézier bound says so."""
    a, b = 0.5854101966249685, 0.1381966011250105
    gauss4 = np.array([[b, b, b], [a, b, b], [b, a, b], [b, b, a]])
    keast5 = np.array([[0.25, 0.25, 0.25], [0.5, 1 / 6, 1 / 6], [1 / 6, 0.5, 1 / 6], [1 / 6, 1 / 6, 0.5],
                       [1 / 6, 1 / 6, 1 / 6]])
    x = HIDDEN_INVERSION[None]
    samples = det_jacobian(x, "tetra10", np.vstack([tetra.NODES["tetra10"], gauss4, keast5]))
    assert samples.min() > 1.0
    dense = det_jacobian(x, "tetra10", reference_points("tetra10", 20000, np.random.default_rng(3)))
    assert dense.min() < -1.0
    lower, upper = jacobian_bounds(HIDDEN_INVERSION, np.arange(10)[None], "tetra10")
    assert lower[0] <= dense.min() and upper[0] >= dense.max()
    assert gmsh_min_det_jacobian(HIDDEN_INVERSION, [("tetra10", np.arange(10)[None])])[0][0] < 0


@pytest.mark.parametrize("cell_type", ["tetra10", "wedge18", "wedge"])
def test_bounds_bracket_dense_samples_and_agree_with_gmsh(cell_type):
    """Random curved elements, some inverted: lower <= every sampled det J <= upper; the sign of
    our bound equals the sign of Gmsh's minDetJac on every element, and with rtol = 1 % the values
    of valid elements agree with Gmsh's (both approximate the true minimum from below)."""
    family, rng = FAMILY[cell_type], np.random.default_rng(4)
    nodes = family.NODES[cell_type]
    x = nodes[None] + 0.1 * rng.standard_normal((400, len(nodes), 3))
    if cell_type == "wedge":
        x = nodes[None] + 0.3 * rng.standard_normal((400, len(nodes), 3))
    lower, upper, sampled = local_bounds(x, cell_type, rtol=0.01)
    dense = det_jacobian(x, cell_type, reference_points(cell_type, 3000, rng))
    assert (lower <= dense.min(axis=1) + 1e-12).all() and (upper >= dense.max(axis=1) - 1e-12).all()
    assert (lower <= sampled).all()
    ours = gmsh_min_det_jacobian(x.reshape(-1, 3), [(cell_type, np.arange(x.shape[0] * x.shape[1]).reshape(x.shape[:2]))])[0]
    assert 0.1 < (ours < 0).mean() < 0.9
    assert ((lower > 0) == (ours > 0)).all()
    valid = lower > 0
    assert np.allclose(lower[valid], ours[valid], rtol=0, atol=0.02 * upper[valid].max())


@pytest.mark.parametrize("threads", [1, 2])
def test_blockwise_bounds_of_a_mesh_flag_its_inverted_cells(monkeypatch, threads):
    """jacobian_bounds takes a mesh's cells block by block (here blocks of 7, over 1 or 2
    threads; full blocks compiled, the last one in numpy): the bounds of local_bounds of all the
    cells at once (to rounding: OpenBLAS adds the sums of blocks this small in other orders),
    inverted cells flagged."""
    import vascfem.highorder.jacobian as jacobian

    monkeypatch.setattr(jacobian, "CHUNK", 7)
    monkeypatch.setattr(jacobian, "THREADS", threads)
    nodes, rng = wedge.NODES["wedge18"], np.random.default_rng(6)
    x = nodes[None] + 0.02 * rng.standard_normal((40, len(nodes), 3))
    x[::5, 15] += [0.0, 0.0, 3.0]  # face node pulled through the top: inverted
    points, cells = x.reshape(-1, 3), np.arange(x.shape[0] * x.shape[1]).reshape(x.shape[:2])
    lower, upper = jacobian_bounds(points, cells, "wedge18")
    whole = local_bounds(x, "wedge18")
    assert np.allclose(lower, whole[0], rtol=1e-12, atol=0) and np.allclose(upper, whole[1], rtol=1e-12, atol=0)
    assert (lower[::5] <= 0).all() and (lower[1::5] > 0).all()
    dense = det_jacobian(x, "wedge18", reference_points("wedge18", 2000, rng))
    assert (dense[::5].min(axis=1) < 0).all()


def test_linear_wedge_det_is_not_constant():
    """A twisted wedge6: det J varies (degree 1 × 2); its bounds bracket the samples tightly."""
    x = wedge.CORNERS.copy()
    x[3:] += [[0.0, 0.0, 0.0], [0.0, 0.4, 0.0], [-0.4, 0.0, 0.0]]
    lower, upper, _ = local_bounds(x[None], "wedge", rtol=1e-3)
    dense = det_jacobian(x[None], "wedge", reference_points("wedge", 20000, np.random.default_rng(5)))[0]
    assert dense.max() - dense.min() > 0.1
    assert lower[0] <= dense.min() < lower[0] + 0.01 and upper[0] >= dense.max()


def test_subdivision_children_tile_the_parent():
    kids = tetra.subdivide(tetra.ROOT_DOMAIN[None])[0]
    vol = np.abs(np.linalg.det(kids[:, 1:] - kids[:, :1])) / 6
    assert np.allclose(vol, 1 / 48) and np.isclose(vol.sum(), tetra.REFERENCE_VOLUME)
    kids = wedge.subdivide(wedge.ROOT_DOMAIN[None])[0]
    e1, e2 = kids[:, 1] - kids[:, 0], kids[:, 2] - kids[:, 0]
    area = np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]) / 2
    assert np.isclose((area * (kids[:, 3, 1] - kids[:, 3, 0])).sum(), wedge.REFERENCE_VOLUME)


def test_bernstein_basis_is_a_partition_of_unity_and_integrates_exactly():
    rng = np.random.default_rng(6)
    lam = rng.dirichlet([1, 1, 1, 1], size=30)
    assert np.allclose(bernstein.bernstein(3, 3, lam).sum(axis=1), 1.0)
    assert (bernstein.bernstein(3, 3, lam) >= 0).all()
    assert np.allclose(wedge.bezier_basis("wedge18", reference_points("wedge18", 30, rng)).sum(axis=1), 1.0)


@pytest.mark.parametrize("cell_type", ["tetra10", "wedge18"])
def test_element_volume_is_exact_on_curved_elements(cell_type):
    """∫ det J from the Bézier coefficients equals a high-order Gauss quadrature (Duffy for the tet)."""
    family, rng = FAMILY[cell_type], np.random.default_rng(7)
    x = family.NODES[cell_type] + 0.08 * rng.standard_normal((len(family.NODES[cell_type]), 3))
    g, w = np.polynomial.legendre.leggauss(6)
    if cell_type == "tetra10":
        s = (g + 1) / 2
        a, b, c = np.meshgrid(s, s, s, indexing="ij")
        xi = np.stack([a, (1 - a) * b, (1 - a) * (1 - b) * c], -1).reshape(-1, 3)
        wt = (np.einsum("i,j,k->ijk", w, w, w) / 8 * ((1 - a) ** 2 * (1 - b))).ravel()
    else:
        s = (g + 1) / 2
        a, b, c = np.meshgrid(s, s, g, indexing="ij")
        xi = np.stack([a, (1 - a) * b, c], -1).reshape(-1, 3)
        wt = (np.einsum("i,j,k->ijk", w, w, w) / 4 * (1 - a)).ravel()
    exact = (det_jacobian(x[None], cell_type, xi)[0] * wt).sum()
    assert np.isclose(element_volumes(x, np.arange(len(x))[None], cell_type)[0], exact, rtol=1e-12)


def test_suite_reports_invalid_cells_per_region():
    good = np.einsum("ij,nj->ni", np.diag([1.0, 2.0, 0.5]), tetra.NODES["tetra10"])
    points = np.vstack([good, HIDDEN_INVERSION + 5.0])
    mesh = VolumeMesh(points, [CellBlock("tetra10", np.arange(20).reshape(2, 10), [1, 2])], [], order=2, n_vertices=8)
    suite = jacobian_suite(mesh)
    assert not suite["valid"] and suite["invalid"] == 1
    core, layer = suite["blocks"]
    assert core["invalid"] == 0 and np.isclose(core["min_det_jacobian"], 1.0) and np.isclose(core["scaled_jacobian_min"], 1.0)
    assert layer["invalid_cells"] == [1] and np.allclose(layer["invalid_centroids"][0], [5.25, 5.25, 5.25])


@pytest.mark.parametrize("cell_type", ["tetra10", "wedge18"])
def test_compiled_gather_and_det_match_numpy_and_flag_the_hidden_inversion(cell_type):
    """The coordinates gathered by the kernel are points[cells] laid out node-major, and det J at
    the Bézier lattice equals numpy's LU determinant of J; with the hidden inversion among valid
    perturbed cells, the mesh's bounds flag it alone."""
    from vascfem.highorder.jacobian import FAMILY, gather_node_major, lattice_gradients, node_major
    from vascfem.highorder.jacobian import bezier_coefficients

    rng = np.random.default_rng(11)
    family = FAMILY[cell_type]
    ref = family.NODES[cell_type]
    cells = 50
    points = np.concatenate([ref + rng.normal(scale=0.02, size=ref.shape) for _ in range(cells)])
    if cell_type == "tetra10":
        points[-10:] = HIDDEN_INVERSION
    conn = np.arange(len(points)).reshape(cells, -1)[rng.permutation(cells)]
    nodes = gather_node_major(points, conn)
    assert np.array_equal(nodes, node_major(points[conn]))
    grad = lattice_gradients(cell_type).reshape(3, -1, len(ref)).transpose(1, 2, 0)  # (S, n, 3)
    jac = np.einsum("eai,saj->esij", points[conn], grad)
    coef, values = bezier_coefficients(nodes, cell_type)
    assert values == pytest.approx(np.linalg.det(jac), rel=1e-12, abs=1e-12)
    lower, upper = jacobian_bounds(points, conn, cell_type)
    rows = rng.permutation(cells)[: cells // 2]
    for got, want in zip(jacobian_bounds(points, conn.astype(np.int32), cell_type, rows),
                         jacobian_bounds(points, conn[rows], cell_type)):
        assert np.array_equal(got, want)  # the rows' bounds, read in place, from int32 connectivity too
    settled = coef.min(axis=1) > 0  # no subdivision: the bound is the root coefficients' minimum
    assert settled.sum() >= cells - 1 and (lower[settled] == coef.min(axis=1)[settled]).all()
    assert (lower <= values.min(axis=1)).all() and (upper == coef.max(axis=1)).all()
    from vascfem.highorder.jacobian import _row_bounds
    for got, want in zip(_row_bounds(coef, np.ascontiguousarray(values.T)),
                         (coef.min(axis=1), coef.max(axis=1), values.min(axis=1))):
        assert np.array_equal(got, want)
    inverted = conn[:, 0] == len(points) - 10
    assert (lower[inverted] <= 0).all() and (lower[~inverted] > 0).all()


@pytest.mark.parametrize("cell_type", ["tetra10", "wedge18"])
@pytest.mark.parametrize("options", [{}, {"rtol": 0.05}, {"max_depth": 0}, {"max_depth": 2}])
def test_compiled_bounds_have_the_bits_of_numpys_blocks(cell_type, options):
    """The compiled first expansion of jacobian_bounds and its subdivision of the undecided cells
    with the others of their block give local_bounds' numpy blocks bit for bit (sums of products
    in column order as fused multiply-adds, as OpenBLAS's GEMM kernels on this machine add them),
    on 3 full blocks and a partial one of perturbed cells, hundreds of them subdivided, some inverted,
    read through a permutation of rows."""
    from vascfem.highorder.jacobian import CHUNK

    family, rng = FAMILY[cell_type], np.random.default_rng(12)
    ref = family.NODES[cell_type]
    n = 3 * CHUNK + 57
    x = ref[None] + rng.normal(scale=0.09, size=(n, len(ref), 3))
    points, cells = x.reshape(-1, 3), np.arange(n * len(ref)).reshape(n, -1)
    rows = rng.permutation(n)
    lower, upper = jacobian_bounds(points, cells, cell_type, rows, **options)
    want_lower, want_upper, sampled = local_bounds(x[rows], cell_type, **options)
    if _gemm_adds_in_column_order():
        assert np.array_equal(lower, want_lower) and np.array_equal(upper, want_upper)
    else:  # another BLAS kernel adds numpy's sums in another order: the same bounds to rounding
        assert np.allclose(lower, want_lower, rtol=1e-12, atol=0) and np.allclose(upper, want_upper, rtol=1e-12, atol=0)
    assert (lower <= 0).sum() > 50 and (sampled > 0).sum() > n / 2  # inverted ones and valid ones
    if options.get("max_depth", 8) > 0:
        first = jacobian_bounds(points, cells, cell_type, rows, max_depth=0)[0]
        assert ((first <= 0) & (lower > 0)).sum() > 100  # hundreds decided by subdivision


def _gemm_adds_in_column_order() -> bool:
    """Whether numpy's GEMM here is OpenBLAS's Haswell or Zen kernel (the order the compiled bounds follow)."""
    from threadpoolctl import threadpool_info

    blas = [i for i in threadpool_info() if i.get("user_api") == "blas"]
    return bool(blas) and all(i.get("internal_api") == "openblas" and i.get("architecture") in ("Haswell", "Zen")
                              for i in blas)
