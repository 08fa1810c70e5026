"""Gmsh MSH 4.1 and 2.2 writer (numpy, the bytes Gmsh's own writer gives) and reader (through Gmsh's API).

The internal node order is Gmsh's, so no permutation is applied. Each cell region id becomes one
discrete volume entity and one physical volume (tag = id, name = core / boundary_layer / ...);
each boundary id one discrete surface and one physical surface (wall, inlet, outlet_1, ...).

The file is the one `gmsh.write` makes of that model (`Mesh.SaveAll = 0`): the test compares the
bytes, ASCII and binary. Going through Gmsh's API instead copied every node and element into
Gmsh's model first: 2.8 CPU s of 117 MB binary on cerebral_arteries (640 k cells), and at 15.6 M
cells a second copy of the mesh (the process's 9.9 GB peak). Layout (Gmsh's order):
- entities by dimension, then tag: surfaces 1..s, volumes 1..v; each with the bounding box of its
  elements' nodes, its one physical tag and no bounding entities;
- nodes: every node, tags 1..n in point order, on volume 1 (the other entities list no node);
- elements: tags 1.. numbering the cells block by block and region by region, then the facets;
  written entity by entity, in each entity by family (triangle, quad; tet, prism).

MSH 2.2 (`version="2.2"`, ASCII only) is for the readers that know no other: FreeFEM's gmshload3 (it
crashes on 4.1), older tools. Gmsh's layout again: $PhysicalNames, every node, then the elements
numbered 1.. by dimension (facets first), then family, then entity, each `tag type 2 physical entity nodes...`.
"""

from __future__ import annotations

from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import BinaryIO, NamedTuple

import numpy as np

from exporters.direct import open_output
from vascfem.base.atomic import atomic_output
from vascfem.elements import LINEAR, QUADRATIC
from vascfem.errors import BadInputError
from vascfem.model import CellBlock, VolumeMesh, cell_names, facet_names

from vascfem.volume.blocks import vertices_first

GMSH_TYPES = {"triangle": 2, "quad": 3, "tetra": 4, "wedge": 6,
              "triangle6": 9, "quad9": 10, "tetra10": 11, "wedge18": 13}
"""meshio cell type name -> Gmsh element type id."""

MESHIO_TYPES = {v: k for k, v in GMSH_TYPES.items()}

FAMILY = {t: GMSH_TYPES[LINEAR.get(name, name)] for name, t in GMSH_TYPES.items()}
"""Gmsh element type -> the type of its linear family (the order Gmsh writes blocks in: triangle, quad; tet, prism)."""

VERSIONS = ("4.1", "2.2")

CHUNK = 1 << 18
"""Rows per write of a node or element table: a bounded copy (binary: 8 bytes per number)."""

PENDING = 2
"""Writes queued for the writer thread at most (`_Background`): with the one being filled, so many + 1 chunks."""


class Rows(NamedTuple):
    """Some rows of a cell block, read chunk by chunk: no copy of the block is made for the file."""

    data: np.ndarray
    """The block's (m, k) 0-based nodes, any integer dtype."""
    sel: np.ndarray | None
    """The rows taken (ascending), or None for every row."""

    def __len__(self) -> int:
        return len(self.data) if self.sel is None else len(self.sel)

    def chunk(self, start: int, stop: int) -> np.ndarray:
        """Return rows start:stop of the selection (a copy only of those)."""
        return self.data[start:stop] if self.sel is None else self.data[self.sel[start:stop]]


class Entity(NamedTuple):
    """One discrete entity of the file: dimension, entity tag, its physical group (tag, name), its element blocks."""

    dim: int
    tag: int
    physical: int
    name: str
    blocks: list[tuple[int, int, Rows]]
    """(Gmsh element type, tag of its first element (the others follow), 0-based nodes) per block, in Gmsh's family order."""


def write(path, mesh: VolumeMesh, *, binary: bool = False, version: str = "4.1") -> None:
    """Write `mesh` as Gmsh MSH 4.1 (ASCII, or binary if `binary`) or MSH 2.2 (ASCII), physical groups named."""
    if version not in VERSIONS:
        raise BadInputError(f"cannot write {path}: unknown MSH version {version!r}; choose one of {', '.join(VERSIONS)}")
    if version == "2.2" and binary:
        raise BadInputError(f"cannot write {path}: MSH 2.2 is written as ASCII only (the readers that need 2.2 "
                            "read ASCII); pass binary=False, or version='4.1' for binary")
    if any((b.tags <= 0).any() for b in mesh.cells + mesh.facets):
        raise BadInputError(f"cannot write {path}: Gmsh physical groups need ids > 0; "
                            "give every cell a region id and every facet a boundary id >= 1")
    entities = msh_entities(mesh)
    if version == "2.2":
        with atomic_output(path) as tmp, open(tmp, "wb") as f:
            _write_22(f, mesh, entities)
        return
    boxes = bounding_boxes(mesh.points, entities)
    with atomic_output(path) as tmp, open_output(tmp) as file, _Background(file) as f:
        out = _Binary(f) if binary else _Ascii(f)
        f.write(b"$MeshFormat\n4.1 %d 8\n" % binary)
        if binary:
            f.write(np.int32(1).tobytes() + b"\n")
        f.write(b"$EndMeshFormat\n$PhysicalNames\n%d\n" % len(entities))
        f.write(b"".join(b'%d %d "%s"\n' % (e.dim, e.physical, e.name.encode()) for e in entities))
        f.write(b"$EndPhysicalNames\n$Entities\n")
        out.numbers("QQQQ", [0, 0, sum(e.dim == 2 for e in entities), sum(e.dim == 3 for e in entities)])
        for e, box in zip(entities, boxes):
            out.entity(e.tag, box, e.physical)
        out.end(b"$EndEntities\n$Nodes\n")
        n, first_volume = len(mesh.points), next(e for e in entities if e.dim == 3)
        out.numbers("QQQQ", [len(entities), n, 1, n])
        for e in entities:
            out.numbers("iiiQ", [e.dim, e.tag, 0, n if e is first_volume else 0])
            if e is first_volume:
                out.node_tags(n)
                out.coordinates(mesh.points)
        out.end(b"$EndNodes\n$Elements\n")
        n_elements = sum(len(rows) for e in entities for _, _, rows in e.blocks)
        out.numbers("QQQQ", [sum(len(e.blocks) for e in entities), n_elements, 1, n_elements])
        for e in entities:
            for gmsh_type, first, rows in e.blocks:
                out.numbers("iiiQ", [e.dim, e.tag, gmsh_type, len(rows)])
                out.elements(first, rows)
        out.end(b"$EndElements\n")


def _write_22(f: BinaryIO, mesh: VolumeMesh, entities: list[Entity]) -> None:
    """Write the MSH 2.2 ASCII file of `mesh` (module doc) to `f`."""
    f.write(b"$MeshFormat\n2.2 0 8\n$EndMeshFormat\n$PhysicalNames\n%d\n" % len(entities))
    f.write(b"".join(b'%d %d "%s"\n' % (e.dim, e.physical, e.name.encode()) for e in entities))
    f.write(b"$EndPhysicalNames\n$Nodes\n%d\n" % len(mesh.points))
    for s in range(0, len(mesh.points), CHUNK):
        block = mesh.points[s:s + CHUNK]
        rows = np.column_stack([np.arange(s + 1, s + 1 + len(block)), block])  # %d prints the float tags exactly
        f.write((b"%d %.16g %.16g %.16g\n" * len(block)) % tuple(rows.ravel().tolist()))
    n_elements = sum(len(rows) for e in entities for _, _, rows in e.blocks)
    f.write(b"$EndNodes\n$Elements\n%d\n" % n_elements)
    blocks = sorted(((e, t, rows) for e in entities for t, _, rows in e.blocks),
                    key=lambda block: (block[0].dim, FAMILY[block[1]]))  # stable: entities in tag order
    number = 1
    for e, gmsh_type, nodes in blocks:
        for s in range(0, len(nodes), CHUNK):
            part = nodes.chunk(s, s + CHUNK)
            rows = np.empty((len(part), 5 + part.shape[1]), np.int64)
            rows[:, 0] = np.arange(number, number + len(part))
            rows[:, 1:5] = gmsh_type, 2, e.physical, e.tag
            rows[:, 5:] = part + 1
            f.write(((b"%d " * (rows.shape[1] - 1) + b"%d\n") * len(rows)) % tuple(rows.ravel().tolist()))
            number += len(part)
    f.write(b"$EndElements\n")


def msh_entities(mesh: VolumeMesh) -> list[Entity]:
    """Return the file's entities: one surface per boundary id, one volume per region id (ids
    ascending, entity tags 1, 2, ...), their elements tagged 1.. cells first (as the layout above)."""
    groups = [(3, cell_names(mesh), mesh.cells), (2, facet_names(mesh), mesh.facets)]
    entities, next_tag = {}, 1
    for dim, names, blocks in groups:
        for k, (physical, name) in enumerate(names.items(), 1):
            entities[dim, physical] = Entity(dim, k, physical, name, [])
        for b in blocks:
            for physical in names:
                sel = np.flatnonzero(b.tags == physical)
                if len(sel):
                    rows = Rows(b.data, None if len(sel) == len(b.data) else sel)
                    entities[dim, physical].blocks.append((GMSH_TYPES[b.type], next_tag, rows))
                    next_tag += len(sel)
    for e in entities.values():
        e.blocks.sort(key=lambda block: FAMILY[block[0]])  # stable: blocks of one family keep their order
    return sorted(entities.values(), key=lambda e: (e.dim, e.tag))


class _Background:
    """The file written by a second thread, in order, while the caller encodes the next chunk (a file write
    releases the GIL): the 2.25 GB binary file of cerebral_arteries at R_el 0.1 took 4.3 s in `write` alone.

    `write(data)` queues `data`, which must stay unchanged until written: bytes, a view of the mesh, or an
    array from `table`, whose PENDING + 1 buffers are reused in turn (no fresh pages per chunk). A failed
    write raises at a later `write` or at the end; leaving the block waits for every queued write."""

    def __init__(self, f: BinaryIO):
        self.f = f
        self.pool = ThreadPoolExecutor(1, thread_name_prefix="msh-write")
        self.queued: deque[Future] = deque()
        self.buffers = [np.empty(0, np.uint8) for _ in range(PENDING + 1)]
        self.turn = 0

    def write(self, data) -> None:
        self.queued.append(self.pool.submit(self.f.write, data))
        while self.queued and (len(self.queued) > PENDING or self.queued[0].done()):
            self.queued.popleft().result()

    def table(self, shape: tuple[int, int], dtype) -> np.ndarray:
        """Return an uninitialised (m, k) array to fill and `write`: the next of the reused buffers (its last
        write is done: at most PENDING are queued)."""
        nbytes = shape[0] * shape[1] * np.dtype(dtype).itemsize
        if self.buffers[self.turn].nbytes < nbytes:
            self.buffers[self.turn] = np.empty(nbytes, np.uint8)
        buffer, self.turn = self.buffers[self.turn], (self.turn + 1) % len(self.buffers)
        return buffer[:nbytes].view(dtype).reshape(shape)

    def __enter__(self):
        return self

    def __exit__(self, failed, *_) -> None:
        self.pool.shutdown(wait=True)
        if not failed:  # else the caller's error stands; the file is removed
            while self.queued:
                self.queued.popleft().result()


class _Binary:
    """MSH 4.1 binary: little-endian int (i) and size_t (Q) headers, node and element tables as raw numbers."""

    def __init__(self, f: _Background):
        self.f = f

    def numbers(self, kinds: str, values) -> None:
        self.f.write(b"".join(np.array(v, "<i4" if k == "i" else "<u8").tobytes() for k, v in zip(kinds, values)))

    def entity(self, tag: int, box: np.ndarray, physical: int) -> None:
        self.f.write(np.int32(tag).tobytes() + box.astype("<f8").tobytes() + np.uint64(1).tobytes()
                     + np.int32(physical).tobytes() + np.uint64(0).tobytes())

    def end(self, marker: bytes) -> None:
        self.f.write(b"\n" + marker)

    def node_tags(self, n: int) -> None:
        for s in range(0, n, CHUNK):
            self.f.write(np.arange(s + 1, min(n, s + CHUNK) + 1, dtype="<u8"))

    def coordinates(self, points: np.ndarray) -> None:
        for s in range(0, len(points), CHUNK):
            self.f.write(np.ascontiguousarray(points[s:s + CHUNK], "<f8"))

    def elements(self, first: int, rows: Rows) -> None:
        for s in range(0, len(rows), CHUNK):
            nodes = rows.chunk(s, s + CHUNK)
            self.f.write(_element_rows(first + s, nodes, self.f.table((len(nodes), nodes.shape[1] + 1), "<u8")))


class _Ascii:
    """MSH 4.1 ASCII as Gmsh prints it: %.16g reals, one node tag per line, a space after each number of
    an entity or element line."""

    def __init__(self, f: _Background):
        self.f = f

    def numbers(self, kinds: str, values) -> None:
        self.f.write(b" ".join(b"%d" % v for v in values) + b"\n")

    def entity(self, tag: int, box: np.ndarray, physical: int) -> None:
        self.f.write(b"%d " % tag + b"".join(b"%.16g " % x for x in box.tolist()) + b"1 %d 0 \n" % physical)

    def end(self, marker: bytes) -> None:
        self.f.write(marker)

    def node_tags(self, n: int) -> None:
        for s in range(0, n, CHUNK):
            self.f.write(b"\n".join(b"%d" % t for t in range(s + 1, min(n, s + CHUNK) + 1)) + b"\n")

    def coordinates(self, points: np.ndarray) -> None:
        for s in range(0, len(points), CHUNK):
            block = points[s:s + CHUNK]
            self.f.write((b"%.16g %.16g %.16g\n" * len(block)) % tuple(block.ravel().tolist()))

    def elements(self, first: int, rows: Rows) -> None:
        line = b"%d " * (rows.data.shape[1] + 1) + b"\n"
        for s in range(0, len(rows), CHUNK):
            nodes = rows.chunk(s, s + CHUNK)
            table = _element_rows(first + s, nodes, np.empty((len(nodes), nodes.shape[1] + 1), np.int64))
            self.f.write((line * len(table)) % tuple(table.ravel().tolist()))


def _element_rows(first: int, nodes: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Fill the (m, 1 + k) `rows` with element tags first, first + 1, ... then 1-based node tags; return it."""
    rows[:, 0] = np.arange(first, first + len(nodes))
    np.add(nodes, 1, out=rows[:, 1:], casting="unsafe")
    return rows


def bounding_boxes(points: np.ndarray, entities: list[Entity]) -> list[np.ndarray]:
    """Return each entity's bounding box: (min xyz, max xyz) of the points its element rows use."""
    blocks = [[rows for _, _, rows in e.blocks] for e in entities]
    marked = [_marked(b, len(points)) for b in blocks]
    used = np.zeros(len(points), bool) if any(marked) else None
    return [bounding_box(points, b, used if m else None) for b, m in zip(blocks, marked)]


def _marked(blocks: list[Rows], n_points: int) -> bool:
    """Whether an entity's box is taken over its marked nodes (more node references than n_points / 8), not over
    its gathered node references (a boundary's facets: a pass over every point would cost more)."""
    return sum(len(rows) * rows.data.shape[1] for rows in blocks) > n_points // 8


def bounding_box(points: np.ndarray, blocks: list[Rows], used: np.ndarray | None = None) -> np.ndarray:
    """Return (min xyz, max xyz) of the points that the rows use, chunk by chunk (no copy of the points).

    Min and max are exact, so the order does not matter: with `used` (n booleans, all False; cleared again)
    the rows' nodes are marked and the marked points taken, else the rows' node references are gathered,
    repeats and all. Per coordinate: numpy's min over axis 0 of (k, 3) rows was 25x slower.
    """
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)

    def take(part: np.ndarray) -> None:
        if len(part):
            lo[:] = np.minimum(lo, [part[:, a].min() for a in range(3)])
            hi[:] = np.maximum(hi, [part[:, a].max() for a in range(3)])

    if used is None:
        for rows in blocks:
            for s in range(0, len(rows), CHUNK):
                take(points.take(rows.chunk(s, s + CHUNK).ravel(), axis=0))
        return np.concatenate([lo, hi])
    for rows in blocks:
        for s in range(0, len(rows), CHUNK):
            used[rows.chunk(s, s + CHUNK)] = True
    for s in range(0, len(points), CHUNK):
        take(points[s:s + CHUNK].compress(used[s:s + CHUNK], axis=0))
    used[:] = False
    return np.concatenate([lo, hi])


def read(path) -> VolumeMesh:
    """Return the volume mesh in a .msh file (any version Gmsh reads), corner vertices first.

    Cells and facets take the tag of their entity's first physical group (the entity tag when it
    has none); names come from the physical names."""
    if not Path(path).is_file():
        raise BadInputError(f"cannot read {path}: no such file")
    from vascfem.base.gmsh_session import gmsh_model

    with gmsh_model("vascfem_import") as gmsh:
        try:
            gmsh.merge(str(path))
        except Exception as exc:
            raise BadInputError(f"cannot read {path} with Gmsh: {exc}") from exc
        node_tags, coords, _ = gmsh.model.mesh.getNodes()
        row = np.zeros(int(node_tags.max()) + 1, np.int64)
        row[node_tags] = np.arange(len(node_tags))
        points = coords.reshape(-1, 3)
        groups, names = [], []
        for dim in (3, 2):
            found: dict[str, list] = {}
            named: dict[int, str] = {}
            for _, entity in gmsh.model.getEntities(dim):
                physical = gmsh.model.getPhysicalGroupsForEntity(dim, entity)
                tag = int(physical[0]) if len(physical) else entity
                if len(physical):
                    named[tag] = gmsh.model.getPhysicalName(dim, tag) or named.get(tag, "")
                types, _, nodes = gmsh.model.mesh.getElements(dim, entity)
                for t, n in zip(types, nodes):
                    if t not in MESHIO_TYPES:
                        continue
                    data = row[np.asarray(n, np.int64)].reshape(-1, gmsh.model.mesh.getElementProperties(t)[3])
                    found.setdefault(MESHIO_TYPES[t], []).append((data, np.full(len(data), tag)))
            groups.append([CellBlock(k, np.concatenate([d for d, _ in v]), np.concatenate([t for _, t in v]))
                           for k, v in found.items()])
            names.append({k: v for k, v in named.items() if v})
    if not groups[0]:
        raise BadInputError(f"{path} holds no volume cells (tetra/wedge, linear or quadratic)")
    points, (cells, facets), n_vertices = vertices_first(points, groups)
    order = 2 if any(b.type in QUADRATIC.values() for b in cells) else 1
    return VolumeMesh(points, cells, facets, order=order, n_vertices=n_vertices,
                      facet_names=names[1], cell_names=names[0])
