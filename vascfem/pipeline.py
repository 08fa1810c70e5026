"""The whole pipeline: surface file -> checked, capped T0 -> centerlines -> sizing -> remeshed
surface -> boundary layer + TetGen core -> quadratic upgrade -> verified mesh.

Each stage is a function `stage(model, options)` that fills one field of the `MeshModel` and logs
itself; `mesh_vessel` runs them in order. `MeshOptions` is the one place where every parameter and
its default lives: the CLI flags and the TOML config keys map one to one onto its fields.
"""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Callable

import numpy as np

from vascfem.errors import BadInputError
from vascfem.model import MeshModel

SUBDIVISION_TRIGGER = 1.5
"""Automatic Loop subdivision: one level while the median T0 wall edge exceeds this many target edges."""

MAX_AUTO_SUBDIVISION = 2


def read_toml(path, what: str) -> dict:
    """Return the TOML file's contents; BadInputError when it is missing or not TOML."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise BadInputError(f"{path}: no such {what}") from None
    except tomllib.TOMLDecodeError as err:
        raise BadInputError(f"{path}: not valid TOML ({err})") from None


@dataclass
class MeshOptions:
    """Every parameter of `vascfem mesh`, with its default (CLI: --name-with-dashes, TOML: name)."""

    scale: float = 1.0
    inlet: int | None = None
    subdivide: int | None = None
    """Loop levels; None = automatic (see SUBDIVISION_TRIGGER)."""
    centerlines: str | None = None
    """Import these centerlines (VMTK .vtp/.vtk, .npz, .csv) instead of computing them."""
    sizing: str = "radius"
    rel: float = 0.3
    edge_length: float | None = None
    min_edge: float | None = None
    max_edge: float | None = None
    gradation: float | None = None
    distance_threshold: float | None = None
    """Upper bound of D_c for --sizing distance (mm)."""
    boundary_layer: int = 3
    bl_thickness: float = 0.25
    bl_ratio: float = 0.75
    tetrahedralize_bl: bool = False
    volume_factor: float = 0.8
    order: int = 2
    allow_invalid: bool = False
    """Write the mesh even when it fails the validity gate (never the default)."""

    @classmethod
    def from_toml(cls, path, **overrides) -> "MeshOptions":
        """Return options read from a TOML file (top-level keys or a [mesh] table), then `overrides`."""
        data = read_toml(path, "config file")
        data = data.get("mesh", data)
        return cls.from_dict({**data, **{k: v for k, v in overrides.items() if v is not None}}, source=str(path))

    @classmethod
    def from_dict(cls, data: dict, source: str = "options") -> "MeshOptions":
        """Return options from a dict with `MeshOptions` field names (dashes allowed), unknown keys refused."""
        names = {f.name for f in fields(cls)}
        clean = {k.replace("-", "_"): v for k, v in data.items()}
        unknown = sorted(set(clean) - names)
        if unknown:
            raise BadInputError(f"{source}: unknown option(s) {', '.join(unknown)}; known: {', '.join(sorted(names))}")
        return cls(**clean).validated()

    def validated(self) -> "MeshOptions":
        """Return self after checking every value; BadInputError names the first bad one."""
        checks = [
            (self.scale > 0, "scale must be > 0"),
            (self.sizing in ("radius", "distance", "constant", "vampy"), "sizing must be radius, distance, constant or vampy"),
            (self.sizing != "constant" or (self.edge_length or 0) > 0, "--sizing constant needs --edge-length L > 0"),
            (self.rel > 0, "rel must be > 0"),
            (self.subdivide is None or 0 <= self.subdivide <= 4, "subdivide must be 0..4"),
            (self.boundary_layer >= 0, "boundary_layer must be >= 0"),
            (0 < self.bl_thickness < 2, "bl_thickness must be in (0, 2) (a fraction of the local edge length)"),
            (self.bl_ratio > 0, "bl_ratio must be > 0"),
            (self.volume_factor > 0, "volume_factor must be > 0"),
            (self.order in (1, 2), "order must be 1 or 2"),
        ]
        for ok, message in checks:
            if not ok:
                raise BadInputError(f"bad option: {message}")
        return self

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


def load_model(path, scale: float = 1.0, inlet: int | None = None, subdivide: int = 0) -> MeshModel:
    """Return a MeshModel with T0 read, checked and repaired, Loop-subdivided, its openings found and capped."""
    from vascfem.surface.capping import cap_openings
    from vascfem.surface.check import check_surface
    from vascfem.surface.openings import assign_caps, find_openings
    from vascfem.surface.io import read_surface

    path = Path(path)
    surface = read_surface(path, scale=scale)
    model = MeshModel(reference=surface, surface=surface, source=str(path), scale=scale)
    with model.stage("check", scale=scale) as counts:
        surface, warnings = check_surface(surface, source=str(path))
        for w in warnings:
            model.warn(w)
        counts.update(points=surface.n_points, triangles=surface.n_triangles, warnings=len(warnings))
    if subdivide:
        surface = _subdivide(model, surface, subdivide)
    with model.stage("cap", inlet=inlet) as counts:
        openings = find_openings(surface)
        if not openings:
            raise BadInputError(
                f"{path}: the surface is closed (no open vessel ends); vascfem needs the open lumen "
                "surface to find the inlet and outlets — give the surface before capping")
        openings = assign_caps(openings, inlet=inlet)
        capped = cap_openings(surface, openings, warn=model.warn)
        counts.update(openings=len(openings), triangles=capped.n_triangles)
    model.reference, model.capped, model.surface, model.openings = surface, capped, capped, openings
    return model


def _subdivide(model: MeshModel, surface, levels: int):
    """Return the surface after `levels` of Loop subdivision, logged."""
    from vascfem.surface.subdivision import loop_subdivide

    with model.stage("subdivide", levels=levels) as counts:
        surface = loop_subdivide(surface, levels)
        counts.update(points=surface.n_points, triangles=surface.n_triangles)
    return surface


def add_centerlines(model: MeshModel, options: MeshOptions) -> None:
    """Fill model.centerlines: imported from options.centerlines, or computed from the capped surface."""
    with model.stage("centerlines", imported=options.centerlines) as counts:
        if options.centerlines:
            from vascfem.centerlines.io import read_centerlines

            model.centerlines = read_centerlines(options.centerlines, scale=options.scale)
        else:
            from vascfem.centerlines.compute import compute_centerlines

            model.centerlines = compute_centerlines(model.capped, model.openings)
        counts.update(lines=len(model.centerlines.lines), points=len(model.centerlines.points))


def add_sizing(model: MeshModel, options: MeshOptions) -> None:
    """Fill model.sizing: target edge length per point of the capped surface."""
    from vascfem.sizing.fields import edge_length_field

    params = dict(mode=options.sizing, rel=options.rel, edge_length=options.edge_length,
                  min_edge=options.min_edge, max_edge=options.max_edge, gradation=options.gradation,
                  distance_threshold=options.distance_threshold)
    with model.stage("sizing", **params) as counts:
        model.sizing = edge_length_field(model.capped, model.openings, model.centerlines, **params)
        model.capped.point_data["TargetEdgeLength"] = model.sizing
        counts.update(min=float(model.sizing.min()), median=float(np.median(model.sizing)), max=float(model.sizing.max()))


def auto_subdivision_levels(model: MeshModel) -> int:
    """Return how many Loop levels make T0 fine enough for the sizing field.

    Rule: one level per factor 2 while the median wall edge of T0 exceeds SUBDIVISION_TRIGGER × the
    median target edge (the remesher projects onto T0, so T0 must resolve the target size), at most
    MAX_AUTO_SUBDIVISION levels.
    """
    from vascfem.geometry.topology import unique_edges

    edges, _ = unique_edges(model.reference.triangles)
    median_edge = float(np.median(np.linalg.norm(np.diff(model.reference.points[edges], axis=1)[:, 0], axis=1)))
    wall = np.unique(model.capped.triangles[model.capped.ids == 1])
    target = float(np.median(model.sizing[wall]))
    levels = 0
    while median_edge / 2**levels > SUBDIVISION_TRIGGER * target and levels < MAX_AUTO_SUBDIVISION:
        levels += 1
    return levels


def remesh_surface(model: MeshModel, options: MeshOptions) -> None:
    """Replace model.surface by the remeshed surface that follows the sizing field."""
    from vascfem.remesh.driver import remesh

    with model.stage("remesh") as counts:
        model.surface, stats = remesh(model.capped, model.sizing)
        counts.update(stats)


def add_volume(model: MeshModel, options: MeshOptions) -> None:
    """Fill model.volume with the linear mesh: prism boundary layer + TetGen core."""
    from vascfem.volume.build import build_volume

    params = dict(n_layers=options.boundary_layer, thickness=options.bl_thickness, ratio=options.bl_ratio,
                  volume_factor=options.volume_factor, tetrahedralize_bl=options.tetrahedralize_bl)
    with model.stage("volume", **params) as counts:
        model.volume, report = build_volume(model.surface, **params)
        model.volume.facet_names = model.facet_names
        counts.update(report)


def upgrade_order(model: MeshModel, options: MeshOptions) -> None:
    """Upgrade model.volume to 10-node tets and 18-node prisms, wall nodes on T0, certified valid."""
    from vascfem.highorder.quadratic import upgrade_to_quadratic

    with model.stage("quadratic") as counts:
        names = model.volume.facet_names
        model.volume, report = upgrade_to_quadratic(model.volume, model.capped)
        model.volume.facet_names = names
        counts.update(report)


STAGES: list[tuple[str, Callable[[MeshModel, MeshOptions], None]]] = [
    ("centerlines", add_centerlines),
    ("sizing", add_sizing),
    ("remesh", remesh_surface),
    ("volume", add_volume),
    ("quadratic", upgrade_order),
]


def mesh_vessel(path, options: MeshOptions | None = None, progress: Callable[[str], None] | None = None,
                **overrides) -> MeshModel:
    """Return the MeshModel of the vessel surface in `path` after every stage of the pipeline.

    `options` (or keyword overrides with MeshOptions field names) set the parameters.
    `progress(stage_name)` is called before each stage.
    """
    if options is None:
        options = MeshOptions.from_dict(overrides)
    elif overrides:
        options = MeshOptions.from_dict({**options.as_dict(), **overrides})
    notify = progress or (lambda name: None)
    notify("load")
    model = load_model(path, scale=options.scale, inlet=options.inlet, subdivide=options.subdivide or 0)
    for name, stage in STAGES:
        if name == "quadratic" and options.order == 1:
            continue
        notify(name)
        stage(model, options)
        if name == "sizing" and options.subdivide is None:
            levels = auto_subdivision_levels(model)
            if levels:
                model.warn(f"T0 is coarse for the sizing field: applied {levels} level(s) of Loop subdivision")
                _refine_reference(model, levels)
                add_sizing(model, options)
    return model


def _refine_reference(model: MeshModel, levels: int) -> None:
    """Loop-subdivide T0 and its capped version in place of the originals (same openings and ids)."""
    from vascfem.surface.capping import cap_openings
    from vascfem.surface.openings import assign_caps, find_openings

    inlet_center = next(o.center for o in model.openings if o.role == "inlet")
    model.reference = _subdivide(model, model.reference, levels)
    openings = find_openings(model.reference)
    inlet = int(np.argmin([np.linalg.norm(o.center - inlet_center) for o in openings]))
    model.openings = assign_caps(openings, inlet=inlet)
    model.capped = model.surface = cap_openings(model.reference, model.openings, warn=model.warn)
