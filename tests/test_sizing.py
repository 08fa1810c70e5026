import numpy as np
import pytest

from test_centerlines import capped_vessel, open_cylinder
from vascfem.centerlines.compute import Centerlines, compute_centerlines, voronoi_graph
from vascfem.errors import BadInputError
from vascfem.model import WALL_ID
from vascfem.sizing.fields import PARAMS, edge_length_field, limit_gradation, target_area, vampy_edge_length
from vascfem.surface.io import read_surface
from vascfem.geometry.topology import unique_edges


@pytest.fixture(scope="module")
def tube():
    """A capped cylinder of radius 2 along z (0..10) and its exact centerline."""
    capped, openings = capped_vessel(open_cylinder(radius=2.0), inlet_point=np.zeros(3))
    z = np.linspace(0, 10, 51)
    axis = Centerlines(np.column_stack([0 * z, 0 * z, z]), np.full(51, 2.0), [np.arange(51)])
    return capped, openings, axis


def wall_and_cap_points(capped):
    wall = np.unique(capped.triangles[capped.ids == WALL_ID])
    cap_only = np.setdiff1d(np.arange(capped.n_points), wall)
    return wall, cap_only


def test_target_area_and_vampy_law():
    assert target_area(1.0) == pytest.approx(np.sqrt(3) / 4)
    np.testing.assert_allclose(target_area([2.0, 0.5]), np.sqrt(3) / 4 * np.array([4.0, 0.25]))
    # D = 2 D_c; N = 13/35 D² + 6 clamped to [6, 20]; L = D / N
    np.testing.assert_allclose(vampy_edge_length([1.0, 0.01, 10.0]), [2 / (13 / 35 * 4 + 6), 0.02 / (13 / 35 * 0.02**2 + 6), 20 / 20])
    assert vampy_edge_length(1.0, coarsening=2.0) == pytest.approx(2 * 2 / (13 / 35 * 4 + 6))


def test_radius_and_distance_sizing_on_a_cylinder(tube):
    capped, openings, axis = tube
    wall, cap_only = wall_and_cap_points(capped)
    assert len(cap_only) > 0
    for mode in ("radius", "distance"):
        length = edge_length_field(capped, openings, axis, sizing=mode)
        np.testing.assert_allclose(length[wall], PARAMS["rel"].default * 2.0, rtol=1e-9)
        np.testing.assert_allclose(length[cap_only], PARAMS["rel"].default * 2.0, rtol=1e-9)
    capped_length = edge_length_field(capped, openings, axis, sizing="distance", distance_threshold=1.0, rel=0.5)
    np.testing.assert_allclose(capped_length[wall], 0.5, rtol=1e-9)
    vampy = edge_length_field(capped, openings, axis, sizing="vampy", rel=1.0)
    np.testing.assert_allclose(vampy[wall], 4 / (13 / 35 * 16 + 6), rtol=1e-9)


def test_cap_points_take_the_rim_mean_not_the_centre_distance(tube):
    capped, openings, _ = tube
    z = np.linspace(0, 10, 51)
    # a radius growing along the vessel: the cap at z = 10 must get the rim's (R=3) size, the one at 0 R=1
    cone = Centerlines(np.column_stack([0 * z, 0 * z, z]), 1 + 0.2 * z, [np.arange(51)])
    length = edge_length_field(capped, openings, cone, sizing="radius", rel=1.0)
    for opening in openings:
        cap_points = np.unique(capped.triangles[capped.ids == opening.cap_id])
        rim = np.intersect1d(cap_points, np.unique(capped.triangles[capped.ids == WALL_ID]))
        inner = np.setdiff1d(cap_points, rim)
        np.testing.assert_allclose(length[inner], length[rim].mean())
        assert length[inner].max() <= length[rim].max()


def test_constant_clamp_and_gradation(tube):
    capped, openings, axis = tube
    constant = edge_length_field(capped, openings, None, sizing="constant", edge_length=0.7)
    np.testing.assert_array_equal(constant, 0.7)
    clamped = edge_length_field(capped, openings, axis, sizing="radius", rel=1.0, max_edge=1.5)
    np.testing.assert_allclose(clamped, 1.5)
    # a field with a jump: after the limit, |L_i - L_j| <= g·|x_i - x_j| on every edge, L' <= L,
    # and L' = min_j (L_j + g d_ij) keeps the smallest value
    length = np.where(capped.points[:, 2] < 5, 0.2, 2.0)
    limited = limit_gradation(capped, length, 0.3)
    edges, _ = unique_edges(capped.triangles)
    d = np.linalg.norm(np.diff(capped.points[edges], axis=1)[:, 0], axis=1)
    assert np.all(np.abs(np.diff(limited[edges], axis=1)[:, 0]) <= 0.3 * d + 1e-12)
    assert np.all(limited <= length + 1e-15) and limited.min() == pytest.approx(0.2)
    assert limited.max() > 1.0
    np.testing.assert_allclose(limit_gradation(capped, np.full(capped.n_points, 0.5), 0.1), 0.5)
    graded = edge_length_field(capped, openings, axis, sizing="radius", gradation=0.3)
    np.testing.assert_allclose(graded, PARAMS["rel"].default * 2.0)


@pytest.mark.parametrize("options, message", [
    (dict(sizing="curvature"), "must be one of"),
    (dict(sizing="constant"), "needs --edge-length"),
    (dict(sizing="constant", edge_length=-1.0), "--edge-length must be > 0"),
    (dict(rel=0.0), "--rel must be > 0"),
    (dict(min_edge=2.0, max_edge=1.0), "larger than --max-edge"),
    (dict(gradation=float("nan")), "--gradation must be > 0"),
])
def test_bad_options_are_refused(tube, options, message):
    capped, openings, axis = tube
    with pytest.raises(BadInputError, match=message):
        edge_length_field(capped, openings, axis, **options)


def test_bad_centerlines_are_refused(tube):
    capped, openings, axis = tube
    with pytest.raises(BadInputError, match="needs centerlines"):
        edge_length_field(capped, openings, None, sizing="radius")
    outside = Centerlines(axis.points + [10.0, 0, 0], axis.radius, axis.lines)
    with pytest.raises(BadInputError, match="inside the surface"):
        edge_length_field(capped, openings, outside, sizing="distance")
    zero = Centerlines(axis.points, np.where(np.arange(51) == 25, 0.0, 2.0), axis.lines)
    with pytest.raises(BadInputError, match="radii must be > 0"):
        edge_length_field(capped, openings, zero)


@pytest.mark.slow
def test_aneurysm_sac_distance_sizing_is_much_larger_radius_sizing_is_not(data_dir, manifest):
    model = manifest["cerebral_aneurysm"]
    surface = read_surface(data_dir / model["surfaces"][0]["file"], scale=model["scale_to_mm"])
    capped, openings = capped_vessel(surface, np.array(model["inlet_point"]) * model["scale_to_mm"])
    cl = compute_centerlines(capped, openings)
    wall = np.unique(capped.triangles[capped.ids == WALL_ID])
    centres, radii, _ = voronoi_graph(capped)
    sac_centre, sac_radius = centres[np.argmax(radii)], radii.max()
    inlet = next(o for o in openings if o.role == "inlet")
    x = capped.points[wall]
    sac = np.linalg.norm(x - sac_centre, axis=1) < 1.2 * sac_radius
    parent = np.linalg.norm(x - inlet.center, axis=1) < 10.0
    assert 3.5 < sac_radius < 5.5 and sac.sum() > 500 and parent.sum() > 500 and not (sac & parent).any()
    median = {mode: (np.median(edge_length_field(capped, openings, cl, sizing=mode)[wall][sac]),
                     np.median(edge_length_field(capped, openings, cl, sizing=mode)[wall][parent]))
              for mode in ("distance", "radius")}
    # measured (2026-12-13): distance sac 1.50 mm vs parent 0.74 (×2.0); radius sac 0.81 vs parent 0.69 (×1.18)
    assert median["distance"][0] / median["distance"][1] > 1.8
    assert median["radius"][0] / median["radius"][1] < 1.3
    assert median["distance"][0] > 1.6 * median["radius"][0]


@pytest.mark.slow
def test_imported_vmtk_centerlines_size_the_carotid_and_foreign_ones_are_refused(data_dir, manifest):
    from vascfem.centerlines.io import read_centerlines

    model = manifest["carotid_bifurcation"]
    surface = read_surface(data_dir / model["surfaces"][0]["file"], scale=1000)
    capped, openings = capped_vessel(surface, np.array(model["inlet_point"]) * 1000)
    vmtk = read_centerlines(data_dir / "carotid_bifurcation_centerlines.vtp", scale=1000)
    length = edge_length_field(capped, openings, vmtk, sizing="radius")
    wall, _ = wall_and_cap_points(capped)
    # wall points sit on their vessel: R_c is VMTK's radius there, between the branches' 0.85 and the CCA's 2.5
    assert 0.85 * PARAMS["rel"].default < np.median(length[wall]) < 2.6 * PARAMS["rel"].default
    with pytest.raises(BadInputError, match="--scale"):
        edge_length_field(capped, openings, read_centerlines(data_dir / "carotid_bifurcation_centerlines.vtp"))
    with pytest.raises(BadInputError, match="lie inside the surface"):
        edge_length_field(capped, openings, read_centerlines(data_dir / "ica_tube_centerlines.vtp"))
