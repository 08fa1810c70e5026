"""Size fields in (`--size-field`) and solution-adaptive remeshing (`vascfem adapt`), issue 29 parts 1-2.

The carotid bifurcation (read in place, scale 1000, a coarse R_el): a field that halves h inside a
sphere halves the median edge inside it on the wall and in the core, with the layer kept; a velocity
with a narrow jet on a smooth base flow, given on the first mesh's VTU, gives an adapted mesh of about
the first mesh's cells that is finer along the jet; bad solutions are refused with exit 2, nothing written."""

import json

import numpy as np
import pytest
import vtk
from scipy.spatial import Delaunay, cKDTree
from vtk.util.numpy_support import numpy_to_vtk, numpy_to_vtkIdTypeArray, vtk_to_numpy

from vascfem.app.cli import build_parser, main
from vascfem.app.flags import options_from_args
from vascfem.errors import BadInputError
from vascfem.geometry.topology import unique_edges
from vascfem.model import CORE_ID, WALL_ID
from vascfem.pipeline import mesh_vessel, run_pipeline
from vascfem.sizing import adapt, recovery
from vascfem.sizing.external import SizeField

REL = 0.6
SPHERE_R = 5.0
JET_SIGMA = 0.5


@pytest.fixture(scope="module")
def carotid(data_dir):
    return data_dir / "carotid_bifurcation.stl"


@pytest.fixture(scope="module")
def centerlines(carotid):
    return run_pipeline(carotid, scale=1000, until="centerlines")


def _grid_vtu(path, points, tets, arrays):
    """Write a VTU of tetrahedra with the given point arrays."""
    grid = vtk.vtkUnstructuredGrid()
    pts = vtk.vtkPoints()
    pts.SetData(numpy_to_vtk(np.ascontiguousarray(points), deep=True))
    grid.SetPoints(pts)
    cells = vtk.vtkCellArray()
    cells.SetData(numpy_to_vtkIdTypeArray(np.arange(0, 4 * len(tets) + 1, 4, dtype=np.int64), deep=True),
                  numpy_to_vtkIdTypeArray(np.ascontiguousarray(tets, dtype=np.int64).ravel(), deep=True))
    grid.SetCells(vtk.VTK_TETRA, cells)
    _add_arrays(grid, arrays)
    _write(path, grid)


def _add_arrays(grid, arrays):
    for name, values in arrays.items():
        a = numpy_to_vtk(np.ascontiguousarray(values, dtype=np.float64), deep=True)
        a.SetName(name)
        grid.GetPointData().AddArray(a)


def _write(path, grid):
    w = vtk.vtkXMLUnstructuredGridWriter()
    w.SetFileName(str(path))
    w.SetInputData(grid)
    assert w.Write() == 1


def _read(path):
    r = vtk.vtkXMLUnstructuredGridReader()
    r.SetFileName(str(path))
    r.Update()
    return r.GetOutput()


def _core_tets(path):
    """Return (points, corner tets) of the core-or-layer tet10 cells of a VTU we wrote (VTK type 24)."""
    g = _read(path)
    points = vtk_to_numpy(g.GetPoints().GetData())
    types = vtk_to_numpy(g.GetCellTypes())
    offsets = vtk_to_numpy(g.GetCells().GetOffsetsArray())
    conn = vtk_to_numpy(g.GetCells().GetConnectivityArray())
    sel = np.flatnonzero(types == 24)
    return points, conn[offsets[sel][:, None] + np.arange(4)]


def _edges_by_distance(points, edges, centre):
    length = np.linalg.norm(points[edges[:, 0]] - points[edges[:, 1]], axis=1)
    return length, np.linalg.norm(points[edges].mean(axis=1) - centre, axis=1)


def test_size_field_is_linear_on_cells_idw_on_points_and_nan_outside():
    rng = np.random.default_rng(1)
    points = rng.uniform(0, 10, (400, 3))
    tets = Delaunay(points).simplices
    h = 1 + 0.1 * points @ (1.0, 2.0, 3.0)
    field = SizeField(points, h, tets)
    x = rng.uniform(3, 7, (50, 3))
    assert np.allclose(field(x), 1 + 0.1 * x @ (1.0, 2.0, 3.0))
    cloud = SizeField(points, h)
    assert np.allclose(cloud(points[:5]), h[:5])
    assert np.isnan(field(np.array([[40.0, 5, 5]]))).all() and np.isnan(cloud(np.array([[40.0, 5, 5]]))).all()
    with pytest.raises(BadInputError, match="finite number > 0"):
        SizeField(points, np.where(np.arange(400) == 7, 0.0, h), tets)


def test_hessian_of_a_quadratic_is_recovered_exactly():
    rng = np.random.default_rng(2)
    points = rng.uniform(-1, 1, (600, 3))
    f = 3 * points[:, 0] ** 2 - points[:, 1] * points[:, 2] + points[:, 2]
    hessian = recovery.recover_hessian(points, f)
    assert np.allclose(hessian, [[6, 0, 0], [0, 0, -1], [0, -1, 0]], atol=1e-6)
    assert np.allclose(recovery.indicator(points, f), 6.0)
    vector = np.stack([f, points[:, 1] ** 2, np.zeros(len(points))], axis=1)
    assert np.allclose(recovery.indicator(points, vector, "components"), 6.0)
    tets = Delaunay(points).simplices
    assert np.allclose(recovery.recover_hessian(points, f, (tets,)), hessian, atol=1e-3)
    recovery.HESSIAN_CHUNK, chunk = 77, recovery.HESSIAN_CHUNK
    try:
        assert np.allclose(recovery.recover_hessian(points, f), hessian)
        assert np.allclose(recovery.recover_hessian(points, f, (tets,)), hessian, atol=1e-3)
    finally:
        recovery.HESSIAN_CHUNK = chunk


def _smooth_field(x):
    """Return f = sin(y0) cos(y1) exp(y2 / 2), y = (x - c) / 4 mm, and its exact Hessian in x."""
    y = (x - x.mean(axis=0)) / 4.0
    s0, c0, s1, c1, e = np.sin(y[:, 0]), np.cos(y[:, 0]), np.sin(y[:, 1]), np.cos(y[:, 1]), np.exp(y[:, 2] / 2)
    h = np.empty((len(x), 3, 3))
    h[:, 0, 0] = h[:, 1, 1] = -s0 * c1 * e
    h[:, 2, 2] = s0 * c1 * e / 4
    h[:, 0, 1] = h[:, 1, 0] = -c0 * s1 * e
    h[:, 0, 2] = h[:, 2, 0] = c0 * c1 * e / 2
    h[:, 1, 2] = h[:, 2, 1] = -s0 * s1 * e / 2
    return s0 * c1 * e, h / 16


def test_hessian_in_the_prism_layer_is_recovered_on_the_cell_patches(first_mesh):
    """On the P2 mesh with its layer (tet10 + wedge18), a quadratic's Hessian is recovered exactly at every node,
    the layer's too, and a smooth field's largest eigenvalue stays near the exact one; the nearest-points fit
    (the recovery before the patches, still used on point clouds) fails in the layer on both."""
    from vascfem.sizing.point_data import read_point_field

    data = read_point_field(first_mesh["sol"], "velocity")
    x = data.points
    assert sorted(c.shape[1] for c in data.cells) == [10, 18]
    layer = np.unique(next(c for c in data.cells if c.shape[1] == 18))
    exact = np.array([[6.0, 0, 0], [0, 0, -1], [0, -1, 0]]) / 16
    y = (x - x.mean(axis=0)) / 4.0
    quadratic = 0.5 * np.einsum("ni,ij,nj->n", y, exact * 16, y) + y[:, 2]
    error = np.abs(recovery.recover_hessian(x, quadratic, data.cells) - exact).max(axis=(1, 2)) / 0.375
    nearest = np.abs(recovery.recover_hessian(x, quadratic) - exact).max(axis=(1, 2)) / 0.375
    assert error.max() < 1e-3 and nearest[layer].max() > 0.5
    f, hessian = _smooth_field(x)
    top = np.abs(np.linalg.eigvalsh(hessian)).max()
    assert recovery.indicator(x, f, cells=data.cells).max() < 1.5 * top
    assert recovery.indicator(x, f)[layer].max() > 10 * top


def test_size_field_flags_reach_the_options():
    args = build_parser().parse_args(["mesh", "s.stl", "-o", "m.vtu", "--size-field", "h.vtu", "--size-field-name",
                                      "size", "--size-field-mode", "replace"])
    options = options_from_args(args)
    assert (str(options.size_field), options.size_field_name, options.size_field_mode) == ("h.vtu", "size", "replace")


def test_cells_are_met_by_the_scale_and_too_few_are_refused():
    rng = np.random.default_rng(3)
    points = rng.uniform(0, 10, (2000, 3))
    tets = Delaunay(points).simplices
    p = points[tets]
    volume = np.abs(np.einsum("ij,ij->i", np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), p[:, 3] - p[:, 0])) / 6
    count = adapt.CountModel(volume, tets, np.zeros(0), np.zeros((0, 3, 1), dtype=np.int64), np.zeros((0, 3, 1)), 0)
    lam = 1 + 100 * np.exp(-np.sum((points - 5) ** 2, axis=1))
    low, high = np.full(len(points), 0.05), np.full(len(points), 2.0)
    size = adapt.size_for_cells(lam, 20000, count, low, high, lambda h: h, 2 / 7)
    assert size.estimated_cells == pytest.approx(20000, rel=1e-3)
    assert size.h[np.argmax(lam)] < size.h[np.argmin(lam)]
    assert adapt.size_for_error(lam, 0.01, low, high, lambda h: h, count).h.max() <= 2.0
    with pytest.raises(BadInputError, match="too few for this vessel"):
        adapt.size_for_cells(lam, 100, count, low, high, lambda h: h, 2 / 7)


def test_adapt_takes_its_options_from_flags_and_an_adapt_table(tmp_path):
    from vascfem.app.adapt_command import adapt_options

    config = tmp_path / "c.toml"
    config.write_text("[mesh]\nrel = 0.5\n[adapt]\ncells = 5000\nhessian = 'components'\n")
    args = build_parser().parse_args(["adapt", "s.stl", "--solution", "a.vtu", "--field", "u", "-o", "m.vtu",
                                      "--config", str(config), "--adapt-norm", "3"])
    assert options_from_args(args).rel == 0.5
    params = adapt_options(args)
    assert (params["solution"], params["field"], params["cells"], params["hessian"], params["adapt_norm"]) == (
        ("a.vtu",), ("u",), 5000, "components", 3.0)


@pytest.mark.parametrize("mesher", ["hxt", "tetgen"])
def test_a_field_that_halves_h_in_a_sphere_halves_the_wall_and_core_edges(carotid, centerlines, tmp_path, mesher):
    cl, inlet = centerlines.centerlines, centerlines.openings[0].center
    centre = cl.points[np.argmin(np.abs(np.linalg.norm(cl.points - inlet, axis=1) - 15))]  # on the common carotid
    lo, hi = centerlines.capped.points.min(axis=0) - 3, centerlines.capped.points.max(axis=0) + 3
    grid = np.stack(np.meshgrid(*[np.arange(lo[k], hi[k] + 1.5, 1.5) for k in range(3)], indexing="ij"), -1).reshape(-1, 3)
    h = np.where(np.linalg.norm(grid - centre, axis=1) <= SPHERE_R, 0.6, 1.2)
    _grid_vtu(tmp_path / "h.vtu", grid, Delaunay(grid).simplices, {"h": h})
    model = mesh_vessel(carotid, scale=1000, size_field=str(tmp_path / "h.vtu"), size_field_mode="replace",
                        core_mesher=mesher)
    s = model.surface
    length, r = _edges_by_distance(s.points, unique_edges(s.triangles[s.ids == WALL_ID])[0], centre)
    wall = np.median(length[r < 0.7 * SPHERE_R]) / np.median(length[r > SPHERE_R + 3])
    block = next(b for b in model.volume.cells if b.type == "tetra10")
    tets = block.data[block.tags == CORE_ID][:, :4]
    edges = np.unique(np.sort(tets[:, [[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]]].reshape(-1, 2), axis=1), axis=0)
    length, r = _edges_by_distance(model.volume.points, edges, centre)
    core = np.median(length[r < 0.7 * SPHERE_R]) / np.median(length[r > SPHERE_R + 3])
    print(f"{mesher}: median edge inside / outside the sphere: wall {wall:.3f}, core {core:.3f}")
    assert wall == pytest.approx(0.5, abs=0.05) and core == pytest.approx(0.5, abs=0.05)
    assert any(b.type == "wedge18" and len(b.data) for b in model.volume.cells)
    assert model.log[-1].name == "quadratic"  # certified det J > 0, or it raises


def test_a_size_field_off_the_vessel_is_refused(carotid, centerlines, tmp_path):
    with pytest.raises(BadInputError, match="does not cover the vessel"):
        run_pipeline(carotid, scale=1000, rel=REL, until="sizing",
                     size_field=lambda x: np.where(x[:, 2] > 40, 1.0, np.nan))
    lo, hi = centerlines.capped.points.min(axis=0) - 3, centerlines.capped.points.max(axis=0) + 3
    grid = np.stack(np.meshgrid(*[np.arange(lo[k], hi[k] + 1.5, 1.5) for k in range(3)], indexing="ij"), -1).reshape(-1, 3)
    half = grid[grid[:, 2] > 45]  # covers the common carotid only
    _grid_vtu(tmp_path / "half.vtu", half, Delaunay(half).simplices, {"h": np.ones(len(half))})
    with pytest.raises(BadInputError, match="does not cover the vessel"):
        run_pipeline(carotid, scale=1000, rel=REL, until="sizing", size_field=str(tmp_path / "half.vtu"))
    with pytest.raises(BadInputError, match="no point data named 'size'; it has h"):
        run_pipeline(carotid, scale=1000, rel=REL, until="sizing", size_field=str(tmp_path / "half.vtu"),
                     size_field_name="size")


def test_min_mode_only_refines_the_tube_sizing(carotid):
    tube = run_pipeline(carotid, scale=1000, rel=REL, until="sizing").sizing
    model = run_pipeline(carotid, scale=1000, rel=REL, until="sizing", size_field=lambda x: np.full(len(x), 0.8))
    assert np.allclose(model.sizing, np.minimum(tube, 0.8))


def _jet_distance(segment):
    t = np.linspace(0, 1, 20)[:, None, None]
    tree = cKDTree((segment[:-1][None] * (1 - t) + segment[1:][None] * t).reshape(-1, 3))
    return lambda x: tree.query(x)[0]


@pytest.fixture(scope="module")
def first_mesh(carotid, centerlines, tmp_path_factory):
    """The first mesh's VTU, its cell count, the jet's distance function and the solution VTU on it."""
    folder = tmp_path_factory.mktemp("adapt")
    first = folder / "first.vtu"
    assert main(["mesh", str(carotid), "--scale", "1000", "--rel", str(REL), "-o", str(first), "-o",
                 str(folder / "first.h5"), "-o", str(folder / "first.vtkhdf")]) == 0
    grid = _read(first)
    points = vtk_to_numpy(grid.GetPoints().GetData())
    cl = centerlines.centerlines
    line = cl.points[cl.lines[0]]
    distance = _jet_distance(line[len(line) // 4: len(line) // 2])

    def velocity_at(x):
        u = np.zeros_like(x)
        u[:, 2] = 1.0 + 0.01 * x[:, 0] + 3 * np.exp(-(distance(x) / JET_SIGMA) ** 2)
        return u

    velocity = velocity_at(points)
    _add_arrays(grid, {"velocity": velocity})
    _write(folder / "sol.vtu", grid)
    cells = grid.GetNumberOfCells() - sum(1 for i in range(grid.GetNumberOfCells()) if grid.GetCell(i).GetCellDimension() < 3)
    line = cl.points[cl.lines[1]]
    return {"folder": folder, "first": first, "sol": folder / "sol.vtu", "cells": cells, "distance": distance,
            "grid": grid, "points": points, "velocity": velocity, "velocity_at": velocity_at,
            "distance_2": _jet_distance(line[len(line) // 2: 3 * len(line) // 4])}


def _dolfinx_xdmf(path, points, tets10, name, values):
    """Write an XDMF + .h5 as DOLFINx's XDMFFile.write_mesh + write_function do (a P2 mesh, a vector on its nodes)."""
    import h5py

    with h5py.File(path.with_suffix(".h5"), "w") as f:
        f["Mesh/mesh/geometry"] = points
        f["Mesh/mesh/topology"] = tets10
        f[f"Function/{name}/0"] = values
    h5 = path.with_suffix(".h5").name
    path.write_text(f"""<?xml version="1.0"?>
<!DOCTYPE Xdmf SYSTEM "Xdmf.dtd" []>
<Xdmf Version="3.0" xmlns:xi="http://www.w3.org/2001/XInclude">
  <Domain>
    <Grid Name="mesh" GridType="Uniform">
      <Topology TopologyType="Tetrahedron_10" NumberOfElements="{len(tets10)}" NodesPerElement="10">
        <DataItem Dimensions="{len(tets10)} 10" NumberType="Int" Format="HDF">{h5}:/Mesh/mesh/topology</DataItem>
      </Topology>
      <Geometry GeometryType="XYZ">
        <DataItem Dimensions="{len(points)} 3" Format="HDF">{h5}:/Mesh/mesh/geometry</DataItem>
      </Geometry>
    </Grid>
    <Grid Name="{name}" GridType="Collection" CollectionType="Temporal">
      <Grid Name="{name}" GridType="Uniform">
        <xi:include xpointer="xpointer(/Xdmf/Domain/Grid[@GridType='Uniform'][1]/*[self::Topology or self::Geometry])" />
        <Time Value="0" />
        <Attribute Name="{name}" AttributeType="Vector" Center="Node">
          <DataItem Dimensions="{len(points)} 3" Format="HDF">{h5}:/Function/{name}/0</DataItem>
        </Attribute>
      </Grid>
    </Grid>
  </Domain>
</Xdmf>
""")


def test_solutions_are_read_from_vtkhdf_native_h5_and_dolfinx_xdmf(first_mesh):
    import h5py

    from vascfem.sizing.point_data import read_point_field

    folder, at = first_mesh["folder"], first_mesh["velocity_at"]
    with h5py.File(folder / "first.vtkhdf", "a") as f:
        f["VTKHDF/PointData/velocity"] = at(f["VTKHDF/Points"][()])
    with h5py.File(folder / "first.h5", "a") as f:
        f["point_data/velocity"] = at(f["points"][()])
        tets10 = f["cells/tetra10/connectivity"][()]
        points = f["points"][()]
    _dolfinx_xdmf(folder / "sol.xdmf", points, tets10, "u", at(points))
    reference = read_point_field(first_mesh["sol"], "velocity")
    for path, name in ((folder / "first.vtkhdf", "velocity"), (folder / "first.h5", "velocity"), (folder / "sol.xdmf", "u")):
        data = read_point_field(path, name)
        assert data.values.shape == (len(data.points), 3) and data.tets is not None and len(data.tets)
        assert np.allclose(data.values, at(data.points))
        assert sorted(c.shape[1] for c in data.cells) == ([10, 18] if path.suffix == ".h5" else [10])  # vtkhdf: split
        assert np.allclose(SizeField(data.points, np.linalg.norm(data.values, axis=1), data.tets)(reference.points[:500]),
                           np.linalg.norm(reference.values[:500], axis=1), rtol=0.05)
    with pytest.raises(BadInputError, match="no point data named 'p'; it has u"):
        read_point_field(folder / "sol.xdmf", "p")


def _tet_sizes(path):
    """Return (edge of the regular tet of the same volume, centroid) of the core and split-layer tets of a VTU."""
    points, tets = _core_tets(path)
    p = points[tets]
    size = (6 * np.sqrt(2) * np.abs(np.einsum("ij,ij->i", np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]),
                                              p[:, 3] - p[:, 0])) / 6) ** (1 / 3)
    return size, p.mean(axis=1)


def _jet_ratio(path, distance):
    size, centre = _tet_sizes(path)
    d = distance(centre)
    return np.median(size[d < JET_SIGMA]) / np.median(size[d > 4 * JET_SIGMA])


def test_adapt_to_a_jet_keeps_the_cells_and_refines_along_the_jet(carotid, first_mesh, capsys):
    out = first_mesh["folder"] / "adapted.vtu"
    n = first_mesh["cells"]
    capsys.readouterr()
    code = main(["adapt", str(carotid), "--scale", "1000", "--rel", str(REL), "--solution", str(first_mesh["sol"]),
                 "--field", "velocity", "--cells", str(n), "-o", str(out), "--json"])
    summary = json.loads(capsys.readouterr().out)
    assert code == 0
    report = summary["adapt"]
    assert report["cells_asked"] == n and abs(report["cells_obtained"] / n - 1) <= 0.2
    assert sum(summary["cells"].values()) == report["cells_obtained"]
    assert summary["cells"]["wedge18"] > 0 and summary["verification"]["passed"]
    assert summary["boundary_ids"] == {"1": "wall", "2": "inlet", "3": "outlet_1", "4": "outlet_2"}
    assert 0 < report["size_min"] < report["size_max"] and 0 <= report["indicator_min"] < report["indicator_max"]
    before, after = _jet_ratio(first_mesh["first"], first_mesh["distance"]), _jet_ratio(out, first_mesh["distance"])
    print(f"cells asked {n}, obtained {report['cells_obtained']} (runs {report['runs']}); near/far tet size: "
          f"first {before:.3f}, adapted {after:.3f}, {before / after:.2f}x")
    assert before / after >= 1.7


def test_two_solutions_take_the_smaller_size_and_refine_both_jets(carotid, first_mesh, capsys):
    """A second solution: a scalar of another unit with a jet on the other branch; both jets get refined."""
    points = first_mesh["points"]
    sol2 = _variant(first_mesh, "sol2.vtu", p=5 * np.exp(-(first_mesh["distance_2"](points) / JET_SIGMA) ** 2)
                    + 0.001 * points[:, 1])
    out = first_mesh["folder"] / "adapted2.vtu"
    capsys.readouterr()
    assert main(["adapt", str(carotid), "--scale", "1000", "--rel", str(REL), "--solution", str(first_mesh["sol"]),
                 "--field", "velocity", "--solution", str(sol2), "--field", "p", "--cells", str(first_mesh["cells"]),
                 "-o", str(out), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)["adapt"]
    assert len(report["solutions"]) == 2 and abs(report["cells_obtained"] / first_mesh["cells"] - 1) <= 0.2
    medians = []
    for path in (first_mesh["first"], out):
        size, centre = _tet_sizes(path)
        d1, d2 = first_mesh["distance"](centre), first_mesh["distance_2"](centre)
        far = np.median(size[(d1 > 4 * JET_SIGMA) & (d2 > 4 * JET_SIGMA)])
        medians.append([np.median(size[d1 < JET_SIGMA]) / far, np.median(size[d2 < JET_SIGMA]) / far])
    print(f"two solutions: near jet 1, jet 2 / far: first {np.round(medians[0], 3)}, adapted {np.round(medians[1], 3)}")
    assert (np.array(medians[0]) / np.array(medians[1]) >= 1.5).all()


def _variant(first_mesh, name, **arrays):
    grid = vtk.vtkUnstructuredGrid()
    grid.DeepCopy(first_mesh["grid"])
    for key, value in arrays.items():
        if key == "points":
            pts = vtk.vtkPoints()
            pts.SetData(numpy_to_vtk(np.ascontiguousarray(value), deep=True))
            grid.SetPoints(pts)
        else:
            grid.GetPointData().RemoveArray(key)
            _add_arrays(grid, {key: value})
    path = first_mesh["folder"] / name
    _write(path, grid)
    return path


@pytest.mark.parametrize("case, match", [
    ("moved", "outside the vessel"), ("missing", "no point data named 'pressure'"), ("nan", "not finite"),
    ("zero", "zero everywhere"), ("few", "too few for this vessel"),
])
def test_bad_solutions_are_refused_with_exit_2_and_nothing_written(carotid, first_mesh, case, match, capsys):
    v = first_mesh["velocity"]
    sol, field, cells = first_mesh["sol"], "velocity", first_mesh["cells"]
    if case == "moved":
        sol = _variant(first_mesh, "moved.vtu", points=first_mesh["points"] * 1.3)
    elif case == "missing":
        field = "pressure"
    elif case == "nan":
        sol = _variant(first_mesh, "nan.vtu", velocity=np.where(np.arange(len(v))[:, None] == 5, np.nan, v))
    elif case == "zero":
        sol = _variant(first_mesh, "zero.vtu", velocity=0 * v)
    else:
        cells = 100
    out = first_mesh["folder"] / f"bad_{case}.vtu"
    code = main(["adapt", str(carotid), "--scale", "1000", "--rel", str(REL), "--solution", str(sol), "--field", field,
                 "--cells", str(cells), "-o", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and match in err, err
    assert not out.exists()


@pytest.mark.parametrize("command", ["mesh", "adapt", "remesh"])
def test_help_prints_with_percent_signs_in_a_help_text(command, capsys):
    with pytest.raises(SystemExit) as exit_info:
        build_parser().parse_args([command, "--help"])
    assert exit_info.value.code == 0
    assert ("--layer-coverage-min" in capsys.readouterr().out) == (command != "remesh")
