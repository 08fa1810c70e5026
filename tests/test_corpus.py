"""Issue 28's class, tested on a corpus and not on one sample (part 5): label maps of the shared models at
CT / MR voxels (anisotropic, 0.5–1 mm) through marching cubes, open at the image border, closed (the label
padded), an end rounded inside the image, small holes punched (`marching.CORPUS`). A CI-sized selection
meshes at the defaults and with --smooth taubin: exit 0, Gmsh finds every element valid (minDetJac > 0),
the layer's coverage reported; the smoothed walls have no crossing. `benchmarks/corpus.py` sweeps the
whole corpus across R_el."""

import json

import numpy as np
import pytest

from marching import CORPUS, HOLE_VOXELS, corpus_surface
from test_marching_cubes import _mesh
from test_pipeline import gmsh_qualities
from vascfem.errors import BadInputError
from vascfem.geometry.intersections import self_intersections
from vascfem.pipeline import load_model, run_pipeline
from vascfem.surface.check import repair_surface
from vascfem.surface.io import write_surface

pytest.importorskip("skimage", reason="scikit-image (the test extra) makes the marching-cubes surfaces")

pytestmark = pytest.mark.xdist_group("corpus")
"""One worker makes and meshes each surface once (the module's fixtures; `--dist loadgroup`)."""

MESHED = ("aorta_ct", "carotid_cta_closed", "aorta_ct_holes", "carotid_cta_rounded")
"""The CI selection: open (CT voxels), closed (CTA voxels), holes punched, an end rounded inside the image."""

SHAPED = MESHED + ("ica_mra_holes", "aneurysm_mra_rounded")
"""The cases whose making is tested here (the rest are made by `benchmarks/corpus.py`)."""


@pytest.fixture(scope="module")
def case_file(tmp_path_factory, data_dir):
    """Return case name -> (the file its surface is written to, facts, folder, the surface), each made once."""
    made = {}

    def make(name):
        if name not in made:
            surface, facts = corpus_surface(name, data_dir)
            folder = tmp_path_factory.mktemp(name)
            path = folder / f"{name}.stl"
            write_surface(path, surface)
            made[name] = (path, facts, folder, surface)
        return made[name]
    return make


@pytest.fixture(scope="module")
def meshed(case_file):
    """Return (case, smoothing) -> the CLI's run at the defaults: exit code, stderr, --json summary, mesh path."""
    runs = {}

    def run(name, smooth):
        if (name, smooth) not in runs:
            path, facts, folder, _ = case_file(name)
            out = folder / f"{smooth}.msh"
            argv = ["mesh", path, "-o", out, "--json", "--smooth", smooth]
            for k in facts["hole_loops"]:
                argv += ["--fill-hole", k]
            code, stdout, err = _mesh(argv)
            runs[name, smooth] = {"code": code, "err": err, "mesh": out, "facts": facts,
                                  "summary": json.loads(stdout) if code == 0 else None}
        return runs[name, smooth]
    return run


@pytest.mark.parametrize("name", SHAPED)
def test_each_corpus_case_is_one_staircase_piece_open_where_it_says(name, case_file):
    """Voxels as named (per axis), one component; open: a loop per end; closed: none; a rounded end closed
    inside the image; each punched hole one loop more."""
    _, facts, _, surface = case_file(name)
    _, voxel, closed, rounded, holes = CORPUS[name]
    assert facts["voxel_mm"] == pytest.approx(voxel) and facts["spacing_mm"] == max(voxel)
    assert facts["components"] == 1
    assert len(facts["holes"]) == len(facts["hole_loops"]) == holes
    assert facts["loops"] == (0 if closed else facts["ends"] - len(rounded)) + holes
    assert len(facts["end_radii_mm"]) == facts["ends"]
    assert all(r == pytest.approx(HOLE_VOXELS * max(voxel)) for _, r in facts["holes"])
    assert len(self_intersections(surface)) == 0


@pytest.mark.parametrize("name", [n for n in SHAPED if CORPUS[n][4]])
def test_the_holes_named_are_filled(name, case_file):
    _, facts, _, surface = case_file(name)
    _, report = repair_surface(surface, fill_hole=tuple(facts["hole_loops"]))
    assert report.counts["holes_filled"] == len(facts["holes"])
    assert [loop.index for loop in report.loops if loop.action == "hole"] == facts["hole_loops"]


def test_the_check_fills_the_punched_holes_by_itself(case_file):
    """Drop-outs a voxel in radius on a staircase wall are filled without --fill-hole, the ends kept, none unsure."""
    _, facts, _, surface = case_file("aorta_ct_holes")
    _, report = repair_surface(surface)
    assert report.counts["holes_filled"] == len(facts["holes"])
    assert [loop.index for loop in report.loops if loop.action == "hole"] == facts["hole_loops"]
    assert not any(loop.unsure for loop in report.loops)
    assert any(f"filled {len(facts['holes'])} hole(s) in the wall with a fan" in r for r in report.repairs)


def test_a_hole_kept_open_that_the_ends_stage_cannot_cut_is_refused_naming_the_loop_flags(case_file):
    """A loop the ends stage cannot cut (here a drop-out kept by --keep-opening, as an unsure loop is kept): the
    refusal says what to try, --fill-hole K / --keep-opening K as `vascfem info` numbers the loops."""
    path, facts, _, _ = case_file("aorta_ct_holes")
    with pytest.raises(BadInputError, match=r"no clean planar cut .*`--fill-hole K` closes it as a hole in the wall, "
                                            r"`--keep-opening K` keeps it as an end"):
        run_pipeline(path, keep_opening=(facts["hole_loops"][0],), until="openings")


@pytest.mark.parametrize("name", MESHED)
def test_smoothing_the_staircase_makes_no_crossing(name, case_file):
    """Taubin and Laplace on the corpus walls: no crossing left (those they make are pulled back, reported)."""
    path, facts, _, _ = case_file(name)
    for smooth in ("taubin", "laplace"):
        model = run_pipeline(path, smooth=smooth, fill_hole=tuple(facts["hole_loops"]), until="openings")
        assert len(self_intersections(model.reference)) == 0
        counts = next(r for r in model.log if r.name == "smooth").counts
        assert counts["pulled_back"] >= 0 and len(counts["pulled_back_at"]) <= counts["pulled_back"]


@pytest.mark.slow
@pytest.mark.parametrize("smooth", ("none", "taubin"))
@pytest.mark.parametrize("name", MESHED)
def test_corpus_meshes_at_the_defaults_gmsh_valid_with_the_layer_coverage_reported(name, smooth, meshed):
    run = meshed(name, smooth)
    assert run["code"] == 0, run["err"]
    qualities, names = gmsh_qualities(run["mesh"], "minDetJac")
    assert set(qualities) == {"Tetrahedron 10", "Prism 18"}
    assert all((q["minDetJac"] > 0).all() for q in qualities.values())
    assert {"wall", "inlet", "core", "boundary_layer"} <= names
    volume = next(s for s in run["summary"]["stages"] if s["name"] == "volume")
    shares = [volume[f"bl_area_share_{k}"] for k in ("full", "thinned", "none")]
    assert all(0 <= s <= 1 for s in shares) and sum(shares) == pytest.approx(1)
    assert volume["bl_area_share_none"] <= 0.02  # issue 28's bar
    stages = [s["name"] for s in run["summary"]["stages"]]
    assert ("smooth" in stages) == (smooth != "none")
    holes = len(run["facts"]["holes"])
    assert any(f"filled {holes} hole(s) in the wall" in w for w in run["summary"]["warnings"]) == (holes > 0)


@pytest.mark.slow
@pytest.mark.parametrize("name", MESHED)
def test_every_end_of_the_vessel_becomes_an_opening(name, meshed):
    run = meshed(name, "none")
    assert run["code"] == 0, run["err"]
    caps = [k for k, v in run["summary"]["boundary_ids"].items() if v != "wall"]
    assert len(caps) == run["facts"]["ends"]


@pytest.mark.parametrize("name", [n for n in CORPUS if CORPUS[n][3]])
def test_an_end_rounded_inside_the_image_is_cut_at_its_domes_base(name, case_file, data_dir, manifest):
    """An open surface with a blind end of the label: the rounded end is found and cut as on a closed surface,
    within 0.5 R of where the label's half ball begins (the dome's base; measured: 0.07-0.38 R in, the staircase
    and the shoulder rule), and warned about; the aneurysm's sac stays wall, unreported (the surface is open)."""
    path, facts, _, _ = case_file(name)
    model = run_pipeline(path, until="openings")
    assert len(model.openings) == facts["ends"]
    entry, _, _, rounded, _ = CORPUS[name]
    clean = load_model(data_dir / manifest[entry]["surfaces"][0]["file"], scale=manifest[entry]["scale_to_mm"]).openings
    for k in rounded:
        o = clean[k]
        new = min(model.openings, key=lambda q: np.linalg.norm(q.center - o.center))
        depth = float((o.center - new.center) @ o.normal) / o.radius
        assert -0.1 < depth < 0.5 and abs(new.radius / o.radius - 1) < 0.06, (depth, new.radius / o.radius)
    assert [c.kind for c in model.ends if c.kind != "left closed"] == ["tip cut"] * len(rounded)
    assert sum("tip cut at (" in w for w in model.warnings) == len(rounded)
    assert not any(c.kind == "left closed" for c in model.ends) and not any("left closed" in w for w in model.warnings)
