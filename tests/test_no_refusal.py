"""No valid vessel refused (issue 28): the example vessel at the coarse end of a mesh-independence
study, with the boundary layer on, meshes (exit 0), Gmsh finds every element valid, and the layer's
coverage is reported as shares of the wall area. The full sweep (every shared model × R_el) is
`benchmarks/layer_sweep.py`; its table is in benchmarks/README.md."""

import contextlib
import io
import json

import pytest

from test_pipeline import gmsh_check
from vascfem.app.cli import main
from vascfem.app.example import build_example_vessel
from vascfem.surface.io import write_surface

pytestmark = pytest.mark.xdist_group("no_refusal")


@pytest.fixture(scope="module")
def vessel_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("vessel") / "example_vessel.stl"
    write_surface(path, build_example_vessel())
    return path


def _mesh(argv) -> tuple[int, dict | None, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main([str(a) for a in argv])
    return code, json.loads(out.getvalue()) if code == 0 else None, err.getvalue()


@pytest.mark.parametrize("rel", [0.5, 0.7, 0.8, 1.0])
def test_the_example_vessel_meshes_with_its_layer_at_a_coarse_rel(vessel_file, tmp_path, rel):
    """All were refused before: at 0.5 and 0.7 "boundary layer still tangled at 3–8 wall vertices after
    12 halvings" (the directions at the aneurysm's neck grazed their triangles), at 0.8 "surface
    self-intersects", at 1.0 "remeshing left 2 degenerate triangles" (the remesher now shrinks the
    target where it is too long for the geometry)."""
    out = tmp_path / "v.msh"
    code, summary, err = _mesh(["mesh", vessel_file, "--rel", rel, "-o", out, "--json"])
    assert code == 0, err
    volume = next(s for s in summary["stages"] if s["name"] == "volume")
    shares = [volume[f"bl_area_share_{k}"] for k in ("full", "thinned", "none")]
    assert sum(shares) == pytest.approx(1.0) and min(shares) >= 0
    assert volume["bl_area_share_none"] <= 0.02
    elements, _ = gmsh_check(out)
    assert set(elements) == {"Tetrahedron 10", "Prism 18"}
    assert all(least > 0 for _, least in elements.values())
    named = [w for w in summary["warnings"] if w.startswith("boundary layer: full on")]
    assert bool(named) == (volume["bl_area_below_half"] > 0)
