"""`vascfem adapt`: mesh T0 again, sized by the recovered Hessian of a flow solution on an earlier mesh.

`adapt_vessel` (the Python API) runs the pipeline up to the sizing stage (for the tube target that
bounds the adapted size), reads each --solution's --field (`vascfem.sizing.point_data`), checks that
it lies on this vessel, recovers the field's Hessian on the solution's cell patches
(`vascfem.sizing.recovery`), makes the size (`vascfem.sizing.adapt`) and runs the whole pipeline on T0
with it as the size field (`--size-field-mode replace`): wall, layer, core, quadratic upgrade,
certification, the same ids and names. With --cells, a result that misses N by more than
`RETRY_ABOVE` is made once more with the cells per regular tetrahedron measured on it. The command
verifies and writes like `vascfem mesh` (`vascfem.app.mesh_command`), nothing written on an error.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from vascfem.errors import BadInputError
from vascfem.model import CORE_ID, LAYER_ID, WALL_ID
from vascfem.sizing import adapt
from vascfem.sizing.external import SizeField, SizeFieldSource
from vascfem.sizing.recovery import indicator

OUTSIDE_TOLERANCE = 0.5
"""A solution point farther outside T0 than this × the local tube target is off the vessel (a P2 mesh of T0
has every node on or inside it)."""


def add_options(p) -> None:
    """Add every `vascfem mesh` option and the adaptation's (`vascfem.sizing.adapt.PARAMS`)."""
    from vascfem.app.flags import add_param_flags
    from vascfem.app.mesh_command import add_options as add_mesh_options

    add_mesh_options(p)
    add_param_flags(p, [adapt.PARAMS])


def adapt_options(args) -> dict:
    """Return the adaptation parameters of the command line (checked), the --config file's [adapt] table below them."""
    from vascfem.pipeline import read_toml

    given = {p.name: getattr(args, p.name) for p in adapt.PARAMS if getattr(args, p.name, None) is not None}
    if getattr(args, "config", None):
        given = {**read_toml(args.config, "config file").get("adapt", {}), **given}
    return adapt.PARAMS.check(**{**adapt.PARAMS.defaults(), **given})


def run(args):
    """Run `vascfem adapt`: (summary, text) like `vascfem mesh`, with the adaptation's report."""
    from vascfem.app import mesh_command

    params = adapt_options(args)
    reports = []

    def make(surface, options, progress=None):
        model, report = adapt_vessel(surface, options, progress=progress, **params)
        reports.append(report)
        return model

    summary, text = mesh_command.run(args, mesh=make)
    summary["adapt"] = reports[-1]
    r = reports[-1]
    asked = f"asked {r['cells_asked']}" if r["cells_asked"] else f"error {r['error']:g}, estimated {r['estimated_cells']}"
    text += (f"\n  adapt: {r['cells_obtained']} cells ({asked}, runs {r['runs']}), size "
             f"{r['size_min']:.3g}-{r['size_max']:.3g}, indicator {r['indicator_min']:.3g}-{r['indicator_max']:.3g}")
    return summary, text


def adapt_vessel(surface, options, solution=(), field=(), cells: int | None = None, error: float | None = None,
                 hessian: str = adapt.PARAMS["hessian"].default, adapt_norm: float = adapt.PARAMS["adapt_norm"].default,
                 adapt_coarsening: float = adapt.PARAMS["adapt_coarsening"].default,
                 adapt_refinement: float = adapt.PARAMS["adapt_refinement"].default, progress=None):
    """Return (MeshModel, report) of the vessel in `surface` meshed from T0 with the size adapted to the
    fields of the solutions (`options`: MeshOptions of the pipeline; the others: `vascfem.sizing.adapt.PARAMS`)."""
    from vascfem.pipeline import mesh_vessel, run_pipeline
    from vascfem.sizing.point_data import read_point_field

    adapt.PARAMS.check(solution=solution, field=field, cells=cells, error=error, hessian=hessian,
                       adapt_norm=adapt_norm, adapt_coarsening=adapt_coarsening, adapt_refinement=adapt_refinement)
    pairs = _pairs(solution, field)
    if (cells is None) == (error is None):
        raise BadInputError("vascfem adapt needs one of --cells N (the cells asked for) or --error E (the error per element)")
    if options.size_field is not None:
        raise BadInputError("vascfem adapt makes its own size field from the solution; drop --size-field")
    t0 = time.perf_counter()
    fields = []
    for sol, name in pairs:
        data = read_point_field(sol, name)
        if data.tets is None:
            raise BadInputError(f"{data.source}: holds no volume cells; give the solution on its mesh (the "
                                ".vtu/.vtkhdf/.xdmf/.h5 of the earlier vascfem mesh with the field as point data)")
        adapt.check_field(data.values, data.points, data.source)
        fields.append(data)
    base = run_pipeline(surface, options, until="sizing", progress=progress)
    for data in fields:
        _check_on_vessel(base, data.points, data.source)
    points, tets = fields[0].points, fields[0].tets
    lams = [indicator(d.points, d.values, hessian, d.cells) for d in fields]
    lams = [lam if d is fields[0] else _carried(d, lam, points) for d, lam in zip(fields, lams)]
    volume = np.abs(_tet_volumes(points, tets))
    for d, lam in zip(fields, lams):
        if not lam.max() > 0:
            raise BadInputError(f"{d.source}: the recovered Hessian is zero everywhere (a linear field?); "
                                "nothing to adapt to")
    tube = base.sizing[_nearest(base.capped.points, points)]
    low = tube / adapt_refinement if options.min_edge is None else np.full(len(points), options.min_edge)
    high = adapt_coarsening * tube
    if options.max_edge is not None:
        high = np.minimum(high, options.max_edge)
    low = np.minimum(low, high)
    count = _count_model(base, points, tets, volume, options)
    graded = adapt.grader(points, tets, options.gradation or adapt.ADAPT_GRADATION)
    exponent = adapt_norm / (2 * adapt_norm + 3)
    if cells is not None and len(lams) > 1:  # each field alone would give N cells: fields of any units weigh alike
        lams = [lam * adapt.size_for_cells(lam, cells, count, low, high, graded, exponent).scale ** (-1 / exponent)
                for lam in lams]
    lam = np.max(lams, axis=0)

    def sized():
        if cells is not None:
            return adapt.size_for_cells(lam, cells, count, low, high, graded, exponent)
        return adapt.size_for_error(lam, error, low, high, graded, count)

    size, runs, model = sized(), [], None
    for attempt in range(2):
        field_h = SizeField(points, size.h, tets, f"the size adapted to {', '.join(d.source for d in fields)}")
        run_options = dataclasses.replace(options, size_field=SizeFieldSource(_Adapted(field_h)),
                                          size_field_mode="replace")
        model = mesh_vessel(surface, run_options, progress=progress)
        obtained = _cells(model)
        runs.append(sum(obtained.values()))
        if cells is None or abs(runs[-1] / cells - 1) <= adapt.RETRY_ABOVE or attempt:
            break
        core_est, layer_est = count.parts(size.h)
        count.c_core *= obtained["core"] / max(core_est, 1.0)
        count.c_layer *= obtained["layer"] / max(layer_est, 1.0) if layer_est else 1.0
        size = sized()
    report = {"cells_asked": cells, "error": error, "cells_obtained": runs[-1], "runs": runs,
              "estimated_cells": round(size.estimated_cells), "cells_per_regular_tet": round(count.c_core, 4),
              "size_min": float(size.h.min()), "size_max": float(size.h.max()),
              "size_median": float(np.median(size.h)),
              "indicator_min": float(size.indicator.min()), "indicator_max": float(size.indicator.max()),
              "exponent": round(exponent, 4), "hessian": hessian,
              "solutions": [d.source for d in fields], "seconds": round(time.perf_counter() - t0, 3)}
    return model, report


class _Adapted:
    """The adapted SizeField as a callable with a name for the logs."""

    def __init__(self, field: SizeField):
        self.size, self.source = field, "the adapted size"

    def __call__(self, x):
        return self.size(x)


def _pairs(solution, field) -> list[tuple[str, str]]:
    """Return the (solution, field) pairs: one --field per --solution, or one --field for all."""
    if not solution:
        raise BadInputError("vascfem adapt needs --solution SOL (a solution on an earlier mesh of this surface)")
    if not field:
        raise BadInputError("vascfem adapt needs --field NAME (the point data of the solution to adapt to)")
    if len(field) == 1:
        field = tuple(field) * len(solution)
    if len(field) != len(solution):
        raise BadInputError(f"{len(solution)} --solution and {len(field)} --field given; give one --field per "
                            "--solution, or one for all")
    return list(zip(solution, field))


def _nearest(points: np.ndarray, queries: np.ndarray) -> np.ndarray:
    from scipy.spatial import cKDTree

    return cKDTree(points).query(queries)[1]


def _check_on_vessel(model, points: np.ndarray, source: str) -> None:
    """Raise BadInputError when solution points lie outside the capped T0 by more than OUTSIDE_TOLERANCE × the target."""
    from vascfem.geometry.locator import Locator
    from vascfem.geometry.topology import triangle_normals

    capped = model.capped
    closest = Locator(capped).closest(points)
    normal = triangle_normals(capped.points, capped.triangles)[closest.triangle]
    outward = np.einsum("ij,ij->i", points - closest.points, normal)
    target = model.sizing[capped.triangles[closest.triangle]].mean(axis=1)
    off = (outward > 0) & (closest.distance > OUTSIDE_TOLERANCE * target)
    if off.any():
        k = int(np.flatnonzero(off)[0])
        raise BadInputError(
            f"{source}: {int(off.sum())} of {len(points)} solution points lie outside the vessel, the first "
            f"{closest.distance[k]:.3g} outside at {np.round(points[k], 4).tolist()}; the solution must be on a mesh "
            "of this surface (the same --scale, --clip-ends and --flow-extension options)")


def _carried(data, lam: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Return λ of another solution's mesh at `points` (linear on its cells)."""
    idx, w = SizeField(data.points, np.ones(len(data.points)), data.tets, data.source).weights(points)
    return np.nansum(w * lam[idx], axis=1)


def _tet_volumes(points: np.ndarray, tets: np.ndarray) -> np.ndarray:
    p = points[tets]
    return np.einsum("ij,ij->i", np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), p[:, 3] - p[:, 0]) / 6


def _count_model(base, points, tets, volume, options) -> adapt.CountModel:
    """Return the cell count model of the solution mesh and base's capped wall (its corners interpolated)."""
    from vascfem.geometry.topology import triangle_areas

    capped = base.capped
    wall = capped.triangles[capped.ids == WALL_ID]
    idx, w = SizeField(points, np.ones(len(points)), tets).weights(capped.points)
    w = np.nan_to_num(w)
    layers = options.boundary_layer * (3 if options.tetrahedralize_bl else 1)
    return adapt.CountModel(volume, tets, triangle_areas(capped.points, wall), idx[wall], w[wall], layers)


def _cells(model) -> dict[str, int]:
    """Return the cells of the mesh: core (tag 1) and layer (tag 2)."""
    out = {"core": 0, "layer": 0}
    for b in model.volume.cells:
        out["core"] += int((b.tags == CORE_ID).sum())
        out["layer"] += int((b.tags == LAYER_ID).sum())
    return out
