"""End to end: `vascfem mesh` with its defaults on every shared vessel, checked by Gmsh and meshio."""

import json

import gmsh
import numpy as np
import pytest

from conftest import MODEL_IDS
from xdmf_grids import meshio_grids
from vascfem.app.cli import main


def open_surface(model: dict) -> dict:
    """Return the manifest entry of the model's open surface (the one with vessel ends)."""
    return next(s for s in model["surfaces"] if s["stats"]["boundary_loops"] > 0 and "raw" not in s["file"])


def gmsh_qualities(path, *measures: str) -> tuple[dict[str, dict[str, np.ndarray]], set[str]]:
    """Return ({element name: {measure: Gmsh's getElementQualities per element}}, physical group names) of a .msh."""
    gmsh.initialize(["-noenv"])
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.open(str(path))
        out = {}
        for etype, tags in zip(*gmsh.model.mesh.getElements(3)[:2]):
            out[gmsh.model.mesh.getElementProperties(etype)[0]] = {
                m: np.asarray(gmsh.model.mesh.getElementQualities(tags, m)) for m in measures}
        names = {gmsh.model.getPhysicalName(d, t) for d, t in gmsh.model.getPhysicalGroups()}
        return out, names
    finally:
        gmsh.finalize()


def gmsh_check(path):
    """Return ({element name: (count, min of Gmsh's minDetJac)}, physical group names) of a .msh."""
    qualities, names = gmsh_qualities(path, "minDetJac")
    return {e: (len(q["minDetJac"]), float(q["minDetJac"].min())) for e, q in qualities.items()}, names


def tet_volumes(points, tets):
    p = points[tets[:, :4]]
    return np.einsum("ij,ij->i", p[:, 1] - p[:, 0], np.cross(p[:, 2] - p[:, 0], p[:, 3] - p[:, 0])) / 6


@pytest.mark.slow
@pytest.mark.parametrize("model_id", MODEL_IDS)
def test_mesh_with_defaults_gives_valid_msh_and_xdmf(model_id, manifest, data_dir, tmp_path, capsys):
    model = manifest[model_id]
    surface = open_surface(model)
    msh, xdmf = tmp_path / "mesh.msh", tmp_path / "mesh.xdmf"
    code = main(["mesh", str(data_dir / surface["file"]), "--scale", str(model["scale_to_mm"]),
                 "-o", str(msh), "-o", str(xdmf), "--json"])
    summary = json.loads(capsys.readouterr().out)
    assert code == 0
    assert summary["verification"]["passed"]

    stats, names = gmsh_check(msh)
    assert set(stats) == {"Tetrahedron 10", "Prism 18"}
    assert all(min_det > 0 for _, min_det in stats.values()), stats
    n_outlets = surface["stats"]["boundary_loops"] - 1
    assert names == {"wall", "inlet", "core", "boundary_layer"} | {f"outlet_{k}" for k in range(1, n_outlets + 1)}

    grids = meshio_grids(xdmf, tmp_path)
    mesh, facets = grids["mesh"], grids["facet_tags"]
    tets = mesh.cells_dict["tetra10"]
    assert len(tets) == stats["Tetrahedron 10"][0] + 3 * stats["Prism 18"][0]
    assert (tet_volumes(mesh.points, tets) > 0).all()
    facet_ids = np.unique(np.concatenate([np.ravel(v) for v in facets.cell_data.values()]))
    assert facet_ids.tolist() == list(range(1, n_outlets + 3))


def test_order_one_mesh_is_verified_and_report_written(data_dir, tmp_path, capsys):
    out, report = tmp_path / "aorta.vtu", tmp_path / "aorta.json"
    code = main(["mesh", str(data_dir / "abdominal_aorta.stl"), "--order", "1", "--rel", "0.5",
                 "--boundary-layer", "2", "-o", str(out), "--report", str(report), "--json"])
    summary = json.loads(capsys.readouterr().out)
    assert code == 0 and out.is_file()
    assert set(summary["cells"]) == {"tetra", "wedge"}
    written = json.loads(report.read_text())
    assert written["passed"] and summary["verification"]["by"].startswith("verification.report")
    assert written["boundary_layer"]["coverage"] == 1.0


def test_order_one_without_report_runs_the_jacobian_gate(data_dir, tmp_path, capsys):
    out = tmp_path / "aorta.msh"
    code = main(["mesh", str(data_dir / "abdominal_aorta.stl"), "--order", "1", "--rel", "0.6",
                 "--boundary-layer", "1", "-o", str(out), "--json"])
    summary = json.loads(capsys.readouterr().out)
    assert code == 0 and summary["verification"]["by"] == "verification.jacobian suite"
    stats, _ = gmsh_check(out)
    assert all(min_det > 0 for _, min_det in stats.values())


def test_mesh_failing_verification_exits_4_and_writes_nothing(data_dir, tmp_path, monkeypatch, capsys):
    import verification.report as report_module

    real = report_module.build_report

    def failing(*args, **kwargs):
        report = real(*args, **kwargs)
        gate = {"name": "jacobian", "passed": False, "rule": "det J > 0", "value": -1.0, "failures": 1,
                "items": [{"items": "tetra", "index": 7, "location": [1.0, 2.0, 3.0]}]}
        return {**report, "passed": False, "failed": ["jacobian"], "gates": [gate]}

    monkeypatch.setattr(report_module, "build_report", failing)
    out, report = tmp_path / "m.msh", tmp_path / "r.json"
    args = ["mesh", str(data_dir / "abdominal_aorta.stl"), "--order", "1", "--rel", "0.6",
            "--boundary-layer", "1", "-o", str(out), "--report", str(report)]
    assert main(args) == 4
    err = capsys.readouterr().err
    assert "jacobian" in err and "tetra 7" in err and "--allow-invalid" in err
    assert not out.exists() and report.is_file()
    assert main(args + ["--allow-invalid"]) == 0 and out.is_file()


def _record_core_children(monkeypatch):
    """Wrap core.start_child: return the list of (stage running when called, child) it fills."""
    from vascfem.volume import core

    started, start = [], core.start_child
    stage = {"now": "load"}

    def recorded(*args, **kwargs):
        child = start(*args, **kwargs)
        started.append((stage["now"], child))
        return child

    monkeypatch.setattr(core, "start_child", recorded)
    return started, (lambda name: stage.update(now=name))


def test_core_mesher_child_starts_before_the_centerlines_and_serves_the_volume_stage(data_dir, monkeypatch):
    """HXT's child is started once, before the centerlines stage (its imports run beside the centerlines,
    sizing and remesh), the volume stage uses it rather than starting its own, and it has ended after the run."""
    from vascfem.pipeline import run_pipeline

    started, progress = _record_core_children(monkeypatch)
    model = run_pipeline(data_dir / "ica_tube.stl", until="volume", progress=progress, core_mesher="hxt")
    assert [name for name, _ in started] == ["cap"]  # started after the cap stage's notice, before the centerlines'
    assert model.core_child is None and started[0][1].process.poll() is not None
    assert model.volume.cells and model.log[-1].name == "volume"


def test_core_mesher_child_is_closed_when_the_run_stops_before_the_volume_stage(data_dir, monkeypatch):
    """A run that fails after the child was started (here the remesher raising) leaves no child running."""
    from vascfem.errors import MeshingError
    from vascfem.pipeline import run_pipeline
    from vascfem.remesh import driver

    started, progress = _record_core_children(monkeypatch)

    def fail(*args, **kwargs):
        raise MeshingError("remesher stopped by the test")

    monkeypatch.setattr(driver, "remesh", fail)
    with pytest.raises(MeshingError, match="stopped by the test"):
        run_pipeline(data_dir / "ica_tube.stl", progress=progress, core_mesher="hxt")
    assert len(started) == 1 and started[0][1].process.poll() is not None
    assert not started[0][1].folder.exists()
