"""examples/dolfinx_adapt.py on DOLFINx (`dolfinx_env`: skipped where no DOLFINx ≥ 0.10 is found): one
adaptation cycle of Stokes flow on the carotid at R_el 0.6 (the solve, the velocity written by
`XDMFFile.write_function`, `vascfem adapt` on it, the solve on the adapted mesh), and the block-
preconditioned iterative solver (GAMG on the velocity, the pressure mass matrix, MINRES) against MUMPS
on the first mesh; Navier–Stokes at Re 50 on the R_el 0.85 mesh, by continuation in the density and by
pseudo-transient continuation; flow extensions given to mesh and adapt (Stokes, one cycle, R_el 0.85);
Navier–Stokes at Re 300 with the default grad-div term on the extended R_el 0.85 carotid (34 Newton
iterations, 115 CPU s by itself); Navier–Stokes at Re 50 with grad-div on the iterative solver
(examples/ns_blocks.py) and on MUMPS out of core with block low-rank factors, both against MUMPS's full LU
(about 160 and 40 CPU s). About 530 s on 2 idle cores."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from dolfinx_env import SKIP_REASON, dolfinx_python, dolfinx_version

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "dolfinx_adapt.py"


def _vascfem() -> str:
    """The vascfem command of this venv, for the DOLFINx interpreter to call."""
    here = Path(sys.executable).with_name("vascfem")
    return str(here) if here.is_file() else (shutil.which("vascfem") or f"{sys.executable} -m vascfem")


def _run(*args, cwd, timeout=600, env=None) -> list[dict]:
    python = dolfinx_python()
    if python is None:
        pytest.skip(SKIP_REASON)
    if dolfinx_version() < (0, 10):
        pytest.skip("examples/dolfinx_adapt.py needs DOLFINx >= 0.10 (blocked LinearProblem, NonlinearProblem on SNES)")
    out = subprocess.run([python, str(EXAMPLE), *map(str, args), "--vascfem", _vascfem(), "--json"],
                         capture_output=True, text=True, timeout=timeout, cwd=cwd,
                         env={**os.environ, **(env or {})})
    assert out.returncode == 0, out.stderr[-3000:]
    return [json.loads(line) for line in out.stdout.splitlines() if line.startswith("{")]


@pytest.fixture(scope="module")
def one_cycle(data_dir, tmp_path_factory):
    work = tmp_path_factory.mktemp("adapt")
    lines = _run(data_dir / "carotid_bifurcation.stl", "--scale", 1000, "--rel", 0.6, "--cycles", 1,
                 "--solver", "direct", "--wall-data", "--workdir", work, cwd=work)
    return work, lines


@pytest.mark.slow
def test_one_cycle_adapts_and_solves_with_the_pressure_drop_and_wss_kept(one_cycle):
    work, lines = one_cycle
    assert [line["cycle"] for line in lines] == [0, 1]
    first, adapted = lines
    assert (work / "cycle0_velocity.xdmf").is_file() and (work / "cycle1.xdmf").is_file()
    assert adapted["adapt"]["cells_asked"] == sum(first["hybrid_cells"].values())
    assert abs(adapted["adapt"]["cells_obtained"] / adapted["adapt"]["cells_asked"] - 1) < 0.2
    assert adapted["hybrid_cells"]["wedge18"] > 0  # the layer kept
    assert adapted["reynolds"] == pytest.approx(300)
    for line in lines:
        assert abs(line["mass_balance"]) < 1e-8 and line["wss_mean"] > 0 and line["wss_l2"] > 0
    # Stokes: Δp ≈ 255 Pa at Q = 3.9 mL/s (394.8 Pa at 6 mL/s, README); the adapted mesh changes it little
    assert 200 < first["pressure_drop"] < 300
    assert adapted["pressure_drop"] == pytest.approx(first["pressure_drop"], rel=0.05)
    assert adapted["wss_mean"] == pytest.approx(first["wss_mean"], rel=0.1)


@pytest.mark.slow
def test_wall_data_holds_the_wall_shear_stress_at_the_wall_vertices(one_cycle):
    import numpy as np

    work, lines = one_cycle
    data = np.load(work / "cycle1_wall.npz")
    assert data["tau"].shape == data["points"].shape and data["triangles"].max() < len(data["points"])
    assert data["weight"].sum() == pytest.approx(lines[1]["wall_area"], rel=1e-6)
    mean = (data["weight"] * np.linalg.norm(data["tau"], axis=1)).sum() / data["weight"].sum()
    assert mean == pytest.approx(lines[1]["wss_mean"], rel=0.05)


@pytest.mark.slow
def test_iterative_block_solver_matches_mumps(one_cycle, data_dir):
    work, lines = one_cycle
    it = _run(data_dir / "carotid_bifurcation.stl", "--scale", 1000, "--first-mesh", work / "cycle0.xdmf",
              "--cycles", 0, "--solver", "iterative", "--workdir", work / "it", cwd=work)[0]
    assert it["solver"] == "iterative" and it["iterations"][0][1] < 1000
    assert it["pressure_drop"] == pytest.approx(lines[0]["pressure_drop"], rel=1e-6)
    assert it["wss_mean"] == pytest.approx(lines[0]["wss_mean"], rel=1e-6)


@pytest.fixture(scope="module")
def re50(data_dir, tmp_path_factory):
    """Navier–Stokes at Re 50 on the R_el 0.85 carotid by MUMPS (cycle 0 only): the work folder and its line."""
    work = tmp_path_factory.mktemp("re50")
    return work, _run(data_dir / "carotid_bifurcation.stl", "--scale", 1000, "--rel", 0.85, "--cycles", 0,
                      "--model", "navier-stokes", "--reynolds", 50, "--solver", "direct", "--workdir", work,
                      cwd=work)[0]


@pytest.mark.slow
def test_navier_stokes_newton_converges_on_a_coarse_mesh(re50):
    """Navier–Stokes at Re 50 on the R_el 0.85 carotid (cycle 0 only): the continuation reaches ρ in converged
    Newton solves, and inertia raises Δp above Stokes' (42.3 Pa at this flow: 254.0 Pa at Re 300, linear in Q)."""
    line = re50[1]
    newton = [it for it in line["iterations"] if it[0] == "newton"]
    assert newton[-1][1] == 1.0 and newton[-1][-1] > 0 and line["reynolds"] == pytest.approx(50)
    assert abs(line["mass_balance"]) < 1e-8
    assert 254.0 * 50 / 300 < line["pressure_drop"] < 1.5 * 254.0 * 50 / 300


@pytest.mark.slow
def test_low_memory_mumps_gives_the_full_lu_answer(re50, data_dir, tmp_path):
    """`--mumps-blr 1e-4` (block low-rank factors preconditioning GMRES) out of core (which `--solver auto` takes
    for Navier–Stokes from --direct-below dofs) on the same mesh and flow as MUMPS's full LU in core: the same
    pressure drop and mean WSS (the Newton tolerance), the factors written where MUMPS_OOC_TMPDIR points while
    they live, and the solver named in the JSON line."""
    work, direct = re50
    ooc = tmp_path / "ooc"
    ooc.mkdir()
    watch = subprocess.Popen([sys.executable, "-c", WATCH_OOC, str(ooc)], stdout=subprocess.PIPE, text=True)
    try:
        low = _run(data_dir / "carotid_bifurcation.stl", "--scale", 1000, "--first-mesh", work / "cycle0.xdmf",
                   "--cycles", 0, "--model", "navier-stokes", "--reynolds", 50, "--solver", "auto",
                   "--direct-below", 1000, "--mumps-blr", 1e-4, "--workdir", tmp_path / "low", cwd=tmp_path,
                   env={"MUMPS_OOC_TMPDIR": str(ooc)})[0]
    finally:
        watch.terminate()
    seen = int(watch.communicate()[0] or 0)
    assert low["solver"] == "direct (MUMPS BLR 0.0001, out of core)"
    assert seen > 0, "no MUMPS out-of-core file appeared in MUMPS_OOC_TMPDIR"
    newton = [step for step in low["iterations"] if step[0] == "newton"]
    assert newton[-1][1] == 1.0 and newton[-1][-1] > 0
    assert low["pressure_drop"] == pytest.approx(direct["pressure_drop"], rel=1e-6)
    assert low["wss_mean"] == pytest.approx(direct["wss_mean"], rel=1e-6)


WATCH_OOC = """
import os, sys, time, signal
seen = set()
signal.signal(signal.SIGTERM, lambda *a: (print(len(seen)), sys.exit(0)))
while True:
    seen.update(os.listdir(sys.argv[1]))
    time.sleep(0.05)
"""
"""Counts the files that ever appear in a folder until SIGTERM (MUMPS deletes its out-of-core files at the end)."""


@pytest.mark.slow
def test_navier_stokes_pseudo_transient_continuation_reaches_the_steady_solution(data_dir, tmp_path):
    """The pseudo-transient continuation at Re 50 on the R_el 0.85 carotid (first step 0.05 s, about 1.4 R/U): the
    pseudo-time steps grow (100× at least) until the steady Newton solve converges from where they end, in at most
    2 iterations, to the density continuation's range of Δp."""
    line = _run(data_dir / "carotid_bifurcation.stl", "--scale", 1000, "--rel", 0.85, "--cycles", 0,
                "--model", "navier-stokes", "--continuation", "pseudo-transient", "--pseudo-dt", 0.05, "--reynolds", 50,
                "--solver", "direct", "--workdir", tmp_path, cwd=tmp_path)[0]
    steps = [it for it in line["iterations"] if it[0] == "pseudo"]
    assert steps[-1][1] == "steady" and steps[-1][4] > 0 and steps[-1][2] <= 2
    assert steps[-2][1] > 100 * steps[0][1]
    assert abs(line["mass_balance"]) < 1e-8
    assert 254.0 * 50 / 300 < line["pressure_drop"] < 1.5 * 254.0 * 50 / 300


@pytest.mark.slow
def test_flow_extensions_reach_the_solve_and_the_adapted_mesh(data_dir, tmp_path):
    """`--mesh-option` flow extensions (5 inlet radii, 10 outlet radii: the documented Navier–Stokes setup) go to
    `vascfem mesh` and `vascfem adapt` alike: Stokes on the extended R_el 0.85 carotid and on its adapted mesh
    both see the extended wall (1 569 mm² against 1 160 without) and its longer tubes' loss (Δp above 254 Pa, the
    unextended value, by the Poiseuille loss of about 100 Pa), the outflow balancing the inflow set on the
    extension's inlet."""
    lines = _run(data_dir / "carotid_bifurcation.stl", "--scale", 1000, "--rel", 0.85, "--cycles", 1,
                 "--mesh-option", "--flow-extension-inlet 5 --flow-extension-outlet 10", "--solver", "direct",
                 "--workdir", tmp_path, cwd=tmp_path)
    first, adapted = lines
    meta = json.loads((tmp_path / "cycle1.boundaries.json").read_text())
    assert [b["role"] for b in meta["boundaries"]].count("outlet") == 2
    for line in lines:
        assert line["wall_area"] > 1400 and abs(line["mass_balance"]) < 1e-8
        assert 254.0 * 1.2 < line["pressure_drop"] < 254.0 * 2
    assert adapted["wall_area"] == pytest.approx(first["wall_area"], rel=0.02)
    assert adapted["pressure_drop"] == pytest.approx(first["pressure_drop"], rel=0.05)


@pytest.mark.slow
def test_navier_stokes_reaches_re_300_with_grad_div_on_the_extended_carotid(data_dir, tmp_path):
    """The default grad-div stabilisation (γ = ρ U D) takes the density continuation to Re 300 on the extended
    R_el 0.85 carotid, where plain Galerkin stalls at Re 272–282: the last Newton solve is at the full ρ and
    converged, the mass balances, and inertia roughly doubles the Stokes pressure drop of this mesh (352.8 Pa;
    737.6 Pa measured at Re 300)."""
    line = _run(data_dir / "carotid_bifurcation.stl", "--scale", 1000, "--rel", 0.85, "--cycles", 0,
                "--mesh-option", "--flow-extension-inlet 5 --flow-extension-outlet 10", "--model", "navier-stokes",
                "--reynolds", 300, "--solver", "direct", "--workdir", tmp_path, cwd=tmp_path, timeout=1800)[0]
    newton = [it for it in line["iterations"] if it[0] == "newton"]
    assert newton[-1][1] == 1.0 and newton[-1][-1] > 0 and line["reynolds"] == pytest.approx(300)
    assert abs(line["mass_balance"]) < 1e-8
    assert 1.9 * 352.8 < line["pressure_drop"] < 2.3 * 352.8
    assert 0.35 < line["split"]["outlet_1"] < 0.45


@pytest.mark.slow
def test_iterative_navier_stokes_with_grad_div_matches_mumps(re50, data_dir, tmp_path):
    """Navier–Stokes with the default grad-div term on the iterative solver (examples/ns_blocks.py: FGMRES, the
    block upper triangle with GAMG on the velocity and −(μ + γ) M_p⁻¹ for the Schur complement) at Re 50 on the
    R_el 0.85 carotid: the same Newton path as MUMPS's and its pressure drop and mean WSS (measured within 1e-14;
    about 160 CPU s; at Re 300 on the extended carotid 1 400 CPU s, benchmarks/README.md)."""
    work, direct = re50
    it = _run(data_dir / "carotid_bifurcation.stl", "--scale", 1000, "--first-mesh", work / "cycle0.xdmf",
              "--cycles", 0, "--model", "navier-stokes", "--reynolds", 50, "--solver", "iterative",
              "--workdir", tmp_path / "it", cwd=tmp_path, timeout=1200)[0]
    newton = [step[:3] for step in it["iterations"] if step[0] == "newton"]
    assert it["solver"] == "iterative" and newton[-1][1] == 1.0
    assert newton == [step[:3] for step in direct["iterations"] if step[0] == "newton"]
    assert it["pressure_drop"] == pytest.approx(direct["pressure_drop"], rel=1e-6)
    assert it["wss_mean"] == pytest.approx(direct["wss_mean"], rel=1e-6)
