"""`vascfem convert IN OUT`: a volume mesh from one of our formats to another, through our own reader
(`exporters.read`) and writers, so every cell goes through the one node-order table
(`vascfem.base.node_order`). The safe path where meshio is not: it passes Gmsh's prism18 node order into
VTK's unconverted (meshio issue #1517) and mirrors linear wedges between VTU and MSH (README
"Reading our files").

The names travel with the mesh; NAME.boundaries.json beside IN, if there is one, is written beside
OUT too (and handed to the formats that store it). The writer options are the flags of the output
parameters that concern a file format (`--xdmf-profile`, `--xdmf-layout`, `--ascii`, ...). Nothing
is left at OUT (nor its .h5 or boundary JSON) when anything fails.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from vascfem.app.flags import FORMAT_PARAMS, format_of
from vascfem.errors import BadInputError


def add_options(p: argparse.ArgumentParser) -> None:
    """Add IN, OUT and the flags of FORMAT_PARAMS."""
    from vascfem.app.flags import add_param_flags

    p.add_argument("input", metavar="IN", help="volume mesh (.msh .xdmf .h5 .vtu .vtkhdf)")
    p.add_argument("output", metavar="OUT", help="converted mesh (.msh .xdmf .h5 .vtu .vtkhdf)")
    p.set_defaults(groups=(FORMAT_PARAMS,))
    add_param_flags(p, (FORMAT_PARAMS,))


def convert(source, target, options) -> dict:
    """Read the mesh at `source` with `exporters.read`, write it to `target` with the writer options
    of `options` (MeshOptions); return a summary. BadInputError for a file we cannot read or write."""
    from exporters import FORMATS, read, write
    from exporters.xdmf import facets_path

    from vascfem.app.flags import check_output_suffix
    from vascfem.app.mesh_command import writer_options
    from vascfem.boundaries import read_boundaries, sidecar_path, write_boundaries

    source, target = Path(source), Path(target)
    check_output_suffix(target, tuple(k for k in FORMATS if k.startswith(".")), "meshes")  # files, not folders
    for xdmf, other in ((source, target), (target, source)):
        if xdmf.suffix.lower() == ".xdmf" and xdmf.with_suffix(".h5").resolve() == other.resolve():
            raise BadInputError(f"{xdmf} keeps its heavy data in {other}, which the conversion would overwrite; "
                                "give OUT another name")
    try:
        mesh = read(source)
    except OSError as err:  # h5py / the OS refusing a file that is not what its suffix says
        raise BadInputError(f"cannot read {source} as a {source.suffix} mesh: {err}") from None
    sidecar = sidecar_path(source)
    boundaries = read_boundaries(sidecar) if sidecar.is_file() else None
    target_sidecar = sidecar_path(target)
    if boundaries is not None and target_sidecar != sidecar:
        write_boundaries(target_sidecar, boundaries)
    writer = writer_options(target, options, mesh)
    try:
        write(target, mesh, boundaries=boundaries, **writer)
    except BaseException:
        if boundaries is not None and target_sidecar != sidecar:
            target_sidecar.unlink(missing_ok=True)
        raise
    outputs = [target] + [facets_path(target)] * (writer.get("layout") == "split")
    return {"input": str(source), "outputs": [str(o) for o in outputs], "writer_options": writer,
            "order": mesh.order, "points": len(mesh.points),
            "cells": {b.type: len(b.data) for b in mesh.cells}, "facets": {b.type: len(b.data) for b in mesh.facets},
            "boundary_ids": {str(k): v for k, v in mesh.facet_names.items()},
            "boundaries_json": str(target_sidecar) if boundaries is not None else None}


def run(args):
    """Run `vascfem convert`; return (summary, text)."""
    from vascfem.app.flags import options_from_args

    suffix = Path(args.output).suffix.lower()
    stray = [p for p in FORMAT_PARAMS if getattr(args, p.name) is not None and format_of(p.name) != suffix]
    if stray:
        own = [p.flag for p in FORMAT_PARAMS if format_of(p.name) == suffix]
        raise BadInputError("; ".join(f"{p.flag} applies to {format_of(p.name)} output, not {suffix or 'OUT'}"
                                      for p in stray) + f" (the options of {suffix or 'OUT'}: {', '.join(own) or 'none'})")
    summary = convert(args.input, args.output, options_from_args(args))
    counts = ", ".join(f"{n} {t}" for t, n in {**summary["cells"], **summary["facets"]}.items())
    text = (f"wrote {' + '.join(summary['outputs'])} from {summary['input']}: order {summary['order']}, "
            f"{summary['points']} points, {counts}")
    if summary["writer_options"].get("split_prisms"):
        text += "\n  each wedge cut into 3 tetrahedra (XDMF profile fenics; --xdmf-profile hybrid keeps them)"
    if summary["boundaries_json"]:
        text += f"\n  boundary metadata: {summary['boundaries_json']}"
    return summary, text
