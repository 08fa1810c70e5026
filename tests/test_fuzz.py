"""Fuzzing with the shared real surfaces: every corrupted input ends cleanly (a valid mesh with its
repairs named, or exit 2/3 with one error line and nothing written), never in an internal error.

Fixed seeds, so CI runs the same cases every time: numbered cases (`fuzz_cases.case_from_seed`,
the generator benchmarks/fuzz.py runs by the hundred, counts in benchmarks/README.md), the failures
issue 16 reported, and a derandomized hypothesis property over combinations of corruptions, file
formats and file mutations.
"""

import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from fuzz_cases import BASES, CORRUPTIONS, FORMATS, MUTATIONS, MESH_OPTIONS, case_from_seed, run_case

FIXED = settings(derandomize=True, database=None, deadline=None, print_blob=False, phases=[Phase.generate],
                 suppress_health_check=list(HealthCheck))
"""The same examples every run; no shrinking (a failure prints its whole case, which reproduces it)."""


def check(case, data_dir, folder):
    outcome = run_case(case, data_dir, folder)
    assert not outcome["violations"], (case, outcome)
    return outcome


@pytest.mark.parametrize("seed", range(36))
def test_corrupted_real_surface_ends_cleanly_at_the_check(seed, data_dir, tmp_path):
    check(case_from_seed(seed, "check"), data_dir, tmp_path)


@pytest.mark.parametrize("seed", range(18))
def test_broken_or_mislabelled_file_ends_cleanly(seed, data_dir, tmp_path):
    check(case_from_seed(seed, "file"), data_dir, tmp_path)


@pytest.mark.parametrize("seed", range(10))
def test_corrupted_surface_meshes_or_ends_cleanly(seed, data_dir, tmp_path):
    check(case_from_seed(seed, "mesh"), data_dir, tmp_path)


REPORTED = {  # issue 16: each ended in an internal error (exit 1) or a silently halved mesh (exit 0)
    "tall fin": ("info", "ica_tube", [("fin", 1.0)], 0),
    "all degenerate": ("info", "abdominal_aorta", [("collinear", 0.0)], 2),
    "far from the origin": ("mesh", "ica_tube", [("far", 1.0)], 0),
    "double export": ("info", "abdominal_aorta", [("overlap_copy", 0.0)], 2),
    "two crossing copies": ("info", "ica_tube", [("overlap_copy", 1.0)], 2),
}


FOUND = {  # by the long run (benchmarks/fuzz.py): (seed, kind) -> exit code
    "PLY with flipped bytes: a triangle refers to a point the file lacks": ("info", "abdominal_aorta",
                                                                             [("hole", 0.2276)], 2, "ply", "flip_bytes", 1027),
    "OBJ missing triangles at an end: a rim crossing itself, gmsh looped forever": (
        "mesh", "abdominal_aorta", [("missing", 0.9008387947660869)], 2, "obj_quads", "none", 1016),
}


@pytest.mark.parametrize("name", list(REPORTED) + list(FOUND))
def test_reported_failures_end_as_they_should(name, data_dir, tmp_path):
    command, base, corruptions, code, fmt, mutation, seed = (*REPORTED[name], "stl_binary", "none", 16) \
        if name in REPORTED else FOUND[name]
    case = {"command": command, "base": base, "corruptions": corruptions, "format": fmt,
            "mutation": mutation, "seed": seed, "options": MESH_OPTIONS}
    assert check(case, data_dir, tmp_path)["exit"] == code


corruption = st.tuples(st.sampled_from(CORRUPTIONS), st.floats(0.0, 1.0))


@settings(FIXED, max_examples=14)
@given(case=st.fixed_dictionaries({
    "command": st.just("info"), "base": st.sampled_from(sorted(BASES)), "corruptions": st.lists(corruption, max_size=2),
    "format": st.sampled_from(FORMATS), "mutation": st.sampled_from(MUTATIONS), "seed": st.integers(0, 2 ** 32 - 1)}))
def test_any_combination_ends_cleanly(case, data_dir, tmp_path_factory):
    check(case, data_dir, tmp_path_factory.mktemp("case"))


@pytest.mark.parametrize("corruptions", [[("hole", 0.3), ("fin", 0.5)], [("far", 0.5)], [("debris", 0.4)]])
def test_full_quadratic_mesh_of_a_repaired_surface_is_valid(corruptions, data_dir, tmp_path):
    case = {"command": "mesh", "base": "abdominal_aorta", "corruptions": corruptions, "format": "stl_binary",
            "mutation": "none", "seed": 16, "options": ["--rel", "0.6"], "outputs": [".msh", ".xdmf"]}
    outcome = run_case(case, data_dir, tmp_path)
    assert outcome["exit"] == 0 and not outcome["violations"], outcome


def test_obj_quads_read_as_the_same_surface(data_dir, tmp_path):
    from fuzz_cases import _write_obj_quads, base_surface
    from vascfem.geometry.topology import triangle_areas
    from vascfem.surface.io import read_surface

    s = base_surface(str(data_dir), "abdominal_aorta")
    _write_obj_quads(tmp_path / "quads.obj", s)
    assert sum(line.count(" ") == 4 for line in open(tmp_path / "quads.obj") if line.startswith("f ")) > s.n_triangles // 3
    r = read_surface(tmp_path / "quads.obj")
    assert r.n_triangles == s.n_triangles
    assert triangle_areas(r.points, r.triangles).sum() == pytest.approx(triangle_areas(s.points, s.triangles).sum(), rel=1e-3)
