"""The built-in example vessel and `vascfem demo`."""

import json

import numpy as np
import pytest

from test_openings import fans_closed_volume
from vascfem.app.cli import main
from vascfem.app.example import end_centers, build_example_vessel
from vascfem.surface.openings import find_openings
from vascfem.surface.io import read_surface
from vascfem.geometry.topology import edge_valence, triangle_components


@pytest.fixture(scope="module")
def vessel():
    return build_example_vessel()


def test_example_vessel_is_an_open_manifold_outward_bifurcation(vessel):
    _, _, count = edge_valence(vessel.triangles)
    assert set(np.unique(count).tolist()) == {1, 2}, "manifold, with open ends"
    assert triangle_components(vessel.triangles)[0] == 1
    assert fans_closed_volume(vessel) > 0, "outward"
    assert 2000 < vessel.n_triangles < 8000
    ops = find_openings(vessel)
    assert len(ops) == 3
    centres = np.array([o.center for o in ops])
    assert np.allclose(centres, end_centers(), atol=1e-6)  # ordered by area: parent, then the branches
    assert np.allclose([o.radius for o in ops], [2.0, 1.5, 1.3], rtol=0.01)
    assert ops[0].normal @ [0, 0, -1] > 0.999
    # extent in mm: 30 of parent, branches up to z ≈ 13
    assert np.allclose(vessel.points[:, 2].min(), -30.0) and 12 < vessel.points[:, 2].max() < 15


def test_example_has_stenosis_and_aneurysm(vessel):
    p = vessel.points
    radial = np.linalg.norm(p[:, :2], axis=1)
    throat = radial[np.abs(p[:, 2] + 20.0) < 0.3].max()
    assert 1.0 < throat < 1.3  # r = 2 − 0.9 at the throat
    assert radial[np.abs(p[:, 2] + 8.0) < 0.5].max() > 4.5  # the aneurysm dome (3.2 + 1.7 from the axis)


def test_demo_command_writes_its_files(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "-o", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert (out / "example_vessel.stl").is_file() and (out / "capped.vtp").is_file()
    assert [o["cap_id"] for o in summary["openings"]] == [2, 3, 4]
    assert summary["openings"][0]["name"] == "inlet"
    capped = read_surface(out / "capped.vtp")
    _, _, count = edge_valence(capped.triangles)
    assert np.all(count == 2)
    assert sorted(set(capped.ids.tolist())) == [1, 2, 3, 4]
    wall = read_surface(out / "example_vessel.stl")
    assert wall.n_triangles == summary["surface"]["triangles"]
    assert np.count_nonzero(capped.ids == 1) == wall.n_triangles, "capped.vtp is T0 with its caps"
    assert (out / "remeshed.vtp").is_file() and (out / "example_vessel.msh").is_file()
    assert summary["mesh"]["tetra10"] > 0 and summary["mesh"]["wedge18"] > 0
    assert [s["name"] for s in summary["stages"]][:4] == ["check", "ends", "openings", "cap"]
