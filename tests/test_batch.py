"""`vascfem batch`: case file parsing, failure isolation, statuses, summary, rerun skipping."""

import csv
import json

import pytest

from vascfem.batch import read_cases, run_batch
from vascfem.cli import main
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


def test_failed_cases_are_reported_and_rerun_skips_done_ones(tmp_path):
    (tmp_path / "corrupt.stl").write_bytes(b"solid nonsense\n this is not a mesh \x00\x01")
    (tmp_path / "missing_ok.msh").write_text("placeholder")
    path = write_cases(tmp_path, '[[case]]\nname = "corrupt"\nsurface = "corrupt.stl"\n'
                                 '[[case]]\nname = "done"\nsurface = "whatever.stl"\n')
    out = tmp_path / "out"
    (out / "status").mkdir(parents=True)
    done_output = out / "done.msh"
    done_output.write_text("mesh")
    (out / "status" / "done.json").write_text(json.dumps({"name": "done", "status": "ok", "output": str(done_output)}))

    statuses = {s["name"]: s for s in run_batch(path, out, workers=1)}
    assert statuses["done"]["skipped"] and statuses["done"]["status"] == "ok"
    bad = statuses["corrupt"]
    assert bad["status"] == "failed" and bad["exit_code"] == 2 and bad["attempts"] == 1
    assert "corrupt.stl" in bad["message"]
    assert not (out / "corrupt.msh").exists()
    rows = list(csv.DictReader(open(out / "summary.csv")))
    assert [r["name"] for r in rows] == ["corrupt", "done"]
    assert main(["batch", str(path), "-o", str(out), "--workers", "1"]) == 3
