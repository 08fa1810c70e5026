"""Marching-cubes surfaces of the shared models (issue 15, item 4): staircase walls, ends open where
the image border cuts them (`marching.py`). Each meshes with default options, is Gmsh-valid, and the
layer's thinning is reported; a layer that would leave too much of the wall without a usable
thickness is refused with the alternatives named, exit 3, nothing written."""

import contextlib
import io
import json
import re

import pytest

from marching import SPACING_OF_RADIUS, marching_cubes_surface
from test_pipeline import gmsh_qualities
from vascfem.app.cli import main
from vascfem.surface.io import write_surface

pytest.importorskip("skimage", reason="scikit-image (the test extra) makes the marching-cubes surfaces")

pytestmark = pytest.mark.xdist_group("marching_cubes")
"""One worker meshes each surface once (the module's fixtures; `--dist loadgroup`, the README's test command)."""

MODELS = ("carotid_bifurcation", "abdominal_aorta", "cerebral_aneurysm")


def _mesh(argv) -> tuple[int, str, str]:
    """Return (exit code, stdout, stderr) of the CLI."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main([str(a) for a in argv])
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def mc_surface(tmp_path_factory, manifest, data_dir):
    """Return model id -> (its marching-cubes surface written to a file, facts, folder), made once."""
    made = {}

    def make(model_id):
        if model_id not in made:
            m = manifest[model_id]
            surface, facts = marching_cubes_surface(data_dir / m["surfaces"][0]["file"], scale=m["scale_to_mm"])
            folder = tmp_path_factory.mktemp(model_id)
            path = folder / f"{model_id}_mc.stl"
            write_surface(path, surface)
            made[model_id] = (path, facts, folder)
        return made[model_id]
    return make


@pytest.fixture(scope="module", params=MODELS)
def meshed(request, mc_surface, manifest):
    """One marching-cubes surface per model, meshed once with default options (and a JSON report)."""
    m = manifest[request.param]
    path, facts, folder = mc_surface(request.param)
    code, out, err = _mesh(["mesh", path, "--scale", m["scale_to_mm"], "-o", folder / "mesh.msh",
                            "--report", folder / "report.json", "--json"])
    return {"model": m, "facts": facts, "folder": folder, "code": code, "err": err,
            "summary": json.loads(out) if code == 0 else None,
            "report": json.loads((folder / "report.json").read_text()) if code == 0 else None}


@pytest.mark.slow
def test_surfaces_follow_the_spacing_rule_and_stay_open_at_every_end(meshed):
    facts, m = meshed["facts"], meshed["model"]
    smallest = min(loop["mean_radius_mm"] for loop in m["surfaces"][0]["stats"]["loops"])
    assert facts["spacing_mm"] == pytest.approx(SPACING_OF_RADIUS * smallest, rel=0.05)
    assert facts["loops"] == facts["ends"] == len(m["surfaces"][0]["stats"]["loops"])
    assert facts["components"] == 1


@pytest.mark.slow
def test_marching_cubes_surfaces_mesh_with_defaults_and_gmsh_finds_them_valid(meshed):
    assert meshed["code"] == 0, meshed["err"]
    qualities, names = gmsh_qualities(meshed["folder"] / "mesh.msh", "minDetJac")
    assert set(qualities) == {"Tetrahedron 10", "Prism 18"}
    assert all((q["minDetJac"] > 0).all() for q in qualities.values())
    assert {"wall", "inlet", "core", "boundary_layer"} <= names
    assert meshed["report"]["passed"]


@pytest.mark.slow
def test_the_layer_covers_the_whole_wall_and_its_thinning_is_reported(meshed):
    assert meshed["code"] == 0, meshed["err"]
    layer = meshed["report"]["boundary_layer"]
    assert layer["coverage"] == 1.0 and layer["full_coverage"] == 1.0 and layer["max_layers"] == 3
    thinning = layer["thinning"]
    volume = next(s for s in meshed["summary"]["stages"] if s["name"] == "volume")
    assert thinning["thinned_share"] == volume["bl_area_share_thinned"]
    assert thinning["none_share"] == volume["bl_area_share_none"]
    assert thinning["least_factor"] == volume["bl_min_factor"]
    assert thinning["full_share"] + thinning["thinned_share"] + thinning["none_share"] == pytest.approx(1)
    assert 0 <= thinning["none_share"] <= thinning["below_half_share"] <= 1 - thinning["full_share"]
    assert thinning["none_share"] <= 0.01
    assert 0 < thinning["least_factor"] <= 1
    named = [w for w in meshed["summary"]["warnings"] if w.startswith("boundary layer: full on")]
    assert len(named) == (1 if thinning["regions"] else 0)


@pytest.mark.slow
def test_a_layer_that_does_not_fit_is_meshed_thin_and_refused_only_by_the_coverage_gate(mc_surface, manifest):
    """20 edge lengths of layer in the carotid: the opposite wall keeps it under 10% on about a third
    of the wall. Meshed, with that share reported and named in a warning; with --layer-coverage-min
    0.9: exit 4, the alternatives named, nothing written."""
    path, _, folder = mc_surface("carotid_bifurcation")
    out = folder / "thick.msh"
    code, stdout, err = _mesh(["mesh", path, "--scale", 1000, "--bl-thickness", 20, "-o", out, "--json"])
    assert code == 0, err
    volume = next(s for s in json.loads(stdout)["stages"] if s["name"] == "volume")
    assert 0.1 < volume["bl_area_share_none"] < 0.9
    assert any(f"ended (under 10% of the requested thickness) on {100 * volume['bl_area_share_none']:.2f}%" in w
               for w in json.loads(stdout)["warnings"])
    refused = folder / "refused.msh"
    code, stdout, err = _mesh(["mesh", path, "--scale", 1000, "--bl-thickness", 20, "-o", refused,
                               "--layer-coverage-min", 0.9])
    assert code == 4 and stdout == ""
    assert re.search(r"boundary layer covers \d+\.\d\d% of the wall area with a usable layer .* less than "
                     r"--layer-coverage-min 0.9", err)
    for alternative in ("--smooth taubin", "--bl-thickness", "--boundary-layer"):
        assert alternative in err
    assert not [p for p in folder.iterdir() if p.name.startswith("refused")]


def test_slabs_give_the_one_piece_marching_cubes_surface(monkeypatch):
    """Marching cubes on slabs (for big grids) welds to the surface of one call: same vertices, same
    triangles, no seam left open at a slab boundary."""
    import numpy as np

    import marching
    from skimage.measure import marching_cubes
    from vascfem.geometry.topology import boundary_loops

    x, y, z = np.meshgrid(*(np.arange(40.0),) * 3, indexing="ij")
    label = ((x - 19.3) ** 2 / 2 + (y - 20.1) ** 2 + (z - 19.7) ** 2 < 120) | (np.hypot(y - 20, z - 20) < 5)
    mask = np.ones(label.shape, dtype=bool)
    mask[:, 30:, 30:] = False  # a masked corner crosses every slab boundary too
    v, f, _, _ = marching_cubes(label.astype(np.float32), level=0.5, spacing=(0.5,) * 3, mask=mask,
                                gradient_direction="ascent")
    monkeypatch.setattr(marching, "SLAB_VOXELS", 7 * 40 * 40)  # 7 layers: 6 slabs share 5 layers
    points, triangles = marching.slab_marching_cubes(label, mask, 0.5)
    assert len(points) == len(v) and len(triangles) == len(f)
    key = lambda p, t: {tuple(sorted(map(tuple, np.round(p[tri], 9)))) for tri in t}  # noqa: E731
    assert key(points, triangles) == key(v.astype(np.float64), f)
    assert len(boundary_loops(triangles)) == 2  # the tube across every slab, open at the array's two ends
