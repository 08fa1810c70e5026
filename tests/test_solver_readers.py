"""The files for solvers other than DOLFINx, read by those solvers' own readers where they are installed
(.ci/run installs Debian's freefem++, libfreefem++ and openfoam, best effort; skipped elsewhere):
FreeFEM's gmshload3 takes linear all-tet MSH 2.2 (it crashes on MSH 4.1, refuses quadratic cells and
prisms); OpenFOAM's gmshToFoam takes linear tet + prism MSH, ASCII (2.2 or 4.1; it refuses binary and
quadratic cells), and checkMesh passes it."""

import os
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

import exporters
from vascfem.highorder.prism_split import split_prisms
from vascfem.volume.blocks import corner_mesh
from verification.tube_mesh import quadratic_tube

FREEFEM_PLUGINS = Path("/usr/lib/freefem++")
"""Debian's libfreefem++ puts gmsh.so here, where its FreeFem++ 4.9 does not look (FF_LOADPATH)."""
OPENFOAM_DIR = Path("/usr/share/openfoam")
"""Debian's openfoam: the etc/ its tools need, found through WM_PROJECT_DIR."""


@pytest.fixture(scope="module")
def tube():
    """The linear tube, tet4 core + 2 wedge6 layers (R = 1, L = 2), as vascfem mesh --order 1 gives."""
    return corner_mesh(quadratic_tube(1.0, 2.0, 0.35, n_layers=2))


def _tet_volume(mesh) -> float:
    p, t = mesh.points, mesh.block("tetra").data
    a, b, c = (p[t[:, k]] - p[t[:, 0]] for k in (1, 2, 3))
    return float(np.einsum("ij,ij->i", np.cross(a, b), c).sum() / 6)


def _facets_per_id(mesh) -> dict[int, int]:
    ids = np.concatenate([b.tags for b in mesh.facets])
    return {int(i): int(n) for i, n in zip(*np.unique(ids, return_counts=True))}


@pytest.mark.skipif(shutil.which("FreeFem++") is None, reason="FreeFem++ not installed (apt-get install freefem++ libfreefem++)")
def test_freefem_reads_the_linear_all_tet_msh22(tmp_path, tube):
    tets = split_prisms(tube)  # = vascfem mesh --order 1 --tetrahedralize-bl
    exporters.write(tmp_path / "m.msh", tets, version="2.2")
    areas = " ".join(f'<< " " << int2d(Th, {i})(1.)' for i in sorted(_facets_per_id(tets)))
    (tmp_path / "read.edp").write_text(
        'load "gmsh"\nmesh3 Th = gmshload3("m.msh");\ncout.precision(17);\n'
        f'cout << "RESULT " << Th.nv << " " << Th.nt << " " << Th.nbe << " " << int3d(Th)(1.) {areas} << endl;\n')
    env = {**os.environ, "FF_LOADPATH": str(FREEFEM_PLUGINS)} if FREEFEM_PLUGINS.is_dir() else None
    out = subprocess.run(["FreeFem++", "-nw", "-v", "0", "read.edp"], capture_output=True, text=True, timeout=300,
                         cwd=tmp_path, env=env)
    assert out.returncode == 0, (out.stdout + out.stderr)[-2000:]
    nv, nt, nbe, volume, *areas = next(line for line in out.stdout.splitlines() if line.startswith("RESULT")).split()[1:]
    assert (int(nv), int(nt), int(nbe)) == (len(tets.points), len(tets.block("tetra").data),
                                            sum(len(b.data) for b in tets.facets))
    assert float(volume) == pytest.approx(_tet_volume(tets), rel=1e-12)
    assert float(areas[0]) == pytest.approx(2 * np.pi * 2.0, rel=0.01)  # the wall, label 1 (polygonal)


@pytest.mark.skipif(shutil.which("gmshToFoam") is None or shutil.which("checkMesh") is None,
                    reason="OpenFOAM not installed (apt-get install openfoam)")
@pytest.mark.parametrize("version", ["2.2", "4.1"])
def test_openfoam_gmshtofoam_reads_the_linear_ascii_msh_and_checkmesh_passes(tmp_path, tube, version):
    exporters.write(tmp_path / "m.msh", tube, version=version, binary=False)
    case = tmp_path / "case"
    (case / "system").mkdir(parents=True)
    header = "FoamFile { version 2.0; format ascii; class dictionary; object %s; }\n"
    (case / "system" / "controlDict").write_text(header % "controlDict" + "application none; startTime 0; "
                                                 "endTime 1; deltaT 1; writeControl timeStep; writeInterval 1; "
                                                 "writePrecision 12;\n")  # checkMesh prints to it
    (case / "system" / "fvSchemes").write_text(header % "fvSchemes" + "ddtSchemes {} gradSchemes {} divSchemes {} "
                                               "laplacianSchemes {} interpolationSchemes {} snGradSchemes {}\n")
    (case / "system" / "fvSolution").write_text(header % "fvSolution")
    env = {**os.environ, "WM_PROJECT_DIR": str(OPENFOAM_DIR)} if OPENFOAM_DIR.is_dir() else None
    for command in (["gmshToFoam", "-case", str(case), str(tmp_path / "m.msh")], ["checkMesh", "-case", str(case)]):
        out = subprocess.run(command, capture_output=True, text=True, timeout=300, env=env)
        assert out.returncode == 0, (out.stdout + out.stderr)[-3000:]
    report = out.stdout
    assert "Mesh OK." in report
    counts = {k: int(v) for k, v in re.findall(r"^\s+(cells|prisms|tetrahedra):\s+(\d+)", report, re.M)}
    n_tets, n_prisms = len(tube.block("tetra").data), len(tube.block("wedge").data)
    assert counts == {"cells": n_tets + n_prisms, "prisms": n_prisms, "tetrahedra": n_tets}
    volume = float(re.search(r"Total volume = ([0-9.eE+-]+?)\.?\s", report).group(1))
    assert volume == pytest.approx(_tet_volume(split_prisms(tube)), rel=1e-10)  # 12 digits printed
    boundary = (case / "constant" / "polyMesh" / "boundary").read_text()
    patches = {name: int(n) for name, n in re.findall(r"(\w+)\s*\{[^}]*?nFaces\s+(\d+);", boundary)}
    assert patches == {tube.facet_names[i]: n for i, n in _facets_per_id(tube).items()}
