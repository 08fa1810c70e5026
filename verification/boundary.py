"""The boundary of a volume mesh, read off its cells: outward faces with their quadratic nodes,
tagged by the mesh's facet blocks; and the maps of triangle6 / quad9 faces at reference points.

Taking the faces from the cells (rather than trusting the facet blocks) gives outward orientation
and the curved face nodes whatever tool wrote the file; the facet blocks only supply the ids.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vascfem.geometry.topology import row_ids
from vascfem.highorder.facets import triangle6_basis
from vascfem.model import WALL_ID, VolumeMesh
from vascfem.volume.measures import boundary_faces as cell_boundary_faces


@dataclass
class Boundary:
    """Boundary faces of the cells, outward, one block per face type.

    `faces[t]` is (n, k) connectivity in the internal order of type t ("triangle", "triangle6",
    "quad", "quad9"); `tags[t]` the facet id of each face (0 when no facet block names it).
    """

    faces: dict[str, np.ndarray]
    tags: dict[str, np.ndarray]
    tagged: bool
    """False when the mesh had no facet blocks and every face was given the wall id."""

    def select(self, face_type: str, tag: int) -> np.ndarray:
        """Return the faces of this type with this id."""
        if face_type not in self.faces:
            return np.zeros((0, 6 if face_type == "triangle6" else 3), dtype=np.int64)
        return self.faces[face_type][self.tags[face_type] == tag]


def boundary_faces(mesh: VolumeMesh) -> Boundary:
    """Return the faces that belong to one cell only, outward, tagged from the mesh's facet blocks."""
    faces, _ = cell_boundary_faces(mesh.cells)
    facet_keys = {}
    for block in mesh.facets:
        n = 3 if block.type.startswith("tri") else 4
        facet_keys.setdefault(n, []).append((np.sort(block.data[:, :n], axis=1), block.tags))
    tags = {}
    for t, f in faces.items():
        k = np.sort(f[:, : (3 if t.startswith("tri") else 4)], axis=1)
        tags[t] = _lookup_tags(k, facet_keys.get(k.shape[1], []))
    tagged = bool(mesh.facets)
    if not tagged:
        tags = {t: np.full(len(f), WALL_ID, dtype=np.int32) for t, f in faces.items()}
    return Boundary(faces, tags, tagged)


def _lookup_tags(keys: np.ndarray, facet_blocks: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """Return the id of the facet with the same corner set as each key (0 when none)."""
    out = np.zeros(len(keys), dtype=np.int32)
    if not facet_blocks or not len(keys):
        return out
    fk = np.concatenate([k for k, _ in facet_blocks])
    ft = np.concatenate([t for _, t in facet_blocks])
    inverse, _ = row_ids(np.concatenate([fk, keys]))
    lookup = np.zeros(inverse.max() + 1, dtype=np.int32)
    lookup[inverse[: len(fk)]] = ft
    return lookup[inverse[len(fk):]]


def lattice(n: int) -> np.ndarray:
    """Return the barycentric points (λ0, λ1, λ2) = (n − i − j, i, j) / n of a triangle, i + j ≤ n."""
    i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
    keep = i + j <= n
    i, j = i[keep], j[keep]
    return np.stack([n - i - j, i, j], 1) / n


def lattice_triangles(n: int) -> np.ndarray:
    """Return the n² sub-triangles of `lattice(n)` as index triples, oriented like the parent."""
    index = -np.ones((n + 1, n + 1), dtype=np.int64)
    i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
    keep = i + j <= n
    index[i[keep], j[keep]] = np.arange(keep.sum())
    a, b = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    up = a + b <= n - 1
    down = a + b <= n - 2
    tri_up = np.stack([index[a[up], b[up]], index[a[up] + 1, b[up]], index[a[up], b[up] + 1]], 1)
    tri_down = np.stack([index[a[down] + 1, b[down]], index[a[down] + 1, b[down] + 1], index[a[down], b[down] + 1]], 1)
    return np.concatenate([tri_up, tri_down])


def map_triangles(points: np.ndarray, faces: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """Return (m, k, 3) the images of barycentric points under each (linear or P2) triangle map."""
    if faces.shape[1] == 6:
        return np.einsum("kn,mnj->mkj", triangle6_basis(bary), points[faces])
    return np.einsum("kn,mnj->mkj", np.asarray(bary, dtype=np.float64), points[faces])
