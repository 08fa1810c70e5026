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


def voxelise(surface: Surface, spacing: float, pad: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Return (label (nx, ny, nz) bool, True inside the closed surface; origin of voxel (0, 0, 0))."""
    from vtkmodules.util.numpy_support import vtk_to_numpy
    from vtkmodules.vtkCommonDataModel import vtkImageData
    from vtkmodules.vtkImagingStencil import vtkImageStencil, vtkPolyDataToImageStencil

    lo = surface.points.min(axis=0) - pad * spacing
    dims = np.ceil((surface.points.max(axis=0) + pad * spacing - lo) / spacing).astype(int) + 1
    poly = to_vtk(surface)
    image = vtkImageData()
    image.SetDimensions(*dims.tolist())
    image.SetSpacing(spacing, spacing, spacing)
    image.SetOrigin(*lo.tolist())
    image.AllocateScalars(3, 1)  # VTK_UNSIGNED_CHAR
    image.GetPointData().GetScalars().Fill(1)
    stencil = vtkPolyDataToImageStencil()
    stencil.SetInputData(poly)
    stencil.SetOutputOrigin(*lo.tolist())
    stencil.SetOutputSpacing(spacing, spacing, spacing)
    stencil.SetOutputWholeExtent(0, dims[0] - 1, 0, dims[1] - 1, 0, dims[2] - 1)
    apply = vtkImageStencil()
    apply.SetInputData(image)
    apply.SetStencilConnection(stencil.GetOutputPort())
    apply.ReverseStencilOff()
    apply.SetBackgroundValue(0)
    apply.Update()
    label = vtk_to_numpy(apply.GetOutput().GetPointData().GetScalars()).reshape(dims[::-1]).transpose(2, 1, 0)
    return label.astype(bool), lo


def open_ends_mask(label: np.ndarray, origin: np.ndarray, spacing: float,
                   openings) -> tuple[np.ndarray, list[tuple[int, float, float]]]:
    """Return (the marching-cubes mask (True: cube computed) that cuts every end a little inside its cap,
    the crop plane of each end: (axis a, sign s, coordinate)).

    An end with outward normal n is cut by a plane normal to an axis a (sign s = sign n_a), CROP_MARGIN
    voxels inside the farthest reach of its cap disc along a, at c_a - s·(r·√(1 - n_a²) + margin):
    the cubes beyond it within a ball around the end are not computed, so the surface stops in that
    plane as it does at the border of an image. The axis is the one closest to n for which the
    vessel beyond the plane stays inside the ball (a tortuous vessel may run along the plane behind
    its end). One box crop of the whole array would cut every end too, but also the parts of a
    tortuous vessel that reach past an end: most of the ICA siphon."""
    mask = np.ones(label.shape, dtype=bool)
    planes = []
    grid = [origin[k] + spacing * np.arange(label.shape[k]) for k in range(3)]
    for o in openings:
        for a in np.argsort(-np.abs(o.normal)):
            s = np.sign(o.normal[a])
            reach = o.radius * np.sqrt(max(0.0, 1 - o.normal[a] ** 2)) + CROP_MARGIN * spacing
            plane = o.center[a] - s * reach
            ball = (reach + o.radius) / abs(o.normal[a]) + 3 * spacing
            near = [np.abs(g - o.center[k]) <= ball + 2 * spacing for k, g in enumerate(grid)]
            near[a] &= s * (grid[a] - plane) >= 0
            box = np.ix_(*near)
            x, y, z = np.meshgrid(*(g[n] for g, n in zip(grid, near)), indexing="ij", sparse=True)
            distance = np.sqrt((x - o.center[0]) ** 2 + (y - o.center[1]) ** 2 + (z - o.center[2]) ** 2)
            if not (label[box] & (distance > ball - 2 * spacing) & (distance <= ball)).any():
                mask[box] &= distance > ball
                planes.append((int(a), float(s), float(plane)))
                break
        else:
            raise ValueError(f"no axis plane cuts the end at {np.round(o.center, 3).tolist()} alone")
    return mask, planes


def slab_marching_cubes(label: np.ndarray, mask: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Return (vertices from voxel (0, 0, 0), triangles) of scikit-image's marching cubes of `label` at 0.5,
    run on slabs along the first axis that share one voxel layer: a vertex on a shared layer comes from
    the same two voxel values in both slabs, so it is welded by its exact coordinates (in voxel units, where
    the slab offset is an exact integer)."""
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
    return h * points, triangles


def marching_cubes_surface(path, scale: float = 1.0, spacing: float | None = None, closed: bool = False,
                           rotation: np.ndarray | None = None) -> tuple[Surface, dict]:
    """Return (the marching-cubes surface of the model in `path`, in its own units; facts about it).

    `spacing` in mm (after `scale`); default SPACING_OF_RADIUS × the smallest end radius. `closed`: each end
    closed by a flat face in its crop plane instead of left open there. `rotation` (3 × 3): the model is
    voxelised turned by it, the surface turned back. Facts: spacing, grid shape, triangles, boundary loops,
    smallest radius, and per end (in the model's order, in mm) the plane where the label was cropped:
    "crop_faces", (point, outward unit normal); with `closed`, the plane of the flat face that closes it
    (halfway between the last voxel layer kept and the first set to 0).
    """
    model = load_model(path, scale=scale)
    smallest = min(o.radius for o in model.openings)
    h = SPACING_OF_RADIUS * smallest if spacing is None else spacing
    turn = np.eye(3) if rotation is None else np.asarray(rotation, dtype=float)
    capped = Surface(model.capped.points @ turn.T, model.capped.triangles)
    openings = [dataclasses.replace(o, center=turn @ o.center, normal=turn @ o.normal) for o in model.openings]
    label, origin = voxelise(capped, h)
    mask, planes = open_ends_mask(label, origin, h, openings)
    if closed:
        label, mask = label & mask, np.ones_like(mask)
    verts, faces = slab_marching_cubes(label, mask, h)
    points = (verts + origin) @ turn / scale
    surface = Surface(points.astype(np.float64), faces.astype(np.int64))
    crop_faces = []
    for o, (a, s, plane) in zip(openings, planes):
        first = np.ceil if s > 0 else np.floor  # the first voxel layer beyond the plane
        face = origin[a] + h * (first((plane - origin[a]) / h) - 0.5 * s)
        point, normal = o.center.copy(), s * np.eye(3)[a]
        point[a] = face
        crop_faces.append((turn.T @ point, turn.T @ normal))
    facts = {"spacing_mm": h, "smallest_radius_mm": smallest, "grid": list(label.shape),
             "triangles": len(faces), "points": len(points), "ends": len(model.openings),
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
