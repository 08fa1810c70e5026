"""`vascfem verify` on meshes written by Gmsh itself: agreement with Gmsh's own quality figures,
a deliberately broken mesh failing with exit 4, the JSON and the HTML report (in Chromium)."""

import json
import subprocess
from pathlib import Path

import gmsh
import numpy as np
import pytest
from scipy.spatial import cKDTree

from exporters import read
from vascfem.base.gmsh_session import gmsh_model, gmsh_options
from vascfem.app.cli import main
from vascfem.model import Surface
from vascfem.surface.io import write_surface
from vascfem.highorder.jacobian import jacobian_bounds
from vascfem.volume.measures import tet_radius_ratio
from verification.report import build_report, write_report

RADIUS, LENGTH, SIZE = 1.0, 4.0, 0.5
CHROMIUM = Path("/usr/bin/chromium")
GMSH_TYPES = {11: "tetra10", 13: "wedge18"}


def _gmsh_tube(prisms: bool):
    """Build a second-order tube in the current Gmsh model: tet10 (OCC cylinder) or wedge18 (extruded
    disc), physical groups core 1, wall 1, inlet 2, outlet_1 3."""
    occ = gmsh.model.occ
    if prisms:
        disc = occ.addDisk(0, 0, 0, RADIUS, RADIUS)
        occ.synchronize()
        out = occ.extrude([(2, disc)], 0, 0, LENGTH, numElements=[int(LENGTH / SIZE)], recombine=True)
        occ.synchronize()
        volumes, top, lateral = [t for d, t in out if d == 3], out[0][1], [t for d, t in out if d == 2][1:]
        faces = {1: lateral, 2: [disc], 3: [top]}
    else:
        occ.addCylinder(0, 0, 0, 0, 0, LENGTH, RADIUS)
        occ.synchronize()
        volumes, faces = [1], {}
        for _, s in gmsh.model.getEntities(2):
            z = occ.getCenterOfMass(2, s)[2]
            faces.setdefault(2 if abs(z) < 1e-9 else 3 if abs(z - LENGTH) < 1e-9 else 1, []).append(s)
    gmsh.model.addPhysicalGroup(3, volumes, 1, "core")
    for tag, name in [(1, "wall"), (2, "inlet"), (3, "outlet_1")]:
        gmsh.model.addPhysicalGroup(2, faces[tag], tag, name)
    gmsh.model.mesh.generate(3)
    gmsh.model.mesh.setOrder(2)
    return faces[1]


def _gmsh_qualities():
    """Return {cell type: (element corner centroids, {quality: values})} from Gmsh itself."""
    tags, coords, _ = gmsh.model.mesh.getNodes()
    position = dict(zip(tags.tolist(), coords.reshape(-1, 3)))
    out = {}
    for t in gmsh.model.mesh.getElementTypes(3):
        elements, nodes = gmsh.model.mesh.getElementsByType(t)
        n = gmsh.model.mesh.getElementProperties(t)[3]
        corners = {11: 4, 13: 6}[t]
        centroid = np.array([[position[k] for k in row[:corners]] for row in nodes.reshape(-1, n)]).mean(1)
        out[GMSH_TYPES[t]] = (centroid, {q: np.array(gmsh.model.mesh.getElementQualities(elements, q))
                                         for q in ("minDetJac", "maxDetJac", "gamma")})
    return out


def _invert_near_corner(fraction=0.1):
    """Move the midside node of one interior tet10 edge to `fraction` of the way from its first
    corner: det J < 0 near that corner in every tet around the edge. Returns the edge's midpoint."""
    elements, nodes = gmsh.model.mesh.getElementsByType(11)
    nodes = nodes.reshape(-1, 10)
    for row in nodes:
        x0, x1, xm = (np.array(gmsh.model.mesh.getNode(int(k))[0]) for k in row[[0, 1, 4]])
        if np.hypot(*xm[:2]) < 0.5 * RADIUS and 1.0 < xm[2] < LENGTH - 1.0:
            gmsh.model.mesh.setNode(int(row[4]), list(x0 + fraction * (x1 - x0)), [])
            return xm
    raise AssertionError("no interior tet10 found")


def _cylinder_t0(path: Path, n_around=160, n_along=20) -> Surface:
    t, z = np.meshgrid(np.linspace(0, 2 * np.pi, n_around, endpoint=False), np.linspace(0, LENGTH, n_along + 1),
                       indexing="ij")
    points = np.stack([RADIUS * np.cos(t).ravel(), RADIUS * np.sin(t).ravel(), z.ravel()], 1)
    i, j = np.meshgrid(np.arange(n_around), np.arange(n_along), indexing="ij")
    a, b = (i * (n_along + 1) + j).ravel(), (((i + 1) % n_around) * (n_along + 1) + j).ravel()
    surface = Surface(points, np.concatenate([np.stack([a, b, b + 1], 1), np.stack([a, b + 1, a + 1], 1)]))
    write_surface(path, surface)
    return surface


@pytest.fixture(scope="module")
def meshes(tmp_path_factory):
    """Gmsh-written .msh files with Gmsh's own qualities: a valid tet10 tube, the same tube with one
    edge node pushed to invert its tets, and an extruded wedge18 tube; and T0 as an STL."""
    folder = tmp_path_factory.mktemp("gmsh")
    options = {"Mesh.MeshSizeMax": SIZE, "General.NumThreads": 1, "General.Verbosity": 1}
    out = {}
    with gmsh_model("tet"), gmsh_options(**options):
        _gmsh_tube(prisms=False)
        out["tet"] = (folder / "tet.msh", _gmsh_qualities())
        gmsh.write(str(out["tet"][0]))
        bad_edge = _invert_near_corner()
        out["inverted"] = (folder / "inverted.msh", _gmsh_qualities(), bad_edge)
        gmsh.write(str(out["inverted"][0]))
    with gmsh_model("wedge"), gmsh_options(**options):
        _gmsh_tube(prisms=True)
        out["wedge"] = (folder / "wedge.msh", _gmsh_qualities())
        gmsh.write(str(out["wedge"][0]))
    out["t0"] = folder / "t0.stl"
    _cylinder_t0(out["t0"])
    return out


def _matched(mesh, cell_type, gmsh_centroids):
    """Return for each Gmsh element the row of the same element in our block (by corner centroid)."""
    block = mesh.block(cell_type)
    ours = mesh.points[block.data[:, : 4 if cell_type == "tetra10" else 6]].mean(1)
    distance, row = cKDTree(ours).query(gmsh_centroids)
    assert distance.max() < 1e-9
    return block, row


def test_radius_ratio_is_gmsh_gamma(meshes):
    path, quality = meshes["tet"]
    mesh = read(path)
    centroid, q = quality["tetra10"]
    block, row = _matched(mesh, "tetra10", centroid)
    assert tet_radius_ratio(mesh.points, block.data[row]) == pytest.approx(q["gamma"], rel=1e-9, abs=1e-12)


@pytest.mark.parametrize("case", ["tet", "inverted", "wedge"])
def test_det_jacobian_bounds_bracket_gmsh(meshes, case):
    """Our certified bounds bracket Gmsh's minDetJac / maxDetJac (same reference elements), and the
    signs of the minima agree element by element."""
    path, quality = meshes[case][:2]
    mesh = read(path)
    for cell_type, (centroid, q) in quality.items():
        block, row = _matched(mesh, cell_type, centroid)
        lower, upper = jacobian_bounds(mesh.points, block.data[row], cell_type)
        scale = np.abs(q["maxDetJac"]).max()
        assert (lower <= q["minDetJac"] + 1e-9 * scale).all()
        assert (upper >= q["maxDetJac"] - 1e-9 * scale).all()
        assert (np.sign(lower) == np.sign(q["minDetJac"])).all()
    if case == "inverted":
        assert (q["minDetJac"] < 0).sum() >= 2


def test_verify_passes_on_gmsh_tube(meshes, tmp_path, capsys):
    path, quality = meshes["tet"]
    out = tmp_path / "report.json"
    assert main(["verify", str(path), "--reference", str(meshes["t0"]), "--json", str(out),
                 "--max-deviation-rel", "0.05"]) == 0
    report = json.loads(out.read_text())
    assert report["passed"] and report["failed"] == []
    gates = {g["name"]: g for g in report["gates"]}
    assert gates["valid"]["passed"] and gates["deviation_rel"]["passed"]
    gamma = quality["tetra10"][1]["gamma"]
    assert report["metrics"]["tet_radius_ratio"]["min"] == pytest.approx(gamma.min())
    assert report["metrics"]["tet_radius_ratio"]["max"] == pytest.approx(gamma.max())
    assert report["mesh"]["volume"] == pytest.approx(np.pi * RADIUS**2 * LENGTH, rel=1e-3)
    assert abs(report["mesh"]["volume_error"]) < 1e-3
    assert report["metrics"]["deviation_wall_to_reference_rel"]["max"] < 0.01
    assert "gate valid" in capsys.readouterr().out


def test_inverted_tube_names_gmsh_invalid_elements(meshes, tmp_path):
    path, quality, bad_edge = meshes["inverted"]
    out = tmp_path / "report.json"
    assert main(["verify", str(path), "--json", str(out)]) == 4
    report = json.loads(out.read_text())
    valid = next(g for g in report["gates"] if g["name"] == "valid")
    centroid, q = quality["tetra10"]
    gmsh_bad = centroid[q["minDetJac"] < 0]
    named = np.array([i["location"] for i in valid["items"]])
    assert valid["failures"] == len(gmsh_bad)
    assert cKDTree(gmsh_bad).query(named)[0].max() < 1e-5


def _broken_mesh(path: Path, out: Path):
    """Write a copy of the tube with one tet10 mirrored (inverted) and one wall vertex moved 0.15
    outward off the wall; return (the mirrored element's row, its centroid, the moved vertex)."""
    from exporters import write

    mesh = read(path)
    block = mesh.block("tetra10")
    row = int(np.argmin(np.abs(mesh.points[block.data[:, :4]].mean(1)[:, 2] - LENGTH / 2)))
    block.data[row] = block.data[row][[1, 0, 2, 3, 4, 6, 5, 9, 8, 7]]
    wall = mesh.block("triangle6")
    wall_vertices = np.unique(wall.data[wall.tags == 1][:, :3])
    z = mesh.points[wall_vertices, 2]
    vertex = wall_vertices[np.argmin(np.abs(z - 1.0))]
    mesh.points[vertex, :2] *= 1.15
    write(out, mesh)
    return row, mesh.points[block.data[row, :4]].mean(0), mesh.points[vertex].copy()


def test_broken_mesh_fails_with_exit_4_and_names_the_elements(meshes, tmp_path, capsys):
    """By default only validity gates; with --max-deviation-rel the moved wall vertex's facets are
    named too (the wall -> T0 deviation of its facets is ≈ 0.15 / 0.5 = 0.3 of an edge)."""
    broken = tmp_path / "broken.msh"
    row, centroid, moved = _broken_mesh(meshes["tet"][0], broken)
    out, html = tmp_path / "broken.json", tmp_path / "broken.html"
    args = ["verify", str(broken), "--reference", str(meshes["t0"]), "--json", str(out), "--report", str(html)]
    assert main(args) == 4
    assert json.loads(out.read_text())["failed"] == ["valid"]
    capsys.readouterr()
    assert main(args + ["--max-deviation-rel", "0.2"]) == 4
    assert "valid" in capsys.readouterr().err
    report = json.loads(out.read_text())
    assert set(report["failed"]) == {"valid", "deviation_rel"}
    gates = {g["name"]: g for g in report["gates"]}
    assert gates["valid"]["failures"] == 1
    (bad,) = gates["valid"]["items"]
    assert bad["items"] == "tetra10" and np.allclose(bad["location"], centroid)
    mesh_row = bad["index"]
    off = [i for i in gates["deviation_rel"]["items"] if i["items"] == "wall facet"]
    assert off and all(np.linalg.norm(np.array(i["location"]) - moved) < SIZE for i in off)
    page = html.read_text()
    assert "FAIL" in page and f"<td>tetra10</td><td>{mesh_row}</td>" in page
    assert mesh_row == row


def test_prism_report_and_json_roundtrip(meshes, tmp_path):
    mesh = read(meshes["wedge"][0])
    report = build_report(mesh)
    assert report["passed"]
    assert report["metrics"]["wedge_shape"]["max"] <= 1 + 1e-12
    assert report["mesh"]["volume"] == pytest.approx(np.pi * RADIUS**2 * LENGTH, rel=1e-3)
    write_report(tmp_path / "r.json", report)
    assert json.loads((tmp_path / "r.json").read_text()) == report


def test_thresholds_switch_gates(meshes):
    path, quality = meshes["tet"]
    report = build_report(read(path), thresholds={"min_radius_ratio": 0.7, "max_dihedral": 179.0})
    gates = {g["name"]: g for g in report["gates"]}
    assert report["failed"] == ["radius_ratio"] and gates["max_dihedral"]["passed"]
    assert gates["radius_ratio"]["failures"] == (quality["tetra10"][1]["gamma"] < 0.7).sum()
    assert gates["deviation_rel"]["passed"] is None


@pytest.mark.skipif(not CHROMIUM.exists(), reason="needs Debian's chromium at /usr/bin/chromium")
def test_html_report_opens_in_chromium_and_shows_plots(meshes, tmp_path):
    import matplotlib.colors
    from matplotlib.image import imread

    from verification.pictures import CAP_COLOURS, MARK

    html = tmp_path / "report.html"
    assert main(["verify", str(meshes["tet"][0]), "--reference", str(meshes["t0"]), "--report", str(html)]) == 0
    flags = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
             "--disable-background-networking", "--disable-component-update", "--disable-sync",
             f"--user-data-dir={tmp_path / 'profile'}", "--window-size=1200,2400"]
    shot = tmp_path / "shot.png"
    run = subprocess.run([str(CHROMIUM), *flags, f"--screenshot={shot}", "--dump-dom", html.resolve().as_uri()],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0 and shot.is_file()
    n_plots = html.read_text().count("<img class='plot")
    assert n_plots >= 8
    assert f'data-plots="ok {n_plots}"' in run.stdout
    image = imread(shot)[..., :3]
    bar_blue = np.all(np.abs(image - np.array([31, 119, 180]) / 255) < 0.03, axis=2)
    assert bar_blue.sum() > 2000
    # the mesh pictures: boundary by id with the worst elements marked and labelled, and the cut
    page = html.read_text()
    assert page.count("class='plot mesh'") == 2 and "alt='mesh view'" in page and "alt='layer cut'" in page
    for label in ("min scaled Jacobian", "min dihedral angle", "max deviation from T0"):
        assert label in page
    def shown(colour, tol=0.03):
        return np.all(np.abs(image - np.array(matplotlib.colors.to_rgb(colour))) < tol, axis=2).sum()
    assert shown(MARK) > 300  # the magenta rings and label frames
    assert shown(CAP_COLOURS[0], 0.12) > 50 and shown(CAP_COLOURS[1], 0.12) > 50  # both caps, shaded


def test_boundary_layer_of_a_tube_with_three_prism_layers(tmp_path):
    """The exact P2 tube (tet10 core + 3 wedge18 rings of total thickness 0.25 · edge): every wall
    facet stands on 3 layers, coverage 1, thickness ≈ 0.075 (centroids sit slightly inside r)."""
    from verification.tube_mesh import quadratic_tube

    mesh = quadratic_tube(radius=RADIUS, length=2.0, edge=0.3, n_layers=3, thickness=0.25)
    t0 = _cylinder_t0(tmp_path / "t0.stl", n_along=10)
    t0.points[:, 2] *= 2.0 / LENGTH
    report = build_report(mesh, reference=t0, thresholds={"min_layer_coverage": 1.0})
    assert report["passed"], report["failed"]
    n_wall = int((mesh.facets[1].tags == 1).sum())
    assert report["boundary_layer"]["layers"] == {"3": n_wall}
    assert report["boundary_layer"]["coverage"] == 1.0
    thickness = report["metrics"]["layer_thickness"]
    assert 0.97 * 0.075 < thickness["min"] <= thickness["max"] < 0.075 + 1e-12
    assert report["metrics"]["layer_count"]["min"] == 3
    assert report["mesh"]["volume"] == pytest.approx(np.pi * RADIUS**2 * 2.0, rel=2e-3)


def test_layer_height_picture_shows_where_the_layer_was_thinned(tmp_path):
    """The HTML report's wall coloured by layer height: the exact tube with its layer thinned to a
    quarter on one side (x > 0) has a quarter of the height there, the full one on the other side,
    and the picture is in the report."""
    from verification.pictures import layer_view, wall_layer_height
    from verification.tube_mesh import quadratic_tube

    mesh = quadratic_tube(radius=RADIUS, length=2.0, edge=0.3, n_layers=3, thickness=0.25)
    wall = np.unique(mesh.facets[1].data[mesh.facets[1].tags == 1])
    inner = np.setdiff1d(np.unique(mesh.block("wedge18").data), wall)
    side = inner[mesh.points[inner, 0] > 0]
    radial = mesh.points[side, :2] / np.linalg.norm(mesh.points[side, :2], axis=1, keepdims=True)
    depth = RADIUS - np.linalg.norm(mesh.points[side, :2], axis=1)
    mesh.points[side, :2] += 0.75 * depth[:, None] * radial  # each layer node 3/4 of the way back to the wall
    corners, ids, height = wall_layer_height(mesh)
    x = mesh.points[corners[ids == 1, :3], 0]
    thin, thick = height[(x > 1e-9).all(axis=1)], height[(x < -1e-9).all(axis=1)]
    assert len(thin) and len(thick)
    assert np.median(thin) == pytest.approx(0.25 * np.median(thick), rel=0.05)
    html = tmp_path / "r.html"
    write_report(html, build_report(mesh), mesh=mesh)
    assert "alt='layer height'" in html.read_text()
    assert layer_view(quadratic_tube(radius=RADIUS, length=2.0, edge=0.3, n_layers=0)) is None


def test_verify_json_on_stdout_and_scale(meshes, capsys):
    """`--json` without a file prints the report; `--scale 2` scales MESH and T0 alike (volume × 8,
    relative deviation unchanged)."""
    path = str(meshes["tet"][0])
    assert main(["verify", path, "--reference", str(meshes["t0"]), "--json"]) == 0
    plain = json.loads(capsys.readouterr().out)
    assert main(["verify", path, "--reference", str(meshes["t0"]), "--scale", "2", "--json", "-"]) == 0
    scaled = json.loads(capsys.readouterr().out)
    assert scaled["mesh"]["volume"] == pytest.approx(8 * plain["mesh"]["volume"])
    rel = "deviation_wall_to_reference_rel"
    assert scaled["metrics"][rel]["max"] == pytest.approx(plain["metrics"][rel]["max"], rel=1e-6)


def test_verify_refuses_bad_input(tmp_path, capsys):
    assert main(["verify", str(tmp_path / "missing.msh")]) == 2
    assert "missing.msh" in capsys.readouterr().err
    with pytest.raises(SystemExit) as stop:
        main(["verify", "x.msh", "--max-deviation-rel", "nonsense"])
    assert stop.value.code == 2


def test_deviation_sees_the_curving(tmp_path):
    """On the exact P2 tube the wall → T0 deviation is far below the straight-sided copy's, whose
    chords sag by up to h²/(8R) between the nodes that lie on the cylinder."""
    from verification.deviation import deviation_metrics
    from verification.boundary import boundary_faces
    from verification.tube_mesh import quadratic_tube

    t0 = _cylinder_t0(tmp_path / "t0.stl", n_around=720, n_along=10)
    t0.points[:, 2] *= 2.0 / LENGTH
    worst = {}
    for curved in (True, False):
        mesh = quadratic_tube(radius=RADIUS, length=2.0, edge=0.3, curved=curved)
        wall = boundary_faces(mesh).select("triangle6", 1)
        worst[curved] = deviation_metrics(mesh.points, wall, t0)[0].values.max()
    assert worst[False] < 0.3**2 / (8 * RADIUS) * 1.5
    assert worst[False] > 10 * worst[True]


def test_size_conformity_from_a_sizing_on_t0(meshes):
    """A sizing given per T0 point is interpolated onto the wall: a constant 0.5 on T0 equals
    `sizing=0.5`, and the edge ratios are the wall edge lengths / 0.5."""
    from vascfem.surface.io import read_surface

    mesh, t0 = read(meshes["tet"][0]), read_surface(meshes["t0"])
    on_t0 = build_report(mesh, reference=t0, sizing=np.full(t0.n_points, SIZE))["metrics"]["edge_conformity"]
    constant = build_report(mesh, sizing=SIZE)["metrics"]["edge_conformity"]
    assert on_t0["count"] == constant["count"] > 0
    assert on_t0["median"] == pytest.approx(constant["median"]) and on_t0["max"] == pytest.approx(constant["max"])
    assert 0.5 < constant["median"] < 1.5


@pytest.mark.parametrize("suffix", [".vtu", ".h5", ".xdmf"])
def test_verify_reads_other_formats(meshes, tmp_path, suffix):
    """The same tube written as VTU, native HDF5 and XDMF verifies to the same figures as the .msh."""
    from exporters import write

    mesh = read(meshes["tet"][0])
    write(tmp_path / f"tube{suffix}", mesh)
    via = read(tmp_path / f"tube{suffix}")
    a, b = build_report(mesh), build_report(via)
    assert b["passed"] and b["mesh"]["cells"] == a["mesh"]["cells"]
    assert b["mesh"]["volume"] == pytest.approx(a["mesh"]["volume"], rel=1e-12)
    for name in ("jacobian_min.tetra10", "tet_radius_ratio", "wall_valence"):
        assert b["metrics"][name]["min"] == pytest.approx(a["metrics"][name]["min"], rel=1e-9)
