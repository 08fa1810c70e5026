"""The whole pipeline: surface file -> checked T0 -> openings and flat caps -> centerlines -> sizing ->
remeshed surface -> boundary layer + TetGen or HXT core -> quadratic upgrade.

Each stage is a function `stage(model, options)` that fills fields of the `MeshModel` and logs
itself; `STAGES` lists them in order with the parameter groups they read, and `run_pipeline`
runs them up to a named stage. Every subcommand of the CLI runs this one sequence (`info` up to
"openings", `centerlines` up to "centerlines", `remesh` up to "remesh", `mesh` all of it), so the
same input and options give the same surface whichever command made it.

`MeshOptions` has one field per parameter that a stage declares (`vascfem.options.Param`, next to
the stage function that takes it): its defaults, TOML keys, CLI flags and validation all come
from those declarations.
"""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from vascfem.centerlines import ahead as centerlines_ahead, io as centerline_io
from vascfem.base import guards, warmup
from vascfem.errors import BadInputError
from vascfem.highorder import curving, quadratic
from vascfem.model import MeshModel
from vascfem.options import Param, ParamGroup, check_values
from vascfem.remesh import driver as remesher
from vascfem.remesh.repair import describe_shrink
from vascfem.sizing import external as size_field
from vascfem.sizing import fields as sizing_fields
from vascfem.sizing import regions
from vascfem.surface import check as surface_check
from vascfem.surface import ends as surface_ends
from vascfem.surface import extensions as surface_extensions
from vascfem.surface import io as surface_io
from vascfem.surface import openings as surface_openings
from vascfem.surface import smoothing, subdivision
from vascfem.volume import boundary_layer, build, core

OUTPUT = ParamGroup("output", "Output", (
    Param("allow_invalid", bool, False, "write the mesh even when it fails the validity gate (never the default)"),
    Param("xdmf_profile", str, "fenics", "`.xdmf` output: fenics = all-tet10 (prisms split) + Triangle_6 facet tags "
          "for DOLFINx; hybrid = Mixed tet10 + wedge18", choices=("fenics", "hybrid")),
    Param("xdmf_layout", str, "one", "`.xdmf` output: one = NAME.xdmf with grids mesh + facet_tags (one DOLFINx "
          "XDMFFile); split = NAME.xdmf (mesh) + NAME_facets.xdmf (facet tags), each with its .h5, one grid per "
          "file as meshio reads it", choices=("one", "split")),
    Param("vtkhdf_profile", str, "fenics", "`.vtkhdf` output: fenics = all-tet10 (prisms split) as VTK Lagrange "
          "cells, no facets, for `dolfinx.io.vtkhdf.read_mesh`; hybrid = tet10 + wedge18 + facets with ids for "
          "ParaView", choices=("fenics", "hybrid")),
    Param("ascii", bool, False, "write `.msh` as ASCII instead of binary"),
    Param("msh_version", str, "4.1", "`.msh` output: 4.1 (binary unless --ascii) or 2.2 (always ASCII: for readers "
          "that know no other, FreeFEM's gmshload3, older tools)", choices=("4.1", "2.2")),
    Param("probes", int, 0, "probe points per centerline, inside the lumen, written to NAME.boundaries.json",
          low=0, metavar="N"),
))
"""How `vascfem mesh` writes its result (read by the application, not by a meshing stage)."""

GROUPS: tuple[ParamGroup, ...] = (
    surface_io.PARAMS, surface_check.PARAMS, surface_ends.PARAMS, subdivision.PARAMS, smoothing.PARAMS,
    surface_openings.PARAMS, surface_extensions.PARAMS, centerline_io.PARAMS, sizing_fields.PARAMS, regions.PARAMS,
    size_field.PARAMS, boundary_layer.PARAMS, build.PARAMS, core.PARAMS, quadratic.PARAMS, OUTPUT, guards.PARAMS, remesher.PARAMS,
)
"""Every parameter group, in the order of the help, the README table and `MeshOptions`."""

PARAMS: dict[str, Param] = {p.name: p for g in GROUPS for p in g}


def read_toml(path, what: str) -> dict:
    """Return the TOML file's contents; BadInputError when it is missing or not TOML."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise BadInputError(f"{path}: no such {what}") from None
    except tomllib.TOMLDecodeError as err:
        raise BadInputError(f"{path}: not valid TOML ({err})") from None


class _OptionsMethods:
    """Methods of `MeshOptions` (its fields come from `GROUPS`)."""

    @classmethod
    def from_toml(cls, path, **overrides) -> "MeshOptions":
        """Return options read from a TOML file (top-level keys or a [mesh] table), then `overrides`."""
        data = read_toml(path, "config file")
        data = data.get("mesh", data)
        return cls.from_dict({**data, **{k: v for k, v in overrides.items() if v is not None}}, source=str(path))

    @classmethod
    def from_dict(cls, data: dict, source: str = "options") -> "MeshOptions":
        """Return options from a dict of parameter names (dashes allowed); unknown names and bad values refused."""
        clean = {k.replace("-", "_"): v for k, v in data.items()}
        return cls(**check_values(PARAMS.values(), clean, source=source)).validated()

    def validated(self) -> "MeshOptions":
        """Return self after checking the values that must fit together (each value alone is checked by
        its Param in `from_dict`); BadInputError names the first bad one."""
        sizing_fields.check_combination(self.sizing, self.edge_length, self.min_edge, self.max_edge)
        regions.check_regions(self.refine)
        return self

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)

    def of(self, group: ParamGroup) -> dict:
        """Return {name: value} of one parameter group: the keyword arguments of its stage function."""
        return {p.name: getattr(self, p.name) for p in group}


MeshOptions = dataclasses.make_dataclass(
    "MeshOptions",
    [(p.name, p.annotation, dataclasses.field(default=p.default))
     for p in PARAMS.values()],
    bases=(_OptionsMethods,),
    namespace={"__doc__": "Every parameter of `vascfem mesh`, with its default (CLI: --name-with-dashes, "
                          "TOML: name); declared by the stages, see `GROUPS`."},
)
MeshOptions.__module__ = __name__


def load_surface(path, options: MeshOptions, ahead: bool = False) -> MeshModel:
    """Return a MeshModel whose T0 is the surface in `path`, read (scaled), checked and repaired (holes
    filled and loops kept as options.fill_hole and options.keep_opening say).

    With `ahead`, a child computes the centerlines meanwhile (model.ahead, `vascfem.centerlines.ahead`): from
    the surface as read, while the check runs (which most often leaves it as it is), else from T0 as checked."""
    path = Path(path)
    surface = surface_io.read_surface(path, scale=options.scale)
    model = MeshModel(reference=surface, surface=surface, source=str(path), scale=options.scale)
    child = centerlines_ahead.start(surface, options.inlet) if ahead else None
    params = options.of(surface_check.PARAMS)
    with model.stage("check", scale=options.scale, **params) as counts:
        surface, report = surface_check.repair_surface(surface, source=str(path), **params)
        warnings = report.warnings(str(path))
        for w in warnings:
            model.warn(w)
        counts.update(read_points=model.reference.n_points, read_triangles=model.reference.n_triangles,
                      points=surface.n_points, triangles=surface.n_triangles, warnings=len(warnings))
    model.reference = model.surface = surface
    model.check = report
    model.ahead = child and child.for_surface(surface, options.inlet)
    return model


def subdivide(model: MeshModel, options: MeshOptions) -> None:
    """Replace T0 by its Loop subdivision with options.subdivide levels (automatic levels: see `add_sizing`)."""
    model.reference = model.surface = _subdivided(model, model.reference, options.subdivide)


def open_ends(model: MeshModel, options: MeshOptions) -> None:
    """Replace T0 by T0 with every end open and planar: closed surfaces opened, non-planar ends cut (model.ends)."""
    from vascfem.centerlines.compute import compute_centerlines

    params = options.of(surface_ends.PARAMS)
    with model.stage("ends", **params) as counts:
        filled = [loop.center for loop in model.check.loops if loop.action == "hole"]
        surface, model.ends = surface_ends.open_ends(model.reference, **params, centerlines=compute_centerlines,
                                                     filled=filled)
        for cut in model.ends:
            model.warn(f"{model.source}: {cut.describe()}")
        counts.update(ends_changed=len(model.ends), removed=[round(c.removed, 4) for c in model.ends])
    model.reference = model.surface = surface


def smooth(model: MeshModel, options: MeshOptions) -> None:
    """Replace T0 by its smoothed version (options.smooth), the open ends fixed; warn with the largest
    displacement and the volume change."""
    params = options.of(smoothing.PARAMS)
    with model.stage("smooth", **params) as counts:
        model.reference, result = smoothing.smooth_surface(model.reference, **params)
        model.surface = model.reference
        back = result.pull_back
        counts.update(max_displacement=result.max_displacement, max_deviation=result.max_deviation,
                      volume_change=result.volume_change, crossings_undone=back.crossings,
                      pulled_back=back.pulled_back, pulled_back_at=np.round(back.centres, 4).tolist())
    undone = ""
    if back.crossings:
        places = "; ".join(f"{n} at {np.round(c, 4).tolist()} (keeping at least {k:.0%} of their displacement)"
                           for c, n, k in zip(back.centres[:5], back.sizes, back.least_kept))
        undone = (f"; the {back.crossings} crossing triangle pair(s) it made undone by pulling {back.pulled_back} "
                  f"vertices back towards their start: {places}{'; ...' if len(back.sizes) > 5 else ''}")
    model.warn(f"smoothed T0 ({options.smooth}, {options.smooth_iterations} iterations, open ends fixed): largest "
               f"displacement {result.max_displacement:.3g} ({result.max_displacement / result.mean_edge:.2f} × the "
               f"mean edge) at {np.round(result.where, 4).tolist()}, largest distance from the surface before "
               f"{result.max_deviation:.3g}, volume change {100 * result.volume_change:+.2g}%{undone}")


def find_openings(model: MeshModel, options: MeshOptions) -> None:
    """Fill model.openings: the boundary loops of T0 with their cap ids and roles (the inlet by options.inlet)."""
    with model.stage("openings", inlet=options.inlet) as counts:
        early = model.ahead.caps(model.reference) if model.ahead else None  # the child's, for this very T0
        model.openings = early[0] if early else surface_openings.assign_caps(
            surface_openings.find_openings(model.reference), inlet=options.inlet)
        counts.update(openings=len(model.openings))


def extend(model: MeshModel, options: MeshOptions) -> None:
    """Replace T0 by T0 with a flow extension grown at each end asked for, and model.openings by its
    openings (the caps moved to the new ends, same ids and names; model.extensions)."""
    from vascfem.centerlines.compute import compute_centerlines

    params = options.of(surface_extensions.PARAMS)
    with model.stage("extensions", **params) as counts:
        surface, model.openings, model.extensions = surface_extensions.extend_ends(
            model.reference, model.openings, **params, centerlines=compute_centerlines)
        for e in model.extensions:
            model.warn(f"{model.source}: {e.describe()}")
        counts.update(extended=len(model.extensions), lengths=[round(e.length, 4) for e in model.extensions],
                      points=surface.n_points, triangles=surface.n_triangles)
    model.reference = model.surface = surface


def cap(model: MeshModel, options: MeshOptions) -> None:
    """Fill model.capped (= model.surface): T0 closed by one flat cap per opening."""
    from vascfem.surface.capping import cap_openings

    if not model.openings:
        raise BadInputError(
            f"{model.source}: the surface is closed (no open vessel ends); vascfem needs the open lumen "
            "surface to find the inlet and outlets — give the surface before capping, or let --clip-ends auto "
            "open it")
    with model.stage("cap", inlet=options.inlet) as counts:
        early = model.ahead.caps(model.reference) if model.ahead else None
        if early and early[0] is model.openings:  # the child capped this T0 at these openings
            model.capped = model.surface = early[1]
            for message in early[2]:
                model.warn(message)
        else:
            model.capped = model.surface = cap_openings(model.reference, model.openings, warn=model.warn)
        counts.update(openings=len(model.openings), triangles=model.capped.n_triangles)


def _subdivided(model: MeshModel, surface, levels: int):
    """Return the surface after `levels` of Loop subdivision, logged."""
    with model.stage("subdivide", levels=levels) as counts:
        surface = subdivision.loop_subdivide(surface, levels)
        counts.update(points=surface.n_points, triangles=surface.n_triangles)
    return surface


def add_centerlines(model: MeshModel, options: MeshOptions) -> None:
    """Fill model.centerlines: imported from options.centerlines, or computed from the capped surface."""
    with model.stage("centerlines", imported=options.centerlines) as counts:
        if options.centerlines:
            model.centerlines = centerline_io.read_centerlines(options.centerlines, scale=options.scale)
        else:
            from vascfem.centerlines.compute import compute_centerlines

            ahead, model.ahead = model.ahead, None
            model.centerlines = ahead.take(model.capped, model.openings) if ahead else None
            counts.update(ahead=model.centerlines is not None)
            if model.centerlines is not None:
                counts.update(ahead_seconds=round(ahead.seconds, 3))
            if model.centerlines is None:
                model.centerlines = compute_centerlines(model.capped, model.openings)
        counts.update(lines=len(model.centerlines.lines), points=len(model.centerlines.points))


def add_sizing(model: MeshModel, options: MeshOptions) -> None:
    """Fill model.sizing: the target edge length per point of the capped surface.

    With options.subdivide None (automatic), T0 is first Loop-subdivided when it is coarse for the
    field (`vascfem.surface.subdivision.auto_levels`), and the field is computed again on the finer T0."""
    _size(model, options)
    if options.subdivide is None:
        levels = subdivision.auto_levels(model.reference, model.capped, model.sizing)
        if levels:
            model.warn(f"T0 is coarse for the sizing field: applied {levels} level(s) of Loop subdivision")
            _refine_reference(model, levels)
            _size(model, options)


def _size(model: MeshModel, options: MeshOptions) -> None:
    params = options.of(sizing_fields.PARAMS)
    with model.stage("sizing", **params, refine=options.refine) as counts:
        field = sizing_fields.edge_length_field(model.capped, model.openings, model.centerlines, **params)
        if options.size_field is not None:
            field = _with_size_field(model, options, field)
            counts.update(size_field=str(options.size_field), size_field_mode=options.size_field_mode)
        model.sizing = regions.refined_field(model.capped, field, options.refine, options.gradation)
        counts.update(refined=int((model.sizing < field).sum()))
        for k in regions.regions_missing(model.capped, options.refine):
            model.warn(f"--refine region {k} {list(options.refine[k - 1])} contains no point of the surface; "
                       "it changes nothing (check its centre and radius, in mm after --scale)")
        counts.update(min=float(model.sizing.min()), median=float(np.median(model.sizing)), max=float(model.sizing.max()))
        estimate = sizing_fields.estimate_cells(model.capped, model.sizing, options.boundary_layer,
                                                options.tetrahedralize_bl)
        counts.update(estimated_cells=estimate)
        guards.check_cell_budget(estimate, options.max_cells)


def _with_size_field(model: MeshModel, options: MeshOptions, tube: np.ndarray) -> np.ndarray:
    """Return the wall target with the external size field (`vascfem.sizing.external`) read onto
    model.size_field and combined with the tube target `tube` by options.size_field_mode."""
    if model.size_field is None:  # read once (the field is computed again after an automatic subdivision)
        model.size_field = options.size_field.field(options.size_field_name)
    h = size_field.evaluate_on(model.capped, model.size_field, str(options.size_field))
    return size_field.combined_field(model.capped, tube, h, options.size_field_mode, options.min_edge,
                                     options.max_edge, options.gradation)


def _refine_reference(model: MeshModel, levels: int) -> None:
    """Loop-subdivide T0 and its capped version in place of the originals (same openings and ids)."""
    from vascfem.surface.capping import cap_openings

    model.reference = _subdivided(model, model.reference, levels)
    model.openings = surface_openings.carry_caps(surface_openings.find_openings(model.reference),
                                                 [o.center for o in model.openings], model.openings)
    model.capped = model.surface = cap_openings(model.reference, model.openings, warn=model.warn)


def remesh_surface(model: MeshModel, options: MeshOptions) -> None:
    """Replace model.surface by the remeshed surface that follows the sizing field."""
    params = options.of(remesher.PARAMS)
    with model.stage("remesh") as counts:
        model.features = remesher.reference_patches(model.capped, model.sizing, params["feature_angle"])
        model.surface, model.remesh_stats = remesher.remesh(model.capped, model.sizing, patches=model.features,
                                                            **params)
        counts.update(model.remesh_stats.as_dict())
    shrunk = describe_shrink(model.remesh_stats)
    if shrunk:
        model.warn(shrunk)


def add_volume(model: MeshModel, options: MeshOptions) -> None:
    """Fill model.volume with the linear mesh: prism boundary layer + core tetrahedra (TetGen or HXT),
    and, for order 2, model.curving with the quadratic upgrade's wall curving, computed from the layer
    while the core is meshed (`vascfem.highorder.curving`; its seconds count in this stage's)."""
    params = {**options.of(boundary_layer.PARAMS), **options.of(core.PARAMS), **options.of(build.PARAMS)}
    model.curving = None

    def wall_curving(layer):
        model.curving = yield from curving.wall_curving_steps(layer, model.capped, model.features)

    with model.stage("volume", **params) as counts:
        child, model.core_child = model.core_child, None
        model.volume, report = build.build_volume(model.surface, **params, core_size=_core_size(model, options),
                                                  layer_work=wall_curving if options.order == 2 else None,
                                                  child=child)
        model.volume.facet_names = model.facet_names
        counts.update(report)
    if report.get("core_fallback"):  # HXT crashed and TetGen meshed the core
        model.warn(report["core_fallback"])
    if report.get("bl_thinned_regions") or report.get("bl_wall_vertices_moved"):
        model.warn(boundary_layer.describe_thinning(report))


def _core_size(model: MeshModel, options: MeshOptions) -> core.CoreSize | None:
    """Return the external size field for the core inside (None without one), clamped like the wall's."""
    if model.size_field is None:
        return None
    field, low, high = model.size_field, options.min_edge, options.max_edge

    def h(x):
        value = np.asarray(field(x), dtype=np.float64).reshape(-1)
        return value if low is None and high is None else np.clip(value, low, high)

    return core.CoreSize(h, options.size_field_mode, options.gradation)


def upgrade_order(model: MeshModel, options: MeshOptions) -> None:
    """Upgrade model.volume to 10-node tets and 18-node prisms, wall nodes on T0, certified valid."""
    with model.stage("quadratic") as counts:
        names = model.volume.facet_names
        model.volume, report = quadratic.upgrade_to_quadratic(model.volume, model.capped, features=model.features,
                                                              curving=model.curving)
        model.curving = None
        model.volume.facet_names = names
        counts.update(report)


def _always(options: MeshOptions) -> bool:
    return True


@dataclass(frozen=True)
class Stage:
    """One stage of the pipeline: its name, its function, the parameter groups it reads, and when it runs."""

    name: str
    run: Callable[[MeshModel, MeshOptions], None] | None
    groups: tuple[ParamGroup, ...]
    runs: Callable[[MeshOptions], bool] = _always


STAGES: tuple[Stage, ...] = (
    Stage("load", None, (surface_io.PARAMS, surface_check.PARAMS)),
    Stage("ends", open_ends, (surface_ends.PARAMS,), runs=lambda o: o.clip_ends != "off"),
    Stage("subdivide", subdivide, (subdivision.PARAMS,), runs=lambda o: bool(o.subdivide)),
    Stage("smooth", smooth, (smoothing.PARAMS,), runs=lambda o: o.smooth != "none"),
    Stage("openings", find_openings, (surface_openings.PARAMS,)),
    Stage("extensions", extend, (surface_extensions.PARAMS,),
          runs=lambda o: bool(o.flow_extension_inlet or o.flow_extension_outlet)),
    Stage("cap", cap, ()),
    Stage("centerlines", add_centerlines, (centerline_io.PARAMS,),
          runs=lambda o: o.sizing != "constant" or o.centerlines is not None),
    Stage("sizing", add_sizing, (sizing_fields.PARAMS, regions.PARAMS, size_field.PARAMS, guards.PARAMS)),
    Stage("remesh", remesh_surface, (remesher.PARAMS,)),
    Stage("volume", add_volume, (boundary_layer.PARAMS, build.PARAMS, core.PARAMS)),
    Stage("quadratic", upgrade_order, (quadratic.PARAMS,), runs=lambda o: o.order == 2),
)
"""The stages in order; "load" makes the model from the file (`load_surface`). Constant sizing needs
no centerlines; order 1 skips the quadratic upgrade."""

STAGE_NAMES = tuple(s.name for s in STAGES)


def groups_until(stage: str) -> tuple[ParamGroup, ...]:
    """Return the parameter groups read by the stages up to and including `stage`."""
    last = STAGE_NAMES.index(stage)
    return tuple(g for s in STAGES[: last + 1] for g in s.groups)


def run_pipeline(path, options: MeshOptions | None = None, until: str = STAGE_NAMES[-1],
                 progress: Callable[[str], None] | None = None, **overrides) -> MeshModel:
    """Return the MeshModel of the vessel surface in `path` after the stages up to `until`.

    `options` (or keyword overrides with MeshOptions field names) set the parameters;
    `progress(stage_name)` is called before each stage.
    """
    if until not in STAGE_NAMES:
        raise BadInputError(f"no stage '{until}'; the stages are {', '.join(STAGE_NAMES)}")
    if options is None:
        options = MeshOptions.from_dict(overrides)
    elif overrides:
        options = MeshOptions.from_dict({**options.as_dict(), **overrides})
    notify = progress or (lambda name: None)
    warmup.start()
    with guards.time_limit(options.timeout):
        notify("load")
        model = load_surface(path, options, ahead=STAGE_NAMES.index(until) >= STAGE_NAMES.index("centerlines")
                             and _ahead_helps(options))
        try:
            for stage in STAGES[1: STAGE_NAMES.index(until) + 1]:
                guards.check_deadline()
                if stage.name == "centerlines" and STAGE_NAMES.index(until) >= STAGE_NAMES.index("volume"):
                    model.core_child = core.start_child(options.core_mesher)
                if stage.runs(options):
                    notify(stage.name)
                    stage.run(model, options)
            guards.check_deadline()
        finally:
            if model.core_child is not None:  # the run stopped before the volume stage took it
                model.core_child.close()
                model.core_child = None
    return model


def _ahead_helps(options: MeshOptions) -> bool:
    """Return whether the centerlines are computed from T0 capped and no stage but the check and the ends stage
    changes T0 before them: then a child computes them beside those stages (`vascfem.centerlines.ahead`)."""
    return (options.sizing != "constant" and options.centerlines is None and not options.subdivide
            and options.smooth == "none" and not (options.flow_extension_inlet or options.flow_extension_outlet))


def mesh_vessel(path, options: MeshOptions | None = None, progress: Callable[[str], None] | None = None,
                **overrides) -> MeshModel:
    """Return the MeshModel of the vessel surface in `path` after every stage of the pipeline."""
    return run_pipeline(path, options, progress=progress, **overrides)


def load_model(path, scale: float = 1.0, inlet: int | None = None, subdivide: int = 0) -> MeshModel:
    """Return a MeshModel with T0 read, checked and repaired, Loop-subdivided, its openings found and capped."""
    return run_pipeline(path, MeshOptions.from_dict(dict(scale=scale, inlet=inlet, subdivide=subdivide)), until="cap")
