"""Boundary metadata for setting up a solver: per boundary id its name, role, area, centroid,
outward unit normal, equivalent radius, and suggested outflow splits.

For a mesh every integral runs over the curved facets (P2 maps) with a 6-point-per-direction Gauss
rule, so the area is what a solver assembles as ∫ 1 ds(id):

    A = ∫ dA,   c = ∫ x dA / A,   n = ∫ n dA / |∫ n dA|,   r_eq = √(A / π)

and for outlet k, of the inlet flow Q: area split A_k / Σ A_j, Murray split r_k³ / Σ r_j³. The
inlet's mean velocity for a flow rate Q is Q / A. The wall gets area and centroid only.
For a surface's openings (`vascfem info`) the same table is made from the flat rim discs.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from vascfem.base.atomic import atomic_output
from vascfem.errors import BadInputError
from vascfem.geometry.parallel import run_ranges
from vascfem.geometry.topology import lengths3
from vascfem.highorder.facets import face_quadrature, gauss_rules
from vascfem.model import WALL_ID, MeshModel, Opening, VolumeMesh, facet_names

FORMAT = "vascfem-boundaries"
FORMAT_VERSION = 1

AREA_GAUSS_POINTS = 6
"""Gauss points per direction: curved P2 facet areas agree with an 8 × 8 rule to ~1e-12 relative."""

FACET_CHUNK = 1 << 13
"""Facets per pass of the quadrature: its (facets, points, 3) tables took 1.3 GB at once on the 0.5 M wall
facets of cerebral_arteries at R_el 0.15, about 70 MB per pass of 8192 (and 2.4× less time)."""


def sidecar_path(mesh_path) -> Path:
    """Return the boundary JSON path beside a mesh: NAME.boundaries.json for NAME.<suffix>."""
    path = Path(mesh_path)
    return path.with_name(path.stem + ".boundaries.json")


def facet_integrals(mesh: VolumeMesh, gauss_points: int = AREA_GAUSS_POINTS) -> dict[int, np.ndarray]:
    """Return per boundary id (∫ dA, ∫ x dA (3), ∫ n dA (3)) as one array of 7 over its facets.

    Each face's sums are its own (the same bits in any pass), so the passes are split between the cores
    (`vascfem.geometry.parallel`; numpy releases the GIL) and the sums per id taken in face order after."""
    tri_rule, quad_rule = gauss_rules(gauss_points)
    out: dict[int, np.ndarray] = {}
    for block in mesh.facets:
        rule = tri_rule if block.type.startswith("tri") else quad_rule
        per_face = np.empty((len(block.data), 7))

        def integrate(first: int, stop: int, block=block, rule=rule, per_face=per_face) -> None:
            for s in range(first * FACET_CHUNK, min(stop * FACET_CHUNK, len(block.data)), FACET_CHUNK):
                pos, normal, weights = face_quadrature(mesh.points[block.data[s:s + FACET_CHUNK]], block.type, rule)
                da = lengths3(normal) * weights
                per_face[s:s + FACET_CHUNK] = np.concatenate([da.sum(1)[:, None], np.einsum("mk,mkj->mj", da, pos),
                                                              np.einsum("k,mkj->mj", weights, normal)], axis=1)

        run_ranges(integrate, -(-len(block.data) // FACET_CHUNK), min_items=2)
        for tag in np.unique(block.tags):
            out[int(tag)] = out.get(int(tag), 0.0) + per_face[block.tags == tag].sum(axis=0)
    return dict(sorted(out.items()))


def boundary_table(names: dict[int, str], areas: dict[int, float], centroids: dict[int, np.ndarray],
                   normals: dict[int, np.ndarray]) -> list[dict]:
    """Return one record per id: {id, name, role, area, centroid} and for caps also normal,
    radius √(A/π); the inlet mean_velocity_per_unit_flow 1/A, each outlet split_area and split_murray."""
    roles = {i: "wall" if i == WALL_ID else "inlet" if names[i] == "inlet" else "outlet" for i in areas}
    outlets = [i for i in areas if roles[i] == "outlet"]
    radius = {i: float(np.sqrt(areas[i] / np.pi)) for i in areas}
    area_sum = sum(areas[i] for i in outlets)
    cube_sum = sum(radius[i] ** 3 for i in outlets)
    table = []
    for i in areas:
        record = {"id": i, "name": names[i], "role": roles[i], "area": float(areas[i]),
                  "centroid": [float(c) for c in centroids[i]]}
        if roles[i] != "wall":
            n = np.asarray(normals[i], dtype=np.float64)
            record |= {"normal": (n / np.linalg.norm(n)).tolist(), "radius": radius[i]}
        if roles[i] == "inlet":
            record["mean_velocity_per_unit_flow"] = 1.0 / float(areas[i])
        if roles[i] == "outlet":
            record |= {"split_area": float(areas[i] / area_sum), "split_murray": float(radius[i] ** 3 / cube_sum)}
        table.append(record)
    return table


def mesh_boundaries(mesh: VolumeMesh, units: str = "mm") -> dict:
    """Return the boundary metadata of a volume mesh, integrated over its (curved) facet blocks."""
    sums = facet_integrals(mesh)
    names = facet_names(mesh)
    table = boundary_table(names, {i: s[0] for i, s in sums.items()}, {i: s[1:4] / s[0] for i, s in sums.items()},
                           {i: s[4:7] for i, s in sums.items()})
    return {"format": FORMAT, "format_version": FORMAT_VERSION, "units": units,
            "integration": f"Gauss {AREA_GAUSS_POINTS} points per direction over the P{mesh.order} facets",
            "boundaries": table}


def model_boundaries(model: MeshModel, probes: int = 0) -> dict:
    """Return the boundary metadata of a model's volume mesh, with `probes` points per centerline
    (`vascfem.centerlines.probes`) when probes > 0."""
    if model.volume is None:
        raise BadInputError("the model has no volume mesh yet; run vascfem.mesh_vessel or the volume stage first")
    metadata = mesh_boundaries(model.volume)
    if probes:
        from vascfem.centerlines.probes import probe_points

        metadata["probes"] = probe_points(model.centerlines, probes, model.capped)
    return metadata


def opening_boundaries(openings: list[Opening], units: str = "mm") -> dict:
    """Return the same metadata for a surface's openings (flat rim discs), ids from their caps."""
    caps = [o for o in openings if o.cap_id]
    table = boundary_table({o.cap_id: o.name for o in caps}, {o.cap_id: o.area for o in caps},
                           {o.cap_id: o.center for o in caps}, {o.cap_id: o.normal for o in caps})
    return {"format": FORMAT, "format_version": FORMAT_VERSION, "units": units,
            "integration": "flat disc spanned by each opening's rim (vector area)", "boundaries": table}


def to_json(metadata: dict) -> str:
    """Return the metadata as indented JSON text."""
    return json.dumps(metadata, indent=2, default=lambda v: v.tolist() if isinstance(v, np.ndarray) else str(v))


def write_boundaries(path, metadata: dict) -> None:
    """Write the metadata as JSON to `path` (atomically)."""
    with atomic_output(path) as tmp:
        tmp.write_text(to_json(metadata) + "\n")


def read_boundaries(path) -> dict:
    """Return the metadata of a NAME.boundaries.json file."""
    return json.loads(Path(path).read_text())


def vec(v) -> str:
    """Return a vector as text: (x, y, z) to 4 significant digits, −0 written 0."""
    return "(" + ", ".join(f"{x + 0.0:.4g}" for x in v) + ")"


def format_boundaries(metadata: dict) -> str:
    """Return one line per boundary: id, name, area, equivalent radius, normal, flow splits."""
    lines = []
    for b in metadata["boundaries"]:
        line = f"{b['id']:>3} {b['name']:<12} area {b['area']:.6g} {metadata['units']}², centroid {vec(b['centroid'])}"
        if "normal" in b:
            line += f", r_eq {b['radius']:.4g}, normal {vec(b['normal'])}"
        if "split_area" in b:
            line += f", split by area {b['split_area']:.3f}, Murray {b['split_murray']:.3f}"
        lines.append(line)
    if "probes" in metadata:
        p = metadata["probes"]
        lines.append(f"probes: {len(p['points'])} ({p['per_line']} per centerline, {p['dropped']} outside dropped)")
    return "\n".join(lines)
