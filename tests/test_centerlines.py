import json
import warnings

import numpy as np
import pytest
from scipy.spatial import cKDTree

from vascfem.surface.capping import cap_openings
from vascfem.centerlines.io import read_centerlines, write_centerlines
from vascfem.centerlines.compute import Centerlines, compute_centerlines, validate_centerlines, voronoi_graph
from vascfem.app.cli import main
from vascfem.errors import BadInputError
from vascfem.surface.trim import subset
from vascfem.model import Surface
from vascfem.surface.openings import assign_caps, find_openings
from vascfem.surface.io import read_surface, write_surface
from vascfem.geometry.topology import signed_volume
from verification.centerline_fit import arc_median, distance_to_polyline


def open_cylinder(radius=1.0, length=10.0, n_theta=32, n_z=41) -> Surface:
    """Return an open tube along z, outward normals, ends at z = 0 and z = length."""
    theta = np.linspace(0, 2 * np.pi, n_theta, endpoint=False)
    z = np.linspace(0, length, n_z)
    t, h = np.meshgrid(theta, z, indexing="ij")
    points = np.column_stack([radius * np.cos(t).ravel(), radius * np.sin(t).ravel(), h.ravel()])
    i, j = np.meshgrid(np.arange(n_theta), np.arange(n_z - 1), indexing="ij")
    a, b = i * n_z + j, ((i + 1) % n_theta) * n_z + j
    triangles = np.concatenate([np.column_stack([a.ravel(), b.ravel(), b.ravel() + 1]),
                                np.column_stack([a.ravel(), b.ravel() + 1, a.ravel() + 1])])
    return Surface(points, triangles)


def capped_vessel(surface: Surface, inlet_point=None):
    """Return (capped surface, openings) with B's openings and caps; the surface is flipped if it faces inward."""
    for s in (surface, Surface(surface.points, surface.triangles[:, ::-1].copy())):
        openings = find_openings(s)
        inlet = None if inlet_point is None else int(np.argmin([np.linalg.norm(o.center - inlet_point) for o in openings]))
        openings = assign_caps(openings, inlet=inlet)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            capped = cap_openings(s, openings)
        if signed_volume(capped.points, capped.triangles) > 0:
            return capped, openings
    raise AssertionError("could not orient the test surface")


@pytest.fixture(scope="module")
def cylinder():
    return capped_vessel(open_cylinder(), inlet_point=np.zeros(3))


def test_cylinder_centerline_is_the_axis_with_the_radius(cylinder):
    capped, openings = cylinder
    cl = compute_centerlines(capped, openings)
    assert cl.n_lines == 1
    line = cl.points[cl.lines[0]]
    np.testing.assert_allclose(line[0], [0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(line[-1], [0, 0, 10], atol=1e-12)
    assert np.all(np.diff(line[:, 2]) > 0)
    assert np.hypot(line[:, 0], line[:, 1]).max() < 0.03
    middle = (line[:, 2] > 1.5) & (line[:, 2] < 8.5)
    # the wall is a 32-gon of circumradius 1: the inscribed distance lies in [cos(π/32), 1]
    assert np.all((cl.radius[cl.lines[0]][middle] > np.cos(np.pi / 32) - 0.01) & (cl.radius[cl.lines[0]][middle] <= 1.0 + 1e-9))
    step = np.linalg.norm(np.diff(line, axis=0), axis=1)
    assert step.max() < 0.25


@pytest.mark.parametrize("n_theta, n_z", [(24, 31), (32, 41), (40, 81)])
def test_exact_circles_give_inner_voronoi_vertices_and_the_axis(n_theta, n_z):
    # rings of exact circles in the planes z = const: with TetGen's Delaunay their floating-point circumcentres
    # were as good as exact ones; the tilted tube below is the hard case (with qhull's, the 24 x 31 tube's line left
    # the axis by 0.55)
    capped, openings = capped_vessel(open_cylinder(n_theta=n_theta, n_z=n_z), inlet_point=np.zeros(3))
    centres, radii, _ = voronoi_graph(capped)
    assert np.hypot(centres[:, 0], centres[:, 1]).max() < 1.0
    line = compute_centerlines(capped, openings).points
    assert np.hypot(line[:, 0], line[:, 1]).max() < 1e-6


def tilted(surface: Surface, base=(12.3, -4.1, 7.7), angles=(0.7, -0.4, 1.1)) -> tuple[Surface, np.ndarray, np.ndarray]:
    """Return (the surface turned by the rotation of `angles` (x, y, z, radians) and moved to `base`, base, the image
    of the z axis): rings of exact circles whose points rounding leaves only nearly coplanar."""
    from scipy.spatial.transform import Rotation

    turn = Rotation.from_euler("xyz", angles).as_matrix()
    return Surface(surface.points @ turn.T + base, surface.triangles), np.asarray(base, float), turn[:, 2]


@pytest.mark.parametrize("n_theta, n_z", [(24, 31), (40, 81)])
def test_flat_tetrahedra_of_a_tilted_tube_of_exact_circles_have_empty_inner_spheres(n_theta, n_z):
    """The tetrahedra of four cocircular points are flat but for rounding; their floating-point circumcentres put
    340 of the 24 x 31 tube's spheres up to 0.9 of their radius deep in surface points and 8 R off the axis, and left
    no path from the inlet to the outlet. Exact, each is the empty sphere of TetGen's Delaunay test."""
    from vascfem.centerlines.compute import ILL_CONDITIONED, circumspheres
    from vascfem.geometry.delaunay import delaunay

    tube, base, axis = tilted(open_cylinder(n_theta=n_theta, n_z=n_z))
    capped, openings = capped_vessel(tube, inlet_point=base)
    tets = capped.points[delaunay(capped.points)[0]]
    a = tets[:, 1:] - tets[:, :1]
    edges = np.concatenate([a, tets[:, [2, 3, 3]] - tets[:, [1, 1, 2]]], axis=1)
    six_v = np.abs(np.einsum("ij,ij->i", np.cross(a[:, 0], a[:, 1]), a[:, 2]))
    flat = six_v < ILL_CONDITIONED * np.linalg.norm(edges, axis=2).max(axis=1) ** 3
    assert flat.sum() > 100  # the tetrahedra whose circumcentres are computed exactly
    centre, radius = circumspheres(tets[flat])
    depth = 1 - cKDTree(capped.points).query(centre)[0] / radius
    assert depth.max() < 1e-12
    centres, radii, _ = voronoi_graph(capped)
    assert (1 - cKDTree(capped.points).query(centres)[0] / radii).max() < 1e-12

    def off_axis(x):
        return np.linalg.norm((x - base) - np.outer((x - base) @ axis, axis), axis=1)

    assert off_axis(centres).max() < 1.02  # none beyond the poles at the rims' corners
    cl = compute_centerlines(capped, openings)
    assert off_axis(cl.points).max() < 1e-9
    np.testing.assert_allclose(cl.radius, np.cos(np.pi / n_theta), rtol=0.01)


def test_exact_circumcentres_are_the_rational_ones():
    """`_exact_offsets` is the formula in Python's integers: equal to it in Fractions rounded once, at any coordinate
    exponent (a point at 1e-300 beside ones at 250), NaN for exactly coplanar corners."""
    from fractions import Fraction
    from vascfem.centerlines.compute import _exact_offsets

    rng = np.random.default_rng(7)
    angle = 2 * np.pi * rng.random((300, 4))
    z = 0.3 * rng.integers(0, 2, (300, 4))  # four points on one ring: exactly coplanar in z
    tets = 1.7 * np.stack([np.cos(angle), np.sin(angle), z], axis=-1) + [3.0, -1e-17, 250.0]
    tets[:3, 0, 1] = 1e-300

    def rational(p):
        a = [[Fraction(float(x)) for x in q] for q in p]
        u, v, w = ([a[k][j] - a[0][j] for j in range(3)] for k in (1, 2, 3))
        cross = lambda p, q: [p[1] * q[2] - p[2] * q[1], p[2] * q[0] - p[0] * q[2], p[0] * q[1] - p[1] * q[0]]
        dot = lambda p, q: sum(x * y for x, y in zip(p, q))
        det = 2 * dot(u, cross(v, w))
        if det == 0:
            return [np.nan] * 3
        num = [dot(u, u) * c1 + dot(v, v) * c2 + dot(w, w) * c3
               for c1, c2, c3 in zip(cross(v, w), cross(w, u), cross(u, v))]
        return [float(n / det) for n in num]

    expected = np.array([rational(p) for p in tets])
    assert np.isnan(expected).any() and not np.isnan(expected).all()
    np.testing.assert_array_equal(_exact_offsets(tets), expected)


def test_centerlines_are_deterministic_and_scale_invariant(cylinder):
    # VMTK fails on surfaces in metres (REFERENCE.md §3); every tolerance here is relative
    from dataclasses import replace

    capped, openings = cylinder
    mm = compute_centerlines(capped, openings)
    assert np.array_equal(mm.points, compute_centerlines(capped, openings).points)
    metres = compute_centerlines(Surface(capped.points / 1000, capped.triangles, capped.ids),
                                 [replace(o, center=o.center / 1000, radius=o.radius / 1000, area=o.area / 1e6)
                                  for o in openings])
    np.testing.assert_allclose(metres.points * 1000, mm.points, atol=1e-9)
    np.testing.assert_allclose(metres.radius * 1000, mm.radius, atol=1e-9)


@pytest.mark.parametrize("offset", [1e5, 1e7])
def test_centerlines_far_from_the_origin_are_the_same_lines_moved(cylinder, offset):
    # scanner coordinates: Qhull stopped with a precision error before the stage moved to a local frame
    from dataclasses import replace

    capped, openings = cylinder
    near = compute_centerlines(capped, openings)
    shift = np.array([offset, -0.7 * offset, 0.3 * offset])
    far = compute_centerlines(Surface(capped.points + shift, capped.triangles, capped.ids),
                              [replace(o, center=o.center + shift) for o in openings])
    assert far.n_lines == near.n_lines and len(far.points) == len(near.points)
    np.testing.assert_allclose(far.points - shift, near.points, atol=1e-6 * offset ** 0.5)
    np.testing.assert_allclose(far.radius, near.radius, atol=1e-6 * offset ** 0.5)


def test_one_opening_is_refused(cylinder):
    capped, openings = cylinder
    with pytest.raises(BadInputError, match="single open end"):
        compute_centerlines(capped, openings[:1])


def test_centerlines_outside_the_surface_are_refused(cylinder):
    capped, openings = cylinder
    z = np.linspace(0, 10, 20)
    inside = Centerlines(np.column_stack([0 * z, 0 * z, z]), np.ones(20), [np.arange(20)])
    validate_centerlines(capped, inside)
    shifted = Centerlines(inside.points + [5.0, 0, 0], inside.radius, inside.lines)
    with pytest.raises(BadInputError, match="lie inside the surface"):
        validate_centerlines(capped, shifted)
    in_metres = Centerlines(inside.points / 1000 + [0, 0, 0.005], inside.radius / 1000, inside.lines)
    with pytest.raises(BadInputError, match="--scale"):
        validate_centerlines(capped, in_metres)
    zero = Centerlines(inside.points, np.zeros(20), inside.lines)
    with pytest.raises(BadInputError, match="radii must be > 0"):
        validate_centerlines(capped, zero)


# ---- import / export ----

def test_formats_round_trip_and_scale(tmp_path):
    cl = Centerlines.from_polylines([np.random.default_rng(0).normal(size=(7, 3)), np.arange(12.0).reshape(4, 3)],
                                    [np.linspace(1, 2, 7), np.linspace(3, 4, 4)])
    for suffix in (".vtp", ".vtk", ".npz", ".csv"):
        path = tmp_path / f"cl{suffix}"
        write_centerlines(path, cl)
        back = read_centerlines(path, scale=10.0)
        assert [len(line) for line in back.lines] == [7, 4]
        for a, b in zip(cl.lines, back.lines):
            np.testing.assert_allclose(back.points[b], 10 * cl.points[a], rtol=1e-15)
            np.testing.assert_allclose(back.radius[b], 10 * cl.radius[a], rtol=1e-15)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cl.csv", "cl.npz", "cl.vtk", "cl.vtp"]


def test_written_vtp_is_vmtk_shaped(tmp_path):
    import vtk

    cl = Centerlines.from_polylines([np.eye(3), 2 * np.eye(3)], [np.ones(3), np.ones(3)])
    write_centerlines(tmp_path / "cl.vtp", cl)
    reader = vtk.vtkXMLPolyDataReader()
    reader.SetFileName(str(tmp_path / "cl.vtp"))
    reader.Update()
    poly = reader.GetOutput()
    assert poly.GetNumberOfLines() == 2 and poly.GetNumberOfPolys() == 0
    assert poly.GetPointData().GetNumberOfArrays() == 1
    assert poly.GetPointData().GetArrayName(0) == "MaximumInscribedSphereRadius"


def test_missing_radius_array_and_no_lines_are_clear_errors(tmp_path):
    import vtk
    from vtk.util.numpy_support import numpy_to_vtk

    poly = vtk.vtkPolyData()
    points = vtk.vtkPoints()
    points.SetData(numpy_to_vtk(np.eye(3), deep=True))
    poly.SetPoints(points)
    lines = vtk.vtkCellArray()
    lines.InsertNextCell(3, [0, 1, 2])
    poly.SetLines(lines)
    other = numpy_to_vtk(np.ones(3), deep=True)
    other.SetName("Radius")
    poly.GetPointData().AddArray(other)
    writer = vtk.vtkXMLPolyDataWriter()
    writer.SetFileName(str(tmp_path / "bad.vtp"))
    writer.SetInputData(poly)
    writer.Write()
    with pytest.raises(BadInputError, match="MaximumInscribedSphereRadius.*found: Radius"):
        read_centerlines(tmp_path / "bad.vtp")
    np.savez(tmp_path / "dots.npz", points=np.eye(3), radius=np.ones(3), line=np.arange(3))
    with pytest.raises(BadInputError, match="no polyline"):
        read_centerlines(tmp_path / "dots.npz")
    (tmp_path / "noradius.csv").write_text("x,y,z,line\n0,0,0,0\n")
    with pytest.raises(BadInputError, match="radius column is missing"):
        read_centerlines(tmp_path / "noradius.csv")
    with pytest.raises(BadInputError, match="does not exist"):
        write_centerlines(tmp_path / "nowhere" / "cl.vtp", Centerlines(np.eye(3), np.ones(3), [np.arange(3)]))


def test_vmtk_files_of_the_shared_data_read_with_scale(data_dir, manifest):
    cl = read_centerlines(data_dir / "carotid_bifurcation_centerlines.vtp", scale=1000)
    assert cl.n_lines == 2 and len(cl.points) == 368
    expected = manifest["carotid_bifurcation"]["centerlines"][0]["line_lengths_native"]
    np.testing.assert_allclose(cl.line_lengths(), 1000 * np.array(expected), rtol=1e-5)
    legacy = read_centerlines(data_dir / "cerebral_arteries_centerlines_source.vtk")
    assert legacy.n_lines == 8 and 0.4 < legacy.radius.min() < legacy.radius.max() < 2.8


# ---- computed vs VMTK on the shared models ----





def compare_with_vmtk(data_dir, model):
    """Return per line (mean distance / local VMTK radius, our / VMTK arc-median radius, end offsets / R)."""
    scale = model["scale_to_mm"]
    surface = read_surface(data_dir / model["surfaces"][0]["file"], scale=scale)
    capped, openings = capped_vessel(surface, np.array(model["inlet_point"]) * scale)
    ours = compute_centerlines(capped, openings)
    vmtk = read_centerlines(data_dir / f"{model['id']}_centerlines.vtp", scale=scale)
    inlet = next(o for o in openings if o.role == "inlet")
    outlets = sorted((o for o in openings if o.role != "inlet"), key=lambda o: o.cap_id)
    rows = []
    assert ours.n_lines == len(outlets) == vmtk.n_lines
    for line, outlet in zip(ours.lines, outlets):
        x = ours.points[line]
        np.testing.assert_allclose(x[0], inlet.center, atol=1e-9)
        np.testing.assert_allclose(x[-1], outlet.center, atol=1e-9)
        match = min(vmtk.lines, key=lambda v: np.linalg.norm(vmtk.points[v[-1]] - outlet.center))
        v, vr = vmtk.points[match], vmtk.radius[match]
        local = vr[cKDTree(v).query(x)[1]]
        rows.append((float(np.mean(distance_to_polyline(x, v) / local)),
                     arc_median(x, ours.radius[line]) / arc_median(v, vr),
                     max(np.linalg.norm(v[0] - x[0]) / inlet.radius, np.linalg.norm(v[-1] - x[-1]) / outlet.radius)))
    return rows


@pytest.mark.slow
@pytest.mark.parametrize("model_id", ["ica_tube", "carotid_bifurcation", "cerebral_aneurysm", "abdominal_aorta",
                                      "cerebral_arteries"])
def test_computed_centerlines_follow_vmtks(data_dir, manifest, model_id):
    for mean_distance, radius_ratio, end_offset in compare_with_vmtk(data_dir, manifest[model_id]):
        assert mean_distance < 0.15
        assert abs(radius_ratio - 1) < 0.10
        assert end_offset < 0.25


def test_cli_writes_centerlines(tmp_path, capsys):
    write_surface(tmp_path / "tube.stl", open_cylinder(radius=0.002, length=0.02))
    out = tmp_path / "cl.vtp"
    code = main(["centerlines", str(tmp_path / "tube.stl"), "--scale", "1000", "-o", str(out), "--json"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    summary = json.loads(captured.out)
    cl = read_centerlines(out)
    assert summary["lines"] == cl.n_lines == 1
    ends = cl.points[cl.lines[0][[0, -1]]]
    np.testing.assert_allclose(sorted(ends[:, 2]), [0, 20], atol=1e-6)
    np.testing.assert_allclose(np.median(cl.radius), 2.0, rtol=0.02)


def test_cli_refuses_a_surface_with_one_opening_and_no_other_end(tmp_path, capsys):
    from test_check import icosphere
    sphere = icosphere(3, radius=5.0)
    cup = subset(sphere, sphere.points[sphere.triangles].mean(axis=1)[:, 2] < 4.0)
    write_surface(tmp_path / "cup.stl", cup)
    code = main(["centerlines", str(tmp_path / "cup.stl"), "-o", str(tmp_path / "cl.vtp")])
    err = capsys.readouterr().err
    assert code == 2, err
    assert "open at one end only" in err and not (tmp_path / "cl.vtp").exists()


def test_cli_opens_the_blind_end_of_a_surface_with_one_opening(tmp_path, capsys):
    """A tube closed at one end by a cone: its tip is cut as a closed surface's, and the line runs to it."""
    tube = open_cylinder(n_z=11)
    closed_end = np.flatnonzero(np.isclose(tube.points[:, 2], 10.0))
    apex = len(tube.points)
    order = closed_end[np.argsort(np.arctan2(tube.points[closed_end, 1], tube.points[closed_end, 0]))]
    fan = np.column_stack([order, np.roll(order, -1), np.full(len(order), apex)])
    surface = Surface(np.vstack([tube.points, [0, 0, 10.5]]), np.vstack([tube.triangles, fan]))
    write_surface(tmp_path / "blind.stl", surface)
    code = main(["centerlines", str(tmp_path / "blind.stl"), "-o", str(tmp_path / "cl.vtp")])
    err = capsys.readouterr().err
    assert code == 0, err
    cl = read_centerlines(tmp_path / "cl.vtp")
    assert cl.n_lines == 1 and np.ptp(cl.points[:, 2]) > 8.0


def test_centerline_fit_measures_on_a_known_polyline():
    line = np.array([[0.0, 0, 0], [10, 0, 0], [10, 10, 0]])
    x = np.array([[5.0, 3, 0], [12, 5, 0], [-4, 3, 0]])
    np.testing.assert_allclose(distance_to_polyline(x, line), [3, 2, 5])
    assert arc_median(line, np.array([1.0, 3.0, 100.0])) == pytest.approx(3.0, abs=0.02)


def test_delaunay_of_points_with_duplicates_is_that_of_the_distinct_points():
    """TetGen drops a duplicate point and renumbers the rest: given coincident points (a pinched rim),
    the tetrahedra must still use the caller's numbering, the same as without the duplicate."""
    from vascfem.geometry.delaunay import delaunay

    rng = np.random.default_rng(3)
    points = rng.random((200, 3))
    with_dup = np.insert(points, 10, points[150], axis=0)  # point 10 duplicates point 151 of with_dup
    tets, neighbours = delaunay(with_dup)
    plain, _ = delaunay(points)
    back = np.r_[np.arange(10), np.arange(11, 201)]  # with_dup index of each original point ...
    back[150] = 10  # ... where a coincident pair is used by its first point
    assert {tuple(sorted(t)) for t in tets.tolist()} == {tuple(sorted(back[t])) for t in plain.tolist()}
    volume = np.einsum("ij,ij->i", np.cross(with_dup[tets[:, 1]] - with_dup[tets[:, 0]],
                                            with_dup[tets[:, 2]] - with_dup[tets[:, 0]]),
                       with_dup[tets[:, 3]] - with_dup[tets[:, 0]])
    assert (np.abs(volume) > 0).all() and neighbours.shape == tets.shape
