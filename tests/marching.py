"""Marching-cubes surfaces of the shared models, made the way a segmentation of an image makes them.

The model is capped (`vascfem.pipeline.load_model`), the closed solid is voxelised on a regular
grid of spacing h (VTK's `vtkPolyDataToImageStencil`: scan-line inside/outside of a closed
surface), and scikit-image's `marching_cubes` runs on the label at level 0.5 with the cubes beyond
an axis plane a little inside each end left out: marching cubes does not close a label where it
stops (at the array border, or at its mask), so each end stays open where the "image border" cuts
it, a staircase rim in an axis plane.

With `closed`, the label is instead set to 0 beyond the same crop planes and marching cubes runs on
the whole label (zero-padded by `voxelise`): each end is closed by a flat face in the crop plane and
a one-voxel staircase shoulder, as a segmentation cropped by the image border is often exported.
With `rotation`, the model is voxelised turned by it (and the surface turned back), so the image
border is tilted against the model's own axes.

The voxels may be anisotropic (a spacing per axis, as CT and MR label maps have: 0.84 × 0.84 × 1.0 mm).
With `rounded`, the ends named are not cropped but closed inside the image by a half ball of the end's
radius beyond its cap (a vessel segmented up to where it fades: a rounded blind end). `punch_holes`
removes the triangles in a few small discs of the wall (segmentation drop-outs), and `CORPUS` names
the cases of issue 28's class, made by `corpus_surface`.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from vascfem.geometry.topology import boundary_loops, triangle_components
from vascfem.model import Surface
from vascfem.pipeline import load_model

SPACING_OF_RADIUS = 0.1
"""Default voxel spacing: this × the smallest end radius (the issue's rule)."""

SLAB_VOXELS = 64_000_000
"""Marching cubes runs on slabs of at most about this many voxels (it needs a float32 copy of its input)."""

CROP_MARGIN = 2.0
"""Each crop plane lies this many voxels inside the end's cap, beyond where the cap disc reaches."""


def to_vtk(surface: Surface):
    """Return the triangles of `surface` as a vtkPolyData."""
    from vtkmodules.util.numpy_support import numpy_to_vtk, numpy_to_vtkIdTypeArray
    from vtkmodules.vtkCommonCore import vtkPoints
    from vtkmodules.vtkCommonDataModel import vtkCellArray, vtkPolyData

    poly = vtkPolyData()
    pts = vtkPoints()
    pts.SetData(numpy_to_vtk(np.ascontiguousarray(surface.points), deep=True))
    poly.SetPoints(pts)
    cells = vtkCellArray()
    tri = surface.triangles.astype(np.int64)
    cells.SetData(numpy_to_vtkIdTypeArray(np.arange(0, 3 * len(tri) + 1, 3, dtype=np.int64), deep=True),
                  numpy_to_vtkIdTypeArray(np.ascontiguousarray(tri.ravel()), deep=True))
    poly.SetPolys(cells)
    return poly


def from_vtk(poly) -> Surface:
    """Return the triangles of a vtkPolyData as a Surface."""
    from vtkmodules.util.numpy_support import vtk_to_numpy

    triangles = vtk_to_numpy(poly.GetPolys().GetConnectivityArray()).reshape(-1, 3)
    return Surface(vtk_to_numpy(poly.GetPoints().GetData()).astype(np.float64), triangles.astype(np.int64))


def voxelise(surface: Surface, spacing, pad: int = 2, reach: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Return (label (nx, ny, nz) bool, True inside the closed surface; origin of voxel (0, 0, 0)) on the grid
    of `spacing` (one per axis, or one for all) that reaches `pad` voxels and `reach` beyond the surface."""
    from vtkmodules.util.numpy_support import vtk_to_numpy
    from vtkmodules.vtkCommonDataModel import vtkImageData
    from vtkmodules.vtkImagingStencil import vtkImageStencil, vtkPolyDataToImageStencil

    spacing = np.broadcast_to(np.asarray(spacing, dtype=float), (3,))
    lo = surface.points.min(axis=0) - pad * spacing - reach
    dims = np.ceil((surface.points.max(axis=0) + pad * spacing + reach - lo) / spacing).astype(int) + 1
    poly = to_vtk(surface)
    image = vtkImageData()
    image.SetDimensions(*dims.tolist())
    image.SetSpacing(*spacing.tolist())
    image.SetOrigin(*lo.tolist())
    image.AllocateScalars(3, 1)  # VTK_UNSIGNED_CHAR
    image.GetPointData().GetScalars().Fill(1)
    stencil = vtkPolyDataToImageStencil()
    stencil.SetInputData(poly)
    stencil.SetOutputOrigin(*lo.tolist())
    stencil.SetOutputSpacing(*spacing.tolist())
    stencil.SetOutputWholeExtent(0, dims[0] - 1, 0, dims[1] - 1, 0, dims[2] - 1)
    apply = vtkImageStencil()
    apply.SetInputData(image)
    apply.SetStencilConnection(stencil.GetOutputPort())
    apply.ReverseStencilOff()
    apply.SetBackgroundValue(0)
    apply.Update()
    label = vtk_to_numpy(apply.GetOutput().GetPointData().GetScalars()).reshape(dims[::-1]).transpose(2, 1, 0)
    return label.astype(bool), lo


def open_ends_mask(label: np.ndarray, origin: np.ndarray, spacing,
                   openings) -> tuple[np.ndarray, list[tuple[int, float, float]]]:
    """Return (the marching-cubes mask (True: cube computed) that cuts every end a little inside its cap,
    the crop plane of each end: (axis a, sign s, coordinate)).

    An end with outward normal n is cut by a plane normal to an axis a (sign s = sign n_a), CROP_MARGIN
    voxels inside the farthest reach of its cap disc along a, at c_a - s·(r·√(1 - n_a²) + margin):
    the cubes beyond it within a ball around the end are not computed, so the surface stops in that
    plane as it does at the border of an image. The axis is the one closest to n for which the
    vessel beyond the plane stays inside the ball (a tortuous vessel may run along the plane behind
    its end). One box crop of the whole array would cut every end too, but also the parts of a
    tortuous vessel that reach past an end: most of the ICA siphon. `spacing`: one per axis (the margin is
    counted in voxels of the cut axis, the ball's slack in the largest)."""
    spacing = np.broadcast_to(np.asarray(spacing, dtype=float), (3,))
    big = float(spacing.max())
    mask = np.ones(label.shape, dtype=bool)
    planes = []
    grid = [origin[k] + spacing[k] * np.arange(label.shape[k]) for k in range(3)]
    for o in openings:
        for a in np.argsort(-np.abs(o.normal)):
            s = np.sign(o.normal[a])
            reach = o.radius * np.sqrt(max(0.0, 1 - o.normal[a] ** 2)) + CROP_MARGIN * spacing[a]
            plane = o.center[a] - s * reach
            ball = (reach + o.radius) / abs(o.normal[a]) + 3 * big
            near = [np.abs(g - o.center[k]) <= ball + 2 * big for k, g in enumerate(grid)]
            near[a] &= s * (grid[a] - plane) >= 0
            box = np.ix_(*near)
            x, y, z = np.meshgrid(*(g[n] for g, n in zip(grid, near)), indexing="ij", sparse=True)
            distance = np.sqrt((x - o.center[0]) ** 2 + (y - o.center[1]) ** 2 + (z - o.center[2]) ** 2)
            if not (label[box] & (distance > ball - 2 * big) & (distance <= ball)).any():
                mask[box] &= distance > ball
                planes.append((int(a), float(s), float(plane)))
                break
        else:
            raise ValueError(f"no axis plane cuts the end at {np.round(o.center, 3).tolist()} alone")
    return mask, planes


def slab_marching_cubes(label: np.ndarray, mask: np.ndarray, h) -> tuple[np.ndarray, np.ndarray]:
    """Return (vertices from voxel (0, 0, 0), triangles) of scikit-image's marching cubes of `label` at 0.5,
    run on slabs along the first axis that share one voxel layer: a vertex on a shared layer comes from
    the same two voxel values in both slabs, so it is welded by its exact coordinates (in voxel units, where
    the slab offset is an exact integer); `h`: the spacing, one per axis or one for all."""
    from skimage.measure import marching_cubes

    step = max(1, SLAB_VOXELS // (label.shape[1] * label.shape[2]))
    verts, faces, count = [], [], 0
    for i in range(0, label.shape[0] - 1, step):
        j = min(i + step, label.shape[0] - 1) + 1
        if label[i:j].all() or not label[i:j].any():  # no surface in this slab
            continue
        v, f, _, _ = marching_cubes(label[i:j].astype(np.float32), level=0.5, mask=mask[i:j],
                                    gradient_direction="ascent")
        verts.append(v.astype(np.float64) + [i, 0.0, 0.0])
        faces.append(f + count)
        count += len(v)
    points, index = np.unique(np.vstack(verts), axis=0, return_inverse=True)
    triangles = index.reshape(-1)[np.vstack(faces)]
    return np.asarray(h, dtype=float) * points, triangles


def marching_cubes_surface(path, scale: float = 1.0, spacing=None, closed: bool = False,
                           rotation: np.ndarray | None = None, rounded: tuple[int, ...] = ()) -> tuple[Surface, dict]:
    """Return (the marching-cubes surface of the model in `path`, in its own units; facts about it).

    `spacing` in mm (after `scale`), one for all axes or one per axis; default SPACING_OF_RADIUS × the smallest
    end radius. `closed`: each end closed by a flat face in its crop plane instead of left open there.
    `rotation` (3 × 3): the model is voxelised turned by it, the surface turned back. `rounded`: the ends
    (indices in the model's order) closed inside the image by a half ball of their radius beyond the cap,
    not cropped. Facts: spacing (the largest, and per axis), grid shape, triangles, boundary loops, smallest
    radius, the ends' radii, and per end (in the model's order, in mm) the plane where the label was cropped:
    "crop_faces", (point, outward unit normal), None for a rounded end; with `closed`, the plane of the flat
    face that closes it (halfway between the last voxel layer kept and the first set to 0).
    """
    model = load_model(path, scale=scale)
    smallest = min(o.radius for o in model.openings)
    h = np.broadcast_to(np.asarray(SPACING_OF_RADIUS * smallest if spacing is None else spacing, dtype=float), (3,))
    turn = np.eye(3) if rotation is None else np.asarray(rotation, dtype=float)
    capped = Surface(model.capped.points @ turn.T, model.capped.triangles)
    openings = [dataclasses.replace(o, center=turn @ o.center, normal=turn @ o.normal) for o in model.openings]
    domes = [openings[k] for k in rounded]
    label, origin = voxelise(capped, h, reach=max((o.radius for o in domes), default=0.0))
    for o in domes:  # the half ball beyond the cap: a rounded end inside the image
        x, y, z = np.meshgrid(*(origin[k] + h[k] * np.arange(label.shape[k]) - o.center[k] for k in range(3)),
                              indexing="ij", sparse=True)
        beyond = x * o.normal[0] + y * o.normal[1] + z * o.normal[2] >= 0
        label |= (x ** 2 + y ** 2 + z ** 2 <= o.radius ** 2) & beyond
    cropped = [k for k in range(len(openings)) if k not in rounded]
    mask, planes = open_ends_mask(label, origin, h, [openings[k] for k in cropped])
    if closed:
        label, mask = label & mask, np.ones_like(mask)
    verts, faces = slab_marching_cubes(label, mask, h)
    points = (verts + origin) @ turn / scale
    surface = Surface(points.astype(np.float64), faces.astype(np.int64))
    crop_faces = [None] * len(openings)
    for k, (a, s, plane) in zip(cropped, planes):
        o = openings[k]
        first = np.ceil if s > 0 else np.floor  # the first voxel layer beyond the plane
        face = origin[a] + h[a] * (first((plane - origin[a]) / h[a]) - 0.5 * s)
        point, normal = o.center.copy(), s * np.eye(3)[a]
        point[a] = face
        crop_faces[k] = (turn.T @ point, turn.T @ normal)
    facts = {"spacing_mm": float(h.max()), "voxel_mm": h.tolist(), "smallest_radius_mm": smallest,
             "end_radii_mm": [o.radius for o in model.openings],
             "grid": list(label.shape), "triangles": len(faces), "points": len(points), "ends": len(model.openings),
             "loops": len(boundary_loops(surface.triangles)), "components": triangle_components(faces)[0],
             "crop_faces": crop_faces}
    return surface, facts


def closed_segmentation(path, scale: float, spacing: float, rotation: np.ndarray | None = None):
    """Return (the closed marching-cubes surface of the model in `path` in mm, its facts, the clean model's
    openings in mm): `marching_cubes_surface` with `closed`, the voxels `spacing` × the smallest end radius."""
    clean = load_model(path, scale=scale).openings
    surface, facts = marching_cubes_surface(path, scale=scale, closed=True, rotation=rotation,
                                            spacing=spacing * min(o.radius for o in clean))
    return Surface(surface.points * scale, surface.triangles), facts, clean


def where_the_crop_cuts(opening, face) -> np.ndarray:
    """Return the point where the end's axis (through the clean opening's centre, along its normal: the shared
    ends were cut normal to the vessel) meets the plane (point, normal) of the flat face that closes it."""
    point, normal = face
    return opening.center + ((point - opening.center) @ normal) / (opening.normal @ normal) * opening.normal


HOLE_VOXELS = 1.0
"""A punched hole's radius in voxels (the largest spacing): a drop-out about two voxels across."""


def punch_holes(surface: Surface, count: int, radius: float, keep_off: list | None = None,
                clearance: float = 0.0) -> tuple[Surface, list[tuple[np.ndarray, float]]]:
    """Return (`surface` without the triangles in `count` discs of `radius` in its wall, the discs (centre, radius)).

    Segmentation drop-outs: each disc removes the triangles whose centroid lies in it. The centres are
    vertices at least `clearance` from every rim and from each point of `keep_off` (e.g. the crop faces), the
    first nearest the surface's centroid, each next as far as possible from those before (farthest-point
    sampling): the same surface always gets the same holes."""
    from vascfem.surface.trim import subset

    away = [surface.points[loop] for loop in boundary_loops(surface.triangles)]
    away += [np.reshape(p, (1, 3)) for p in keep_off or []]
    free = np.ones(surface.n_points, dtype=bool)
    for q in away:
        free &= np.linalg.norm(surface.points[:, None] - q[None], axis=2).min(axis=1) >= clearance
    candidates = surface.points[free]
    chosen = [int(np.argmin(np.linalg.norm(candidates - surface.points.mean(axis=0), axis=1)))]
    gap = np.linalg.norm(candidates - candidates[chosen[0]], axis=1)
    while len(chosen) < min(count, len(candidates)):
        chosen.append(int(np.argmax(gap)))
        gap = np.minimum(gap, np.linalg.norm(candidates - candidates[chosen[-1]], axis=1))
    discs = [(candidates[k].copy(), float(radius)) for k in chosen]
    centroid = surface.points[surface.triangles].mean(axis=1)
    keep = np.ones(surface.n_triangles, dtype=bool)
    for centre, rho in discs:
        keep &= np.linalg.norm(centroid - centre, axis=1) > rho
    return subset(surface, keep), discs


CORPUS = {
    # name: (model, voxel spacing in mm per axis, closed (the label padded), rounded ends, holes punched)
    "aorta_ct": ("abdominal_aorta", (0.84, 0.84, 1.0), False, (), 0),
    "aorta_ct_closed": ("abdominal_aorta", (0.84, 0.84, 1.0), True, (), 0),
    "aorta_ct_rounded": ("abdominal_aorta", (0.84, 0.84, 1.0), False, (2,), 0),
    "aorta_ct_holes": ("abdominal_aorta", (0.84, 0.84, 1.0), False, (), 4),
    "aorta_ct_closed_holes": ("abdominal_aorta", (0.84, 0.84, 1.0), True, (), 4),
    "carotid_cta": ("carotid_bifurcation", (0.5, 0.5, 0.625), False, (), 0),
    "carotid_cta_closed": ("carotid_bifurcation", (0.5, 0.5, 0.625), True, (), 0),
    "carotid_cta_rounded": ("carotid_bifurcation", (0.5, 0.5, 0.625), False, (0,), 0),
    "carotid_cta_holes": ("carotid_bifurcation", (0.5, 0.5, 0.625), False, (), 3),
    "ica_mra": ("ica_tube", (0.55, 0.55, 0.8), False, (), 0),
    "ica_mra_closed": ("ica_tube", (0.55, 0.55, 0.8), True, (), 0),
    "ica_mra_holes": ("ica_tube", (0.55, 0.55, 0.8), False, (), 3),
    "aneurysm_mra": ("cerebral_aneurysm", (0.5, 0.5, 0.7), False, (), 0),
    "aneurysm_mra_closed": ("cerebral_aneurysm", (0.5, 0.5, 0.7), True, (), 0),
    "aneurysm_mra_rounded": ("cerebral_aneurysm", (0.5, 0.5, 0.7), False, (2,), 0),
}
"""Issue 28's class: label maps of the shared models at CT / MR voxels (0.5–1 mm, anisotropic) through marching
cubes: open at the image border, closed (the label padded), an end rounded inside the image, small holes
punched. cerebral_arteries is left out: its smallest vessels (radius 0.45 mm) are under two such voxels across."""


def corpus_surface(name: str, data_dir) -> tuple[Surface, dict]:
    """Return (the surface of corpus case `name` in mm, its facts: `marching_cubes_surface`'s, with "model",
    "scale_to_mm" 1, "holes" (the discs punched) and "hole_loops" (their loops' indices, for `--fill-hole`))
    for the shared model files in `data_dir` (read in place)."""
    import json
    from pathlib import Path

    model, voxel, closed, rounded, holes = CORPUS[name]
    entry = next(m for m in json.loads((Path(data_dir) / "manifest.json").read_text())["models"] if m["id"] == model)
    scale = float(entry["scale_to_mm"])
    surface, facts = marching_cubes_surface(Path(data_dir) / entry["surfaces"][0]["file"], scale=scale, spacing=voxel,
                                            closed=closed, rounded=rounded)
    surface = Surface(surface.points * scale, surface.triangles)
    crops = [scale * face[0] for face in facts["crop_faces"] if face is not None]
    discs = []
    if holes:
        surface, discs = punch_holes(surface, holes, HOLE_VOXELS * facts["spacing_mm"], keep_off=crops,
                                     clearance=2 * max(facts["end_radii_mm"]))
    facts.update(model=model, scale_to_mm=1.0, holes=discs, hole_loops=hole_loops(surface, discs), closed=closed,
                 rounded=list(rounded), loops=len(boundary_loops(surface.triangles)))
    return surface, facts


def hole_loops(surface: Surface, discs) -> list[int]:
    """Return the indices (in `vascfem info`'s loop order, as `--fill-hole K` takes them) of the boundary loops
    nearest the centres of the punched `discs`."""
    from vascfem.surface.openings import loop_order

    if not discs:
        return []
    rims = boundary_loops(surface.triangles)
    rims = [rims[i] for i in loop_order(surface.points, rims)]
    centres = np.array([surface.points[rim].mean(axis=0) for rim in rims])
    return sorted({int(np.argmin(np.linalg.norm(centres - c, axis=1))) for c, _ in discs})


SLICER_ITERATIONS = 20
"""3D Slicer's windowed-sinc iterations for a closed-surface export (vtkBinaryLabelmapToClosedSurfaceConversionRule)."""


def slicer_export(surface: Surface, smoothing: float = 0.5, decimation: float = 0.0) -> Surface:
    """Return a closed marching-cubes surface post-processed as 3D Slicer exports a segment's closed surface
    (vtkBinaryLabelmapToClosedSurfaceConversionRule, the same VTK filters with Slicer's settings): first,
    when `decimation` > 0, vtkDecimatePro removes that fraction of the triangles (feature angle 60°, no
    splitting, topology kept, maximum error 1); then vtkWindowedSincPolyDataFilter smooths it, SLICER_ITERATIONS
    iterations with pass band 10^(−4 × smoothing) (Slicer's default smoothing factor 0.5: 0.01), boundary and
    feature-edge smoothing off, coordinates normalised. The staircase goes, and the crop faces' sharp
    shoulders round off: no flat face bounded by a crease is left at the ends."""
    from vtkmodules.vtkFiltersCore import vtkDecimatePro, vtkWindowedSincPolyDataFilter

    poly = to_vtk(surface)
    if decimation > 0:
        decimate = vtkDecimatePro()
        decimate.SetInputData(poly)
        decimate.SetFeatureAngle(60)
        decimate.SplittingOff()
        decimate.PreserveTopologyOn()
        decimate.SetMaximumError(1)
        decimate.SetTargetReduction(decimation)
        decimate.Update()
        poly = decimate.GetOutput()
    smooth = vtkWindowedSincPolyDataFilter()
    smooth.SetInputData(poly)
    smooth.SetNumberOfIterations(SLICER_ITERATIONS)
    smooth.SetPassBand(10.0 ** (-4.0 * smoothing))
    smooth.BoundarySmoothingOff()
    smooth.FeatureEdgeSmoothingOff()
    smooth.NonManifoldSmoothingOn()
    smooth.NormalizeCoordinatesOn()
    smooth.Update()
    return from_vtk(smooth.GetOutput())
