"""Split every wedge (wedge or wedge18) into 3 tetrahedra (tetra or tetra10), conformingly.

The rule and its tables are `vascfem.volume.prism_split`'s (Dompierre et al. 1999: each quad face is cut
by the diagonal through its smallest global vertex id, so two wedges sharing a quad face, and a
boundary quad facet, cut it the same way); here they act on local corner indices so that the edge
and face nodes of a quadratic wedge can follow.

Quadratic split: each tet10 takes the wedge's corner and edge nodes, and for a cut diagonal the
quad face node. This is *not* the same map as the wedge18's: a wedge18 is P2(triangle) x P2(axis)
(degree up to 4), a tet10 is P2, and the biquadratic quad face restricted to its diagonal is a
quartic curve that the tet edge only interpolates at the corners and the face node. But the
boundary of the domain is kept exactly: wall facets are wedge triangles (tri6, taken node for
node), and a planar cap quad9 is cut into two planar tri6 with the same outer edges. So the
domain, its volume and its wall are unchanged; only the interior parametrisation differs, and
det J of the new tets is certified again (a strongly curved thin layer can invert them: then
`split_prisms` refuses).
"""

from __future__ import annotations

import numpy as np

from vascfem.elements import EDGES, FACES
from vascfem.model import CellBlock, VolumeMesh
from vascfem.errors import VerificationError
from vascfem.volume.prism_split import SPLIT_15, SPLIT_24, TURN
from vascfem.highorder.jacobian import jacobian_bounds

from vascfem.volume.blocks import merge_by_type


def _pair_node() -> np.ndarray:
    """Return the 6x6 table: wedge18 node of the edge or quad-face diagonal between two corners."""
    table = np.full((6, 6), -1)
    for k, (a, b) in enumerate(EDGES["wedge"]):
        table[a, b] = table[b, a] = 6 + k
    for k, (a, b, c, d) in enumerate(FACES["wedge"]):
        table[a, c] = table[c, a] = table[b, d] = table[d, b] = 6 + len(EDGES["wedge"]) + k
    return table


_PAIR_NODE = _pair_node()


def split_wedge_block(block: CellBlock) -> CellBlock:
    """Return the tets (tetra or tetra10, 3 per wedge, same tags) of a wedge or wedge18 block."""
    corners = block.data[:, :6]
    turn = TURN[np.argmin(corners, axis=1)]
    v = np.take_along_axis(corners, turn, axis=1)
    along_15 = np.minimum(v[:, 1], v[:, 5]) < np.minimum(v[:, 2], v[:, 4])
    local = np.where(along_15[:, None, None], turn[:, SPLIT_15], turn[:, SPLIT_24])
    rows = np.arange(len(v))[:, None, None]
    nodes = [block.data[rows, local]]
    if block.type == "wedge18":
        a, b = EDGES["tetra"].T
        nodes.append(block.data[rows, _PAIR_NODE[local[:, :, a], local[:, :, b]]])
    data = np.concatenate(nodes, axis=2).reshape(-1, 4 + 6 * (block.type == "wedge18"))
    return CellBlock("tetra10" if block.type == "wedge18" else "tetra", data, np.repeat(block.tags, 3))


def split_quad_block(block: CellBlock) -> CellBlock:
    """Return the 2 triangles (triangle or triangle6) of each quad or quad9, cut through its
    smallest vertex, orientation kept."""
    m = np.argmin(block.data[:, :4], axis=1)[:, None]
    c = lambda k: np.take_along_axis(block.data, (m + k) % 4, axis=1)[:, 0]  # noqa: E731
    first = [c(0), c(1), c(2)]
    second = [c(0), c(2), c(3)]
    if block.type == "quad9":
        e = lambda k: np.take_along_axis(block.data, 4 + (m + k) % 4, axis=1)[:, 0]  # noqa: E731
        centre = block.data[:, 8]
        first += [e(0), e(1), centre]
        second += [centre, e(2), e(3)]
    data = np.stack([np.stack(first, 1), np.stack(second, 1)], axis=1).reshape(-1, len(first))
    return CellBlock("triangle6" if block.type == "quad9" else "triangle", data, np.repeat(block.tags, 2))


def check_split(points: np.ndarray, tets: CellBlock) -> None:
    """Raise VerificationError unless every tet cut from a prism has a certified det J > 0."""
    lower, _ = jacobian_bounds(points, tets.data, tets.type)
    bad = np.flatnonzero(lower <= 0)
    if len(bad):
        where = points[tets.data[bad[0], :4]].mean(axis=0).round(4).tolist()
        raise VerificationError(
            f"{len(bad)} of the {len(lower)} tetrahedra cut from the prisms are not valid (det J <= 0; "
            f"the first near {where}): these curved prisms cannot be split; keep them "
            "(profile='hybrid' XDMF, .msh, .h5 or .vtu) or split the linear prisms before the quadratic upgrade")


def split_prisms(mesh: VolumeMesh) -> VolumeMesh:
    """Return the all-tetrahedral mesh: wedges split into 3 tets (each checked: det J > 0), quad
    facets into 2 triangles, same points (corner vertices still first), same ids and names."""
    cut = [split_wedge_block(b) for b in mesh.cells if b.type in ("wedge", "wedge18")]
    for block in cut:
        check_split(mesh.points, block)
    cells = [b for b in mesh.cells if b.type not in ("wedge", "wedge18")] + cut
    facets = [split_quad_block(b) if b.type in ("quad", "quad9") else b for b in mesh.facets]
    return VolumeMesh(mesh.points, merge_by_type(cells), merge_by_type(facets), mesh.order,
                      mesh.n_vertices, dict(mesh.facet_names), dict(mesh.cell_names))
