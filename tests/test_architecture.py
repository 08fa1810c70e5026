"""The house rules that keep the rooms apart: imports run one way with no cycle, every parameter has
one home, every subcommand runs the same stages, the README's generated sections match the code."""

import ast
import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from vascfem.app import docs
from vascfem.app.cli import build_parser, main
from vascfem.errors import BadInputError
from vascfem.pipeline import GROUPS, PARAMS, STAGES, MeshOptions

ROOT = Path(__file__).resolve().parents[1]

LAYERS = [
    ("vascfem.errors", "vascfem.options", "vascfem.model", "vascfem.elements", "vascfem.base"),
    ("vascfem.geometry",),
    ("vascfem.surface",),
    ("vascfem.centerlines",),
    ("vascfem.sizing",),
    ("vascfem.remesh",),
    ("vascfem.volume",),
    ("vascfem.highorder", "vascfem.boundaries"),
    ("vascfem.pipeline", "vascfem"),
    ("exporters", "verification"),
    ("vascfem.app",),
]
"""The layers, lowest first: a module may import its own layer and the layers below, never above."""


def _layer(module: str) -> int:
    """Return the layer of a project module: the longest prefix listed in LAYERS."""
    best, rank = -1, None
    for k, names in enumerate(LAYERS):
        for name in names:
            if (module == name or module.startswith(name + ".")) and len(name) > best:
                best, rank = len(name), k
    assert rank is not None, f"{module} is in no layer of LAYERS: add it"
    return rank


def _modules() -> dict[str, Path]:
    """Return module name -> file of every module of the three packages."""
    out = {}
    for top in ("vascfem", "exporters", "verification"):
        for path in (ROOT / top).rglob("*.py"):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


def _imports(modules: dict[str, Path]) -> dict[str, set[str]]:
    """Return module -> the project modules it imports anywhere in its body (lazy imports included)."""
    graph = {}
    for name, path in modules.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        found = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    parent = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join(parent + ([base] if base else []))
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names]
            else:
                continue
            found.update(t for t in targets if t in modules)
        graph[name] = found - {name}
    return graph


def test_imports_run_one_way_and_never_in_a_circle():
    modules = _modules()
    graph = _imports(modules)
    upward = [f"{m} (layer {_layer(m)}) imports {t} (layer {_layer(t)})"
              for m, targets in graph.items() for t in targets if _layer(t) > _layer(m)]
    assert upward == []
    sideways = [f"{m} imports {t}" for m, targets in graph.items() for t in targets
                if {m.split(".")[0], t.split(".")[0]} == {"exporters", "verification"}]
    assert sideways == []
    # no cycle: repeatedly remove modules that import nothing left
    remaining = {m: set(t) for m, t in graph.items()}
    while True:
        leaves = [m for m, t in remaining.items() if not t]
        if not leaves:
            break
        for m in leaves:
            del remaining[m]
        for t in remaining.values():
            t.difference_update(leaves)
    assert sorted(remaining) == [], f"import cycle among {sorted(remaining)}"


def test_no_module_is_over_500_lines_and_the_top_level_shows_the_pipeline():
    """One concept per room (issue 30): every module under vascfem/ is short enough to read whole, and
    the top level holds at most 8 modules (the pipeline, the model and what every stage reads: the
    base services live in vascfem/base/)."""
    long = {str(p.relative_to(ROOT)): n for p in sorted((ROOT / "vascfem").rglob("*.py"))
            if (n := len(p.read_text().splitlines())) > 500}
    assert long == {}
    top = sorted(p.name for p in (ROOT / "vascfem").glob("*.py"))
    assert len(top) <= 8, top
    assert {"pipeline.py", "model.py", "__init__.py"} <= set(top)


def test_the_import_walk_sees_lazy_and_relative_imports(tmp_path, monkeypatch):
    """The walker must catch an upward import hidden inside a function, or the first test proves nothing."""
    modules = {"vascfem.geometry.x": tmp_path / "x.py", "vascfem.app.cli": tmp_path / "cli.py"}
    modules["vascfem.geometry.x"].write_text("def f():\n    from vascfem.app.cli import main\n")
    modules["vascfem.app.cli"].write_text("from ..geometry import x\n")
    graph = _imports(modules)
    assert graph == {"vascfem.geometry.x": {"vascfem.app.cli"}, "vascfem.app.cli": {"vascfem.geometry.x"}}


def test_every_parameter_is_declared_once_and_reaches_options_flags_and_toml(tmp_path):
    names = [p.name for g in GROUPS for p in g]
    assert len(names) == len(set(names)) == len(PARAMS)
    assert list(MeshOptions.__dataclass_fields__) == names
    assert {n: getattr(MeshOptions(), n) for n in names} == {p.name: p.default for p in PARAMS.values()}
    args = vars(build_parser().parse_args(["mesh", "s.stl", "-o", "o.msh"]))
    assert [n for n in names if n not in args] == []
    config = tmp_path / "c.toml"
    config.write_text("".join(f"{n} = {json.dumps(p.default)}\n" for n, p in PARAMS.items() if p.default is not None))
    assert MeshOptions.from_toml(config) == MeshOptions()
    staged = {p.name for s in STAGES for g in s.groups for p in g}
    assert staged == set(names) - {p.name for p in GROUPS[[g.stage for g in GROUPS].index("output")]}


def test_a_library_error_names_the_parameter_and_its_flag():
    from vascfem.remesh.driver import remesh
    from vascfem.volume.build import build_volume

    from volume_fixtures import cylinder

    surface = cylinder(size=0.5)
    with pytest.raises(BadInputError, match=r"--bl-thickness .*got -1.*option bl_thickness"):
        build_volume(surface, bl_thickness=-1)
    with pytest.raises(BadInputError, match=r"--split-ratio must be > 1"):
        remesh(surface, np.full(surface.n_points, 0.5), split_ratio=0.5)
    with pytest.raises(BadInputError, match=r"unknown option\(s\) spilt_ratio"):
        remesh(surface, np.full(surface.n_points, 0.5), spilt_ratio=1.3)


@pytest.mark.parametrize("command", ["info", "centerlines", "remesh", "mesh", "verify"])
def test_scale_zero_is_refused_by_every_subcommand(command, data_dir, tmp_path, capsys):
    outputs = {"centerlines": ["-o", str(tmp_path / "cl.vtp")], "remesh": ["-o", str(tmp_path / "r.vtp")],
               "mesh": ["-o", str(tmp_path / "m.msh")]}
    target = data_dir / "abdominal_aorta.stl"
    if command == "verify":  # verify reads a mesh: give it one
        from verification.tube_mesh import quadratic_tube

        import exporters
        target = tmp_path / "tube.msh"
        exporters.write(target, quadratic_tube(radius=1.0, length=2.0, edge=0.6))
    code = main([command, str(target), "--scale", "0", *outputs.get(command, [])])
    err = capsys.readouterr().err
    assert code == 2 and "--scale must be > 0" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == (["tube.msh"] if command == "verify" else [])


def test_remesh_command_gives_the_surface_of_the_mesh_pipeline(data_dir, tmp_path):
    """`vascfem remesh` and the surface stage of `vascfem mesh` run the same stages, automatic
    subdivision included: a coarsened aorta is subdivided by both and remeshed to the same surface."""
    import pymeshlab

    from vascfem.pipeline import mesh_vessel
    from vascfem.surface.io import read_surface

    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(data_dir / "abdominal_aorta.stl"))
    ms.meshing_decimation_quadric_edge_collapse(targetfacenum=700, preserveboundary=True, boundaryweight=10)
    coarse = tmp_path / "coarse_aorta.stl"
    ms.save_current_mesh(str(coarse))
    out = tmp_path / "remeshed.vtp"
    run = subprocess.run([sys.executable, "-m", "vascfem.app.cli", "remesh", str(coarse), "-o", str(out), "--json"],
                         capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    summary = json.loads(run.stdout)
    assert any("Loop subdivision" in w for w in summary["warnings"])
    model = mesh_vessel(coarse, order=1, boundary_layer=0)
    assert "subdivide" in [r.name for r in model.log]
    remeshed = read_surface(out)
    assert remeshed.n_triangles == model.surface.n_triangles
    np.testing.assert_array_equal(remeshed.triangles, model.surface.triangles)
    np.testing.assert_array_equal(remeshed.points, model.surface.points)


def test_readme_generated_sections_match_the_declarations():
    text = (ROOT / "README.md").read_text()
    assert docs.update(text) == text, "README.md is out of date: run python -m vascfem.app.docs"
    for p in PARAMS.values():
        assert f"`{p.flag}` / `{p.name}`" in text


def test_the_readme_check_fails_when_a_declaration_changes(monkeypatch):
    from vascfem.sizing import fields

    text = (ROOT / "README.md").read_text()
    params = tuple(replace(p, default=0.25) if p.name == "rel" else p for p in fields.PARAMS)
    group = replace(fields.PARAMS, params=params)
    monkeypatch.setattr(docs, "GROUPS", tuple(group if g is fields.PARAMS else g for g in GROUPS))
    assert docs.update(text) != text
