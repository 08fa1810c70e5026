"""Measures of straight cells and the faces of a cell mesh: volumes, det J bounds of linear wedges,
tet radius ratio and dihedral angles, prism shape, and the boundary faces read off the cells.

The volume stage checks its linear mesh with them and the verification suites report them; a
quadratic cell is measured on its corner vertices here (its curved map is `vascfem.highorder`'s).
"""

from __future__ import annotations

import numba
import numpy as np

from vascfem.elements import BOUNDARY_FACES, EDGES, FACES, LINEAR, N_CORNERS
from vascfem.geometry.topology import frobenius_aspect_ratio, index_dtype
from vascfem.base.jit import kernel
from vascfem.geometry.parallel import ranges, run_parts, run_ranges
from vascfem.model import CellBlock

TET_FACES = np.array([(1, 2, 3), (0, 3, 2), (0, 1, 3), (0, 2, 1)])
"""Face k is opposite vertex k, oriented outward for a positive tet."""


WEDGE_CORNERS = np.array([(0, 1, 2, 3), (1, 2, 0, 4), (2, 0, 1, 5), (3, 5, 4, 0), (4, 3, 5, 1), (5, 4, 3, 2)])
"""Corner c, its two neighbours in its triangle and its neighbour across the layer, ordered so that
det[x_a - x_c, x_b - x_c, x_d - x_c] > 0 for a valid wedge (Gmsh orientation)."""


IDEAL_WEDGE_CORNER = np.sqrt(3.0) / 2.0
"""Corner scaled Jacobian of a right prism over an equilateral triangle: sin 60°."""


def _tet_vectors(points: np.ndarray, tets: np.ndarray):
    x = points[tets[:, :4]]
    return x, x[:, 1] - x[:, 0], x[:, 2] - x[:, 0], x[:, 3] - x[:, 0]


def tet_face_normals(points: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """Return (n, 4, 3) outward area normals of the faces opposite each vertex, |n| = 2·area."""
    f = points[tets[:, :4]][:, TET_FACES]
    return np.cross(f[:, :, 1] - f[:, :, 0], f[:, :, 2] - f[:, :, 0])


def tet_radius_ratio(points: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """Return ρ = 3·r_in / R per tet, r_in = 3V/S, R = |a²(b×c) + b²(c×a) + c²(a×b)| / (12|V|).

    1 for the regular tet, signed like V (negative when inverted); equals Gmsh's "gamma".
    """
    _, a, b, c = _tet_vectors(points, tets)
    six_v = np.einsum("ij,ij->i", a, np.cross(b, c))
    area = 0.5 * np.linalg.norm(tet_face_normals(points, tets), axis=2).sum(axis=1)
    lift = (
        (a * a).sum(1)[:, None] * np.cross(b, c)
        + (b * b).sum(1)[:, None] * np.cross(c, a)
        + (c * c).sum(1)[:, None] * np.cross(a, b)
    )
    with np.errstate(divide="ignore", invalid="ignore"):
        r_in = 0.5 * six_v / area
        r_out = np.linalg.norm(lift, axis=1) / (2.0 * np.abs(six_v))
        return np.where(six_v != 0, 3.0 * r_in / r_out, 0.0)


def tet_dihedral_angles(points: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """Return (n, 6) dihedral angles in degrees at the edges EDGES["tetra"]: π − ∠(n_k, n_l).

    n_k, n_l are the outward normals of the two faces meeting at edge (i, j), the faces opposite
    the other two vertices k, l. The regular tet has arccos(1/3) ≈ 70.53° at every edge.
    One compiled pass over the tets: numpy's version made ~550 B of temporaries per tet and took
    3.4 of the 17 CPU s of the volume checks at R_el 0.15.
    """
    return _dihedral_angles(np.ascontiguousarray(points, dtype=np.float64), np.ascontiguousarray(tets[:, :4]),
                            TET_FACES, TET_EDGE_OTHERS, False, np.empty(0))


def tet_min_dihedral_angles(points: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """Return per tet its least dihedral angle in degrees, the row minima of `tet_dihedral_angles`
    (the same values), without the (n, 6) table."""
    return _dihedral_angles(np.ascontiguousarray(points, dtype=np.float64), np.ascontiguousarray(tets[:, :4]),
                            TET_FACES, TET_EDGE_OTHERS, True, np.empty(0))[:, 0]


def tet_volumes_and_min_dihedral_angles(points: np.ndarray, tets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return (`tet_volumes`, `tet_min_dihedral_angles`) of the tets, the same values, from one pass
    that reads each tet's corners once (R_el 0.1 on cerebral_arteries: one 13.4 M-tet gather less)."""
    volumes = np.empty(len(tets))
    least = _dihedral_angles(np.ascontiguousarray(points, dtype=np.float64), np.ascontiguousarray(tets[:, :4]),
                             TET_FACES, TET_EDGE_OTHERS, True, volumes)[:, 0]
    return volumes, least


TET_EDGE_OTHERS = np.array([sorted({0, 1, 2, 3} - {int(i), int(j)}) for i, j in EDGES["tetra"]])
"""Per edge of EDGES["tetra"] the other two vertices (whose opposite faces meet at the edge)."""


@kernel(parallel=True)
def _dihedral_angles(points, tets, faces, other, least, volumes):
    """Dihedral angles per tet (all, or the least); with len(volumes) == len(tets) also the signed
    volumes, in `_tet_volumes`' order of operations (the same bits)."""
    out = np.empty((len(tets), 1 if least else len(other)))
    with_volumes = len(volumes) == len(tets)
    block = 4096  # tets per parallel task, each task with its own normals
    for first in numba.prange((len(tets) + block - 1) // block):
        normal = np.empty((4, 3))
        for t in range(first * block, min(len(tets), (first + 1) * block)):
            if with_volumes:
                volumes[t] = _tet_volume(points, tets, t)
            for f in range(4):
                a, b, c = tets[t, faces[f, 0]], tets[t, faces[f, 1]], tets[t, faces[f, 2]]
                u0, u1, u2 = points[b, 0] - points[a, 0], points[b, 1] - points[a, 1], points[b, 2] - points[a, 2]
                v0, v1, v2 = points[c, 0] - points[a, 0], points[c, 1] - points[a, 1], points[c, 2] - points[a, 2]
                n0, n1, n2 = u1 * v2 - u2 * v1, u2 * v0 - u0 * v2, u0 * v1 - u1 * v0
                length = np.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
                normal[f, 0], normal[f, 1], normal[f, 2] = n0 / length, n1 / length, n2 / length
            low = np.inf
            for e in range(len(other)):
                k, m = other[e, 0], other[e, 1]
                cos = min(1.0, max(-1.0, normal[k, 0] * normal[m, 0] + normal[k, 1] * normal[m, 1]
                                   + normal[k, 2] * normal[m, 2]))
                if least:
                    low = min(low, cos)
                else:
                    out[t, e] = np.degrees(np.pi - np.arccos(cos))
            if least:  # the angle grows with the cosine (arccos is monotone): one arccos, the same value
                out[t, 0] = np.degrees(np.pi - np.arccos(low))
    return out


def wedge_corner_scaled_jacobian(points: np.ndarray, wedges: np.ndarray) -> np.ndarray:
    """Return (n, 6) det[e_a, e_b, e_d] / (|e_a||e_b||e_d|) / sin 60° at each corner (1 for a right
    prism over an equilateral triangle, negative where the corner is inverted)."""
    x = points[wedges[:, :6]][:, WEDGE_CORNERS]
    e = x[:, :, 1:] - x[:, :, :1]
    det = np.einsum("ncj,ncj->nc", e[:, :, 0], np.cross(e[:, :, 1], e[:, :, 2]))
    norm = np.linalg.norm(e, axis=3).prod(axis=2)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(norm > 0, det / norm, 0.0) / IDEAL_WEDGE_CORNER


def wedge_shape(points: np.ndarray, wedges: np.ndarray) -> np.ndarray:
    """Return q = min(corner scaled Jacobians, 1/f(bottom triangle), 1/f(top triangle)) per wedge.

    1 for a right prism over an equilateral triangle whatever its height (thin boundary-layer
    prisms are not penalised for being thin); a prism whose top is sheared by s over height h
    has q = h / √(h² + s²); q < 0 when a corner is inverted.
    """
    w = wedges[:, :6]
    corner = wedge_corner_scaled_jacobian(points, w).min(axis=1)
    f = np.maximum(frobenius_aspect_ratio(points, w[:, :3]), frobenius_aspect_ratio(points, w[:, 3:6]))
    return np.minimum(corner, 1.0 / f)


def tet_volumes(points: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """Return the signed volumes det[x1 - x0, x2 - x0, x3 - x0] / 6 of the corner tets.

    Compiled, with numpy's order of operations ((a × b) · c summed left to right), in threads over
    ranges of tets: the (n, 4, 3) gather and its differences took 1.2 CPU s per call on the 3.7 M
    tets of R_el 0.15."""
    return per_cell(_tet_volumes, points, tets[:, :4])


@kernel(nogil=True)
def _tet_volumes(points, tets, out):
    for t in range(len(tets)):
        out[t] = _tet_volume(points, tets, t)


@kernel(inline="always")
def _tet_volume(points, tets, t):
    """Signed volume of tet t: ((a × b) · c) / 6, a, b, c its edges from its first corner."""
    i, j, k, m = tets[t, 0], tets[t, 1], tets[t, 2], tets[t, 3]
    a0, a1, a2 = points[j, 0] - points[i, 0], points[j, 1] - points[i, 1], points[j, 2] - points[i, 2]
    b0, b1, b2 = points[k, 0] - points[i, 0], points[k, 1] - points[i, 1], points[k, 2] - points[i, 2]
    c0, c1, c2 = points[m, 0] - points[i, 0], points[m, 1] - points[i, 1], points[m, 2] - points[i, 2]
    return ((a1 * b2 - a2 * b1) * c0 + (a2 * b0 - a0 * b2) * c1 + (a0 * b1 - a1 * b0) * c2) / 6.0


def wedge_volumes(points: np.ndarray, wedges: np.ndarray) -> np.ndarray:
    """Return the exact volumes of linear wedges: ∫ det J, Simpson in ζ, centroid in the triangle."""
    return wedge_volumes_from_jacobians(wedge_edge_jacobians(points, wedges))


def wedge_volumes_from_jacobians(f: np.ndarray) -> np.ndarray:
    """Return wedge volumes from det J at ζ ∈ {0, ½, 1} on the three vertical edges (w, 3, 3)."""
    f = f.mean(axis=2)
    return 0.5 * (f[:, 0] + 4 * f[:, 1] + f[:, 2]) / 6.0


def wedge_jacobian_lower_bound(points: np.ndarray, wedges: np.ndarray) -> np.ndarray:
    """Return a certified lower bound of det J per linear wedge (Gmsh order, ζ from bottom to top).

    det J is linear in the triangle coordinates and quadratic in ζ, so its minimum over the
    wedge is the minimum over the three vertical edges, bounded by the Bézier coefficients
    f(0), 2f(½) − (f(0) + f(1))/2, f(1) of each edge's quadratic. Compiled, in threads over ranges
    of wedges, with the operations of `wedge_edge_jacobians` and `bezier_lower_bound` in their order
    (the same bits): numpy's passes made ~600 bytes of temporaries per wedge.
    """
    return per_cell(_wedge_lower_bounds, points, wedges[:, :6])


def per_cell(compiled, points: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Return one value per cell from `compiled(points, cells, out)` (a nogil kernel), run in threads over
    ranges of cells."""
    points, cells = np.ascontiguousarray(points, dtype=np.float64), np.ascontiguousarray(cells)
    out = np.empty(len(cells))
    run_ranges(lambda lo, hi: compiled(points, cells[lo:hi], out[lo:hi]), len(cells))
    return out


@kernel(nogil=True)
def _wedge_lower_bounds(points, wedges, out):
    x = np.empty((6, 3))
    f = np.empty((3, 3))
    for w in range(len(wedges)):
        for c in range(6):
            for j in range(3):
                x[c, j] = points[wedges[w, c], j]
        for i in range(3):
            z = 0.5 * i
            u0 = (1 - z) * (x[1, 0] - x[0, 0]) + z * (x[4, 0] - x[3, 0])
            u1 = (1 - z) * (x[1, 1] - x[0, 1]) + z * (x[4, 1] - x[3, 1])
            u2 = (1 - z) * (x[1, 2] - x[0, 2]) + z * (x[4, 2] - x[3, 2])
            v0 = (1 - z) * (x[2, 0] - x[0, 0]) + z * (x[5, 0] - x[3, 0])
            v1 = (1 - z) * (x[2, 1] - x[0, 1]) + z * (x[5, 1] - x[3, 1])
            v2 = (1 - z) * (x[2, 2] - x[0, 2]) + z * (x[5, 2] - x[3, 2])
            n0, n1, n2 = u1 * v2 - u2 * v1, u2 * v0 - u0 * v2, u0 * v1 - u1 * v0
            for k in range(3):  # in einsum's order (numpy 2.4: terms 0 and 2 first)
                f[i, k] = n0 * (x[3 + k, 0] - x[k, 0]) + n2 * (x[3 + k, 2] - x[k, 2]) + n1 * (x[3 + k, 1] - x[k, 1])
        low, nan = np.inf, False
        for k in range(3):
            for b in (f[0, k], 2 * f[1, k] - 0.5 * (f[0, k] + f[2, k]), f[2, k]):
                nan = nan or b != b
                low = min(low, b)
        out[w] = np.nan if nan else low  # numpy's min: NaN wins


def bezier_lower_bound(f: np.ndarray) -> np.ndarray:
    """Return per wedge min over the edges of the Bézier coefficients of det J from its values
    f (w, ζ ∈ {0, ½, 1}, 3 edges)."""
    return np.stack([f[:, 0], 2 * f[:, 1] - 0.5 * (f[:, 0] + f[:, 2]), f[:, 2]], axis=1).min(axis=(1, 2))


def wedge_edge_jacobians(points: np.ndarray, wedges: np.ndarray) -> np.ndarray:
    """Return det J (w, 3 ζ ∈ {0, ½, 1}, 3 vertical edges) per linear wedge."""
    p = points[wedges]
    a0, b0 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    a1, b1 = p[:, 4] - p[:, 3], p[:, 5] - p[:, 3]
    vertical = p[:, 3:] - p[:, :3]
    out = np.empty((len(wedges), 3, 3))
    for i, z in enumerate((0.0, 0.5, 1.0)):
        n = np.cross((1 - z) * a0 + z * a1, (1 - z) * b0 + z * b1)
        out[:, i] = np.einsum("wj,wkj->wk", n, vertical)
    return out


def face_node_table(cell_type: str) -> list[tuple[str, np.ndarray]]:
    """Return, per face of the cell, (face type, the cell's local node ids in the face's order).

    Linear faces list the corners; quadratic ones add the edge nodes in the face's EDGES order and,
    for quads, the face node.
    """
    linear = LINEAR.get(cell_type, cell_type)
    quadratic = cell_type != linear
    n_corner, edges = N_CORNERS[linear], [set(e) for e in EDGES[linear].tolist()]
    quad_faces = [set(f) for f in FACES.get(linear, np.zeros((0, 4))).tolist()]
    table = []
    for face_type, corners in BOUNDARY_FACES[linear]:
        nodes = list(corners)
        if quadratic:
            nodes += [n_corner + edges.index({corners[i], corners[j]}) for i, j in EDGES[face_type].tolist()]
            if face_type == "quad":
                nodes.append(n_corner + len(edges) + quad_faces.index(set(corners)))
        table.append(("triangle6" if quadratic and face_type == "triangle" else
                      "quad9" if quadratic else face_type, np.array(nodes)))
    return table


def boundary_faces(cells: list[CellBlock]) -> tuple[dict[str, np.ndarray], int]:
    """Return ({face type: the faces that belong to one cell only, outward, all their nodes in
    `face_node_table` order}, the number of faces shared by more than two cells).

    Faces are listed face by face of the table, each over every cell of a block; a face is
    identified by its set of corners (`face_counts`), and only the boundary faces' full node
    lists are gathered."""
    candidates: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    for block in cells:
        for face_type, local in face_node_table(block.type):
            candidates.setdefault(face_type, []).append((block.data, local))
    out, over = {}, 0
    for face_type, faces in candidates.items():
        n_corners = 3 if face_type.startswith("tri") else 4
        count = face_counts([(data, local[:n_corners]) for data, local in faces])
        over += int((count > 2).sum())
        once = np.split(count == 1, np.cumsum([len(data) for data, _ in faces])[:-1])
        del count
        out[face_type] = np.concatenate([data[sel][:, local] for (data, local), sel in zip(faces, once)])
    return out, over


def face_counts(faces: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """Return per face instance (face by face of `faces`, each (cell table, k local corners), over every
    cell of its table) how many instances have the same corner set, capped at 255.

    The instances are bucketed by their smallest corner (CSR: an int32 instance id and an int64 key
    c1·n + c2 of the next two corners each, plus the fourth for quads) and compared within their
    bucket (~40 comparisons per instance on a tet mesh): 13 bytes per instance, where sorting
    the (instances, k) int64 keys took about 45 (2.6 GB more at R_el 0.1), in the same time.
    The bucketing runs in threads over ranges of cells, each with its own bucket sizes (4 bytes per
    vertex and range) and so its own slots in every bucket: a count does not depend on the order in
    its bucket, so it is the same whatever the split (R_el 0.1: 5.4 s on one core before)."""
    tables: list[np.ndarray] = []
    rows: list[list[int]] = []  # per table, its entries of `faces`
    for e, (data, _) in enumerate(faces):
        at = next((i for i, t in enumerate(tables) if t is data), None)
        if at is None:
            tables.append(data)
            rows.append([])
            at = len(tables) - 1
        rows[at].append(e)
    local = np.array([np.asarray(c, dtype=np.int64) for _, c in faces]).reshape(len(faces), -1)
    start = np.concatenate([[0], np.cumsum([len(data) for data, _ in faces])]).astype(np.int64)
    n, n_vertices = int(start[-1]), max((int(t.max()) + 1 for t in tables if t.size), default=0)
    dtype = np.result_type(*[t.dtype for t in tables]) if tables else np.int64
    tables = [np.ascontiguousarray(t, dtype=dtype) for t in tables]
    parts = [(t, lo, hi) for t, table in enumerate(tables) for lo, hi in ranges(len(table))]
    index = index_dtype(n)
    sizes = run_parts(lambda k, _: _bucket_sizes(tables[parts[k][0]], local[rows[parts[k][0]]], parts[k][1],
                                                 parts[k][2], n_vertices), [(k, k) for k in range(len(parts))])
    bucket = np.zeros(n_vertices + 1, np.int64)
    for size in sizes:
        bucket[1:] += size
    np.cumsum(bucket, out=bucket)
    fill = bucket[:-1].astype(index)
    for k, size in enumerate(sizes):  # in place: part k's first slot per bucket
        fill, sizes[k] = fill + size, fill
    del fill
    ids = np.empty(n, dtype=index)
    pair, rest = np.empty(n, np.int64), np.empty(n if local.shape[1] == 4 else 0, np.int64)
    run_parts(lambda k, _: _bucket_fill(tables[parts[k][0]], local[rows[parts[k][0]]], start[rows[parts[k][0]]],
                                        parts[k][1], parts[k][2], n_vertices, sizes[k], ids, pair, rest),
              [(k, k) for k in range(len(parts))])
    del sizes
    count = np.empty(n, dtype=np.uint8)
    _count_in_buckets(bucket, ids, pair, rest, count)
    return count


@kernel(nogil=True)
def _bucket_sizes(data, local, lo, hi, n_vertices):
    """Return per vertex how many instances of the cells lo..hi of `data` (faces `local`) have it as
    their smallest corner (int32)."""
    k = local.shape[1]
    size = np.zeros(n_vertices, np.int32)
    for c in range(lo, hi):  # cell by cell: a cell's faces share corners, so their buckets are near
        for e in range(len(local)):
            low = data[c, local[e, 0]]
            for j in range(1, k):
                low = min(low, data[c, local[e, j]])
            size[low] += 1
    return size


@kernel(nogil=True)
def _bucket_fill(data, local, start, lo, hi, n_vertices, fill, ids, pair, rest):
    """Write the instances of the cells lo..hi of `data` (faces `local`, instance ids from `start`) to
    their bucket's slots from fill[smallest corner] on: ids, pair (and rest), see `face_counts`."""
    k = local.shape[1]
    corners = np.empty(k, np.int64)
    for c in range(lo, hi):
        for e in range(len(local)):
            for a in range(k):  # insertion sort of the k <= 4 corners
                value = np.int64(data[c, local[e, a]])
                b = a - 1
                while b >= 0 and corners[b] > value:
                    corners[b + 1] = corners[b]
                    b -= 1
                corners[b + 1] = value
            at = fill[corners[0]]
            ids[at], pair[at] = start[e] + c, corners[1] * n_vertices + corners[2]
            if k == 4:
                rest[at] = corners[3]
            fill[corners[0]] += 1


@kernel(parallel=True)
def _count_in_buckets(bucket, ids, pair, rest, count):
    """Set count[ids[i]] = the number of instances in i's bucket with i's keys (at most 255)."""
    quads = len(rest) > 0
    for v in numba.prange(len(bucket) - 1):
        for i in range(bucket[v], bucket[v + 1]):
            same = 0
            for j in range(bucket[v], bucket[v + 1]):
                same += pair[j] == pair[i] and (not quads or rest[j] == rest[i])
            count[ids[i]] = min(same, 255)


def face_keys(faces: np.ndarray) -> np.ndarray:
    """Return the sorted rows of the sorted faces (a canonical set for comparison)."""
    s = np.sort(np.asarray(faces, dtype=np.int64), axis=1)
    return s[np.lexsort(s.T[::-1])]
