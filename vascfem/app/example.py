"""The built-in example vessel (made in code with gmsh's OpenCASCADE kernel) and the demo run on it.

The vessel, in mm: a parent artery (radius 2, along z from z = −30 to the bifurcation at the origin)
with a 45% stenosis at z = −20 (radius 2 − 0.9·exp(−((z + 20)/2.5)²)), a saccular sidewall
aneurysm (a sphere of radius 1.7 whose centre is 3.2 from the parent axis at z = −8), and two
branches (radius 1.5 at 35° and radius 1.3 at 30° from the axis, 16 and 15 long) joined by a ball
of radius 2 at the bifurcation. The union's boundary is meshed by gmsh and its three flat end
discs are left open: an open, manifold, outward wall of about 4 000 triangles.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vascfem.base.gmsh_session import gmsh_model
from vascfem.errors import MeshingError
from vascfem.model import Surface
from vascfem.surface.io import drop_unused_points, write_surface
from vascfem.geometry.topology import signed_volume

PARENT_LENGTH = 30.0
PARENT_RADIUS = 2.0
STENOSIS = (-20.0, 0.9, 2.5)
"""(z, depth, width) of the stenosis: r(z) = R − depth·exp(−((z − z_s)/width)²)."""
ANEURYSM = ((0.0, 3.2, -8.0), 1.7)
"""(centre, radius) of the aneurysm sphere."""
BRANCHES = ((35.0, 1.5, 16.0), (-30.0, 1.3, 15.0))
"""(angle from the z axis in the x-z plane in degrees, radius, length) of each branch."""
MESH_SIZE = 0.55


def _branch_axis(angle_deg: float) -> np.ndarray:
    a = np.radians(angle_deg)
    return np.array([np.sin(a), 0.0, np.cos(a)])


def end_centers() -> np.ndarray:
    """Return the centres (3, 3) of the three open ends: the parent's, then each branch's."""
    parent = np.array([[0.0, 0.0, -PARENT_LENGTH]])
    branches = np.array([length * _branch_axis(angle) for angle, _, length in BRANCHES])
    return np.concatenate([parent, branches])


def build_example_vessel(mesh_size: float = MESH_SIZE) -> Surface:
    """Return the example vessel wall: an open (3 ends), manifold, outward triangle surface in mm."""
    with gmsh_model("vascfem_example") as gmsh:
        occ = gmsh.model.occ
        z_s, depth, width = STENOSIS
        zs = np.linspace(-PARENT_LENGTH, 0.0, 16)
        radii = PARENT_RADIUS - depth * np.exp(-(((zs - z_s) / width) ** 2))
        wires = [occ.addWire([occ.addCircle(0.0, 0.0, z, r)]) for z, r in zip(zs.tolist(), radii.tolist())]
        parts = [(3, t) for _, t in occ.addThruSections(wires, makeSolid=True, makeRuled=False)
                 if _ == 3]
        parts.append((3, occ.addSphere(0.0, 0.0, 0.0, PARENT_RADIUS)))
        for angle, radius, length in BRANCHES:
            dx, dy, dz = (length * _branch_axis(angle)).tolist()
            parts.append((3, occ.addCylinder(0.0, 0.0, 0.0, dx, dy, dz, radius)))
        (cx, cy, cz), r_aneurysm = ANEURYSM
        parts.append((3, occ.addSphere(cx, cy, cz, r_aneurysm)))
        fused, _ = occ.fuse(parts[:1], parts[1:])
        occ.synchronize()
        if len(fused) != 1:
            raise MeshingError(f"building the example vessel gave {len(fused)} volumes instead of 1")
        gmsh.option.setNumber("Mesh.MeshSizeMin", 0.8 * mesh_size)
        gmsh.option.setNumber("Mesh.MeshSizeMax", mesh_size)
        gmsh.option.setNumber("Mesh.Algorithm", 6)
        gmsh.model.mesh.generate(2)
        faces = gmsh.model.getBoundary(fused, oriented=True)
        ends = {tag for _, tag in faces if _is_end(gmsh, tag)}
        if len(ends) != 3:
            raise MeshingError(f"the example vessel has {len(ends)} flat end discs instead of 3")
        node_tags, coords, _ = gmsh.model.mesh.getNodes()
        blocks = []
        for _, signed_tag in faces:
            tag = abs(signed_tag)
            _, tri_nodes = gmsh.model.mesh.getElementsByType(2, tag)
            tri = tri_nodes.astype(np.int64).reshape(-1, 3)
            blocks.append((tag in ends, tri if signed_tag > 0 else tri[:, ::-1]))
    index = np.zeros(int(node_tags.max()) + 1, dtype=np.int64)
    index[node_tags.astype(np.int64)] = np.arange(len(node_tags))
    points = coords.reshape(-1, 3)
    closed = index[np.concatenate([t for _, t in blocks])]
    wall = index[np.concatenate([t for is_end, t in blocks if not is_end])]
    if signed_volume(points, closed) < 0:
        wall = wall[:, ::-1]
    points, wall = drop_unused_points(points, wall)
    return Surface(points, wall)


def _is_end(gmsh, tag: int) -> bool:
    """Return whether face `tag` is a flat disc centred on one of the vessel's end centres."""
    if gmsh.model.getType(2, tag) != "Plane":
        return False
    centre = np.array(gmsh.model.occ.getCenterOfMass(2, tag))
    return bool(np.min(np.linalg.norm(end_centers() - centre, axis=1)) < 1e-6 * PARENT_LENGTH)


def run_demo(out_dir) -> dict:
    """Return a JSON-able summary (with a human "text") of the whole pipeline run on the example vessel.

    Writes out_dir/example_vessel.stl (the open wall), out_dir/capped.vtp (closed, ids 1, 2, ...)
    and the pipeline's out_dir/remeshed.vtp and out_dir/example_vessel.msh.
    """
    from exporters import write_model
    from vascfem.pipeline import mesh_vessel

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    vessel = build_example_vessel()
    stl = out / "example_vessel.stl"
    write_surface(stl, vessel)
    model = mesh_vessel(stl)
    capped = model.capped
    files = {"surface": str(stl), "capped": str(out / "capped.vtp")}
    write_surface(files["capped"], capped)
    files["remeshed"] = str(out / "remeshed.vtp")
    write_surface(files["remeshed"], model.surface)
    files["mesh"] = str(out / "example_vessel.msh")
    write_model(files["mesh"], model)
    openings = [{"name": o.name, "cap_id": o.cap_id, "center": (o.center.round(4) + 0.0).tolist(),
                 "radius": round(o.radius, 4), "area": round(o.area, 4)} for o in model.openings]
    stages = [{"name": r.name, "seconds": round(r.seconds, 3), **r.counts} for r in model.log]
    summary = {
        "files": files,
        "surface": {"points": vessel.n_points, "triangles": vessel.n_triangles},
        "capped": {"points": capped.n_points, "triangles": capped.n_triangles},
        "remeshed": {"points": model.surface.n_points, "triangles": model.surface.n_triangles},
        "mesh": {b.type: len(b.data) for b in model.volume.cells + model.volume.facets},
        "openings": openings,
        "stages": stages,
        "warnings": list(model.warnings),
    }
    lines = [f"example vessel: {vessel.n_triangles} triangles, {len(openings)} openings -> {stl}"]
    lines += [f"  {o['name']:<10} cap id {o['cap_id']}  radius {o['radius']:.3f} mm  centre {o['center']}"
              for o in openings]
    lines += [f"  stage {s['name']:<12} {s['seconds']:.2f} s" for s in stages]
    lines.append("  mesh: " + ", ".join(f"{n} {t}" for t, n in summary["mesh"].items()))
    lines += [f"  warning: {w}" for w in model.warnings]
    lines += [f"  wrote {name}: {path}" for name, path in files.items()]
    summary["text"] = "\n".join(lines)
    return summary
