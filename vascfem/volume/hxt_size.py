"""HXT's size field in its child: the size grid (`vascfem.volume.hxt.size_grid`) evaluated as Gmsh's
"PostView" field evaluates it, bit for bit, by a compiled C callback (`gmshModelMeshSetSizeCallback`).

HXT asks the size at every point it may insert (one per unrefined tet and round: 920 627 times on
cerebral_arteries' defaults). The PostView field over the grid as list data (one hexahedron per
cell) answered each through Gmsh's octree of 50 000 hexahedra, its search solving the hexahedron's
Newton inversion once to test the cell and once more to interpolate: 1.2-1.5 of HXT's 3.0-3.8 CPU s
there; at R_el 0.1 (13.4 M tets, one thread) HXT took 94.6 CPU s with it and 61.9 with this callback,
the same mesh (load 7). This callback finds the cell by index and runs the one inversion and
interpolation in Gmsh's own operation order (`element::xyz2uvw`, `hexahedron::getShapeFunction`,
`inv3x3`, Gmsh 4.15 src/post): the same bits, so the same mesh.

Which cell, as Gmsh's search picks it: the cell whose closed box holds the point (the octree tests
bounding boxes exactly and the reference element with a 1e-6 tolerance, so only the box counts); a
point on the common face of two cells (a coordinate equal to a grid line's) takes the cell of the
previous point when that holds it (Gmsh's search tries its previous element first), else the one the
index arithmetic lands on, where Gmsh's choice follows its octree's buckets (the two values agree to
rounding). A point
outside the grid (none: the grid covers the surface's bounding box) is moved onto it, where Gmsh takes
the value at the nearest grid node. `events` counts both cases.

A `numba.cfunc`, not a `vascfem.base.jit.kernel`: Gmsh calls it as a C function pointer, from its
OpenMP threads too (it holds no Python object; its previous cell is shared, and a cell read while
another thread writes it is tested before it is used). On several threads the previous point may be
another thread's, so a point exactly on a face between two cells may take either cell's value (equal to
rounding; `events` counts such points): the one place where the thread timing reaches the sizes. Cached on disk like the kernels. Its price is
numba in the child: importing numba and loading the cached callback took 0.85 CPU s (the child's
preload, `vascfem.volume.hxt.start_child`, run beside the caller's earlier work), against the
evaluations' 1.2-1.5 CPU s on cerebral_arteries, 0.4-0.6 s on the small shared models (a wash there).
"""

from __future__ import annotations

import ctypes

import numba
import numpy as np
from numba import types

HEADER = 8
"""Leading float64 slots of the packed grid: its node counts nx, ny, nz, the previous point's cell
(i, j, k; -1 before the first) and the `events` (points on a face between cells away from the previous
one; points outside the grid)."""


def packed(axes: list[np.ndarray], values: np.ndarray) -> np.ndarray:
    """Return the grid as the callback reads it: the HEADER, the three axes, then the node values in
    C order (shape (len(axes[0]), len(axes[1]), len(axes[2])))."""
    head = np.array([*(len(a) for a in axes), -1, -1, -1, 0, 0], dtype=np.float64)
    return np.concatenate([head, *(np.asarray(a, dtype=np.float64) for a in axes),
                           np.asarray(values, dtype=np.float64).ravel()])


def events(grid: np.ndarray) -> tuple[int, int]:
    """Return (points on a face between two cells not taken from the previous point, points outside the
    grid) evaluated so far on this packed grid."""
    return int(grid[6]), int(grid[7])


def use(gmsh, grid: np.ndarray) -> None:
    """Make `grid` (`packed`; kept alive by the caller while Gmsh meshes) the size of the current model:
    Gmsh's size at a point becomes the smaller of its other sizes and the grid's."""
    ierr = ctypes.c_int()
    gmsh.lib.gmshModelMeshSetSizeCallback(ctypes.c_void_p(grid_size.address), ctypes.c_void_p(grid.ctypes.data),
                                          ctypes.byref(ierr))
    if ierr.value != 0:
        raise RuntimeError(gmsh.logger.getLastError())


@numba.njit(inline="always")
def _cell(axis, n, x):
    """The cell i of the sorted axis (n nodes) with axis[i] <= x <= axis[i + 1], x on the axis."""
    i = min(max(int((x - axis[0]) / (axis[1] - axis[0])), 0), n - 2)
    while i > 0 and x < axis[i]:
        i -= 1
    while i < n - 2 and x > axis[i + 1]:
        i += 1
    return i


CORNER = np.array([(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0), (0, 0, 1), (1, 0, 1), (1, 1, 1), (0, 1, 1)])
"""Corner offsets of a grid cell in Gmsh's hexahedron order."""
SIGN = 2.0 * CORNER - 1.0
"""The corners' reference coordinates (±1): shape function k is (1 ± u)(1 ± v)(1 ± w)/8."""


@numba.cfunc(types.float64(types.int32, types.int32, types.float64, types.float64, types.float64, types.float64,
                           types.voidptr), cache=True, error_model="numpy")
def grid_size(dim, tag, x, y, z, lc, data):
    """Gmsh's size callback: the smaller of `lc` and the grid's trilinear value at (x, y, z) (module docstring)."""
    head = numba.carray(data, (HEADER,), dtype=np.float64)
    nx, ny, nz = int(head[0]), int(head[1]), int(head[2])
    grid = numba.carray(data, (HEADER + nx + ny + nz + nx * ny * nz,), dtype=np.float64)
    ax, ay = grid[HEADER:HEADER + nx], grid[HEADER + nx:HEADER + nx + ny]
    az, values = grid[HEADER + nx + ny:HEADER + nx + ny + nz], grid[HEADER + nx + ny + nz:]
    if x < ax[0] or x > ax[nx - 1] or y < ay[0] or y > ay[ny - 1] or z < az[0] or z > az[nz - 1]:
        head[7] += 1
        x, y, z = min(max(x, ax[0]), ax[nx - 1]), min(max(y, ay[0]), ay[ny - 1]), min(max(z, az[0]), az[nz - 1])
    i, j, k = int(head[3]), int(head[4]), int(head[5])
    if not (i >= 0 and ax[i] <= x <= ax[i + 1] and ay[j] <= y <= ay[j + 1] and az[k] <= z <= az[k + 1]):
        i, j, k = _cell(ax, nx, x), _cell(ay, ny, y), _cell(az, nz, z)
        if (x == ax[i] and i > 0) or (x == ax[i + 1] and i < nx - 2) or (y == ay[j] and j > 0) \
                or (y == ay[j + 1] and j < ny - 2) or (z == az[k] and k > 0) or (z == az[k + 1] and k < nz - 2):
            head[6] += 1
        head[3], head[4], head[5] = i, j, k
    # Newton from the cell's centre, as element::xyz2uvw: the Jacobian and the point at (u, v, w), then
    # (u, v, w) += inverse × (point − x(u, v, w)), until the step is at most 1e-6 (at most 19 steps)
    u = v = w = 0.0
    step, count = 1.0, 1
    while step > 1e-6 and count < 20:
        j00 = j01 = j02 = j10 = j11 = j12 = j20 = j21 = j22 = 0.0
        xn = yn = zn = 0.0
        for c in range(8):
            cx, cy, cz = ax[i + CORNER[c, 0]], ay[j + CORNER[c, 1]], az[k + CORNER[c, 2]]
            su, sv, sw = SIGN[c, 0], SIGN[c, 1], SIGN[c, 2]
            g0 = su * 0.125 * (1. + sv * v) * (1. + sw * w)
            g1 = sv * 0.125 * (1. + su * u) * (1. + sw * w)
            g2 = sw * 0.125 * (1. + su * u) * (1. + sv * v)
            j00 += cx * g0
            j01 += cy * g0
            j02 += cz * g0
            j10 += cx * g1
            j11 += cy * g1
            j12 += cz * g1
            j20 += cx * g2
            j21 += cy * g2
            j22 += cz * g2
        if j00 * j11 * j22 + j02 * j10 * j21 + j01 * j12 * j20 - j02 * j11 * j20 - j00 * j12 * j21 \
                - j01 * j10 * j22 == 0.0:
            break
        for c in range(8):
            s = (1. + SIGN[c, 0] * u) * (1. + SIGN[c, 1] * v) * (1. + SIGN[c, 2] * w) * 0.125
            xn += ax[i + CORNER[c, 0]] * s
            yn += ay[j + CORNER[c, 1]] * s
            zn += az[k + CORNER[c, 2]] * s
        det = j00 * (j11 * j22 - j12 * j21) - j01 * (j10 * j22 - j12 * j20) + j02 * (j10 * j21 - j11 * j20)
        ud = 1. / det if det != 0.0 else 0.0
        i00, i10, i20 = (j11 * j22 - j12 * j21) * ud, -(j10 * j22 - j12 * j20) * ud, (j10 * j21 - j11 * j20) * ud
        i01, i11, i21 = -(j01 * j22 - j02 * j21) * ud, (j00 * j22 - j02 * j20) * ud, -(j00 * j21 - j01 * j20) * ud
        i02, i12, i22 = (j01 * j12 - j02 * j11) * ud, -(j00 * j12 - j02 * j10) * ud, (j00 * j11 - j01 * j10) * ud
        un = u + i00 * (x - xn) + i10 * (y - yn) + i20 * (z - zn)
        vn = v + i01 * (x - xn) + i11 * (y - yn) + i21 * (z - zn)
        wn = w + i02 * (x - xn) + i12 * (y - yn) + i22 * (z - zn)
        step = np.sqrt((un - u) * (un - u) + (vn - v) * (vn - v) + (wn - w) * (wn - w))
        u, v, w = un, vn, wn
        count += 1
    value = 0.0
    for c in range(8):
        s = (1. + SIGN[c, 0] * u) * (1. + SIGN[c, 1] * v) * (1. + SIGN[c, 2] * w) * 0.125
        value += values[((i + CORNER[c, 0]) * ny + j + CORNER[c, 1]) * nz + k + CORNER[c, 2]] * s
    return min(lc, value)
