"""`vascfem batch`: case file parsing, failure isolation, statuses, summary, rerun skipping."""

import csv

import pytest

from vascfem.app.batch import read_cases, run_batch
from vascfem.app.cli import main
from vascfem.errors import BadInputError


def write_cases(tmp_path, body):
    path = tmp_path / "cases.toml"
    path.write_text(body)
    return path


def test_cases_merge_defaults_and_resolve_paths(tmp_path):
    path = write_cases(tmp_path, '[defaults]\nrel = 0.4\n[[case]]\nname = "a"\nsurface = "a.stl"\nscale = 1000\n')
    (case,) = read_cases(path)
    assert case["options"] == {"rel": 0.4, "scale": 1000}
    assert case["surface"] == str(tmp_path / "a.stl") and case["suffix"] == "msh"


@pytest.mark.parametrize("body, words", [
    ('[[case]]\nname = "a"\n', "needs both"),
    ('[[case]]\nname = "a"\nsurface = "a.stl"\n[[case]]\nname = "a"\nsurface = "b.stl"\n', "used twice"),
    ('[[case]]\nname = "a"\nsurface = "a.stl"\nrell = 3\n', "unknown option"),
    ('[defaults]\nrel = 0.3\n', "no [[case]]"),
])
def test_bad_case_files_are_refused(tmp_path, body, words):
    with pytest.raises(BadInputError, match=words.replace("[", r"\[")):
        read_cases(write_cases(tmp_path, body))


def test_one_corrupt_case_fails_alone_and_rerun_skips_the_done_one(tmp_path, data_dir):
    (tmp_path / "corrupt.stl").write_bytes(b"solid nonsense\n this is not a mesh \x00\x01")
    path = write_cases(tmp_path, '[defaults]\nrel = 0.6\nboundary_layer = 1\n'
                                 '[[case]]\nname = "corrupt"\nsurface = "corrupt.stl"\n'
                                 f'[[case]]\nname = "aorta"\nsurface = "{data_dir / "abdominal_aorta.stl"}"\n'
                                 'output = "h5"\n')
    out = tmp_path / "out"
    statuses = {s["name"]: s for s in run_batch(path, out, workers=2)}
    good, bad = statuses["aorta"], statuses["corrupt"]
    assert good["status"] == "ok" and (out / "aorta.h5").is_file() and good["cells"] > 0
    assert bad["status"] == "failed" and bad["exit_code"] == 2 and bad["attempts"] == 1
    assert "corrupt.stl" in bad["message"] and not (out / "corrupt.msh").exists()
    rows = {r["name"]: r for r in csv.DictReader(open(out / "summary.csv"))}
    assert rows["aorta"]["status"] == "ok" and rows["corrupt"]["status"] == "failed"

    before = (out / "aorta.h5").stat().st_mtime_ns
    again = {s["name"]: s for s in run_batch(path, out, workers=1)}
    assert again["aorta"]["skipped"] and not again["corrupt"]["skipped"]
    assert (out / "aorta.h5").stat().st_mtime_ns == before
    assert main(["batch", str(path), "-o", str(out), "--workers", "1"]) == 3
