"""Atomic output (vascfem.base.atomic): a failed write leaves the previous files, companions included."""

import os
from pathlib import Path

import pytest

from vascfem.base.atomic import atomic_output


def _write(path: Path, text: str) -> None:
    with atomic_output(path, extra_suffixes=(".h5",)) as tmp:
        tmp.write_text(text)
        tmp.with_suffix(".h5").write_text(text + " heavy")


def test_a_write_renames_the_main_file_and_its_companion(tmp_path):
    _write(tmp_path / "m.xdmf", "new")
    assert (tmp_path / "m.xdmf").read_text() == "new" and (tmp_path / "m.h5").read_text() == "new heavy"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.h5", "m.xdmf"]


@pytest.mark.parametrize("before", [True, False], ids=["over an old pair", "into an empty folder"])
def test_when_the_main_rename_fails_the_companion_is_undone(tmp_path, monkeypatch, before):
    target = tmp_path / "m.xdmf"
    if before:
        _write(target, "old")
    real = os.replace

    def failing(src, dst):
        if Path(dst) == target:
            raise OSError("disk full")
        real(src, dst)

    monkeypatch.setattr(os, "replace", failing)
    with pytest.raises(OSError, match="disk full"):
        _write(target, "new")
    monkeypatch.setattr(os, "replace", real)
    if before:
        assert target.read_text() == "old" and (tmp_path / "m.h5").read_text() == "old heavy"
        assert sorted(p.name for p in tmp_path.iterdir()) == ["m.h5", "m.xdmf"]
    else:
        assert list(tmp_path.iterdir()) == []
