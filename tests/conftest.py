"""Shared fixtures: the real vessel data in ../shared/data (read in place, never copied)."""

import json
import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("VASCFEM_DATA", ROOT.parent / "shared" / "data"))


def _manifest():
    path = DATA / "manifest.json"
    return json.loads(path.read_text()) if path.is_file() else {"models": []}


MANIFEST = _manifest()
MODEL_IDS = [m["id"] for m in MANIFEST["models"]]


@pytest.fixture(scope="session")
def data_dir() -> Path:
    if not DATA.is_dir():
        pytest.skip(f"shared vessel data not found at {DATA} (set VASCFEM_DATA)")
    return DATA


@pytest.fixture(scope="session")
def manifest(data_dir):
    return {m["id"]: m for m in MANIFEST["models"]}
