"""The `vascfem` command line: one command, one subcommand per job (see README.md).

Each subcommand is a function `run_X(args) -> (summary dict, human text)`; `main` prints the
text (or the summary as JSON with --json) and maps vascfem's exceptions to exit codes:
0 success, 2 bad input or usage, 3 meshing failed, 4 the result failed verification.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import traceback
from pathlib import Path

from vascfem.errors import BadInputError, MeshingError, VascfemError


def add_common(p: argparse.ArgumentParser) -> None:
    """Options every subcommand has."""
    p.add_argument("--json", action="store_true", help="print a machine-readable summary on stdout")


def add_surface_options(p: argparse.ArgumentParser) -> None:
    """Options of every subcommand that reads a vessel surface."""
    p.add_argument("surface", help="lumen surface (.stl .vtp .ply .obj .off .vtu .vtk)")
    p.add_argument("--scale", type=float, default=None,
                   help="multiply input coordinates by S (e.g. 1000 for a surface in metres)")
    p.add_argument("--inlet", type=int, default=None,
                   help="index of the opening that is the inlet (as listed by `vascfem info`); "
                        "default: the largest opening")
    p.add_argument("--subdivide", type=int, default=None, metavar="N",
                   help="Loop subdivision levels (mesh: default automatic when T0 is coarse for the sizing)")


def run_info(args):
    from vascfem.surface.check import describe_surface, format_description

    summary = describe_surface(args.surface, scale=args.scale or 1.0, inlet=args.inlet)
    return summary, format_description(summary)


def run_centerlines(args):
    from vascfem.centerlines.io import write_centerlines
    from vascfem.centerlines.compute import compute_centerlines
    from vascfem.pipeline import load_model

    model = load_model(args.surface, scale=args.scale or 1.0, inlet=args.inlet, subdivide=args.subdivide or 0)
    with model.stage("centerlines") as counts:
        cl = compute_centerlines(model.capped, model.openings)
        counts.update(lines=cl.n_lines, points=len(cl.points))
    write_centerlines(args.output, cl)
    lengths = cl.line_lengths()
    summary = {"output": args.output, "lines": cl.n_lines, "points": len(cl.points),
               "line_lengths": lengths.tolist(), "radius_min": float(cl.radius.min()),
               "radius_max": float(cl.radius.max()), "seconds": model.log[-1].seconds, "warnings": model.warnings}
    text = "\n".join([f"wrote {args.output}: {cl.n_lines} centerline(s), {len(cl.points)} points, "
                      f"radius {cl.radius.min():.3g}-{cl.radius.max():.3g}, in {model.log[-1].seconds:.1f} s"]
                     + [f"  line {k}: inlet -> {o.name}, {length:.2f} long" for k, (o, length) in
                        enumerate(zip(sorted((o for o in model.openings if o.role != "inlet"), key=lambda o: o.cap_id), lengths))]
                     + [f"warning: {w}" for w in model.warnings])
    return summary, text


def run_remesh(args):
    from vascfem.pipeline import MeshOptions, add_centerlines, add_sizing, load_model, remesh_surface
    from vascfem.surface.io import WRITE_SUFFIXES, write_surface

    if Path(args.output).suffix.lower() not in WRITE_SUFFIXES:
        raise BadInputError(f"{args.output}: cannot write surfaces as '{Path(args.output).suffix}'; "
                            f"use one of {', '.join(WRITE_SUFFIXES)}")
    names = ("scale", "inlet", "subdivide", "centerlines", "sizing", "rel", "edge_length")
    options = MeshOptions.from_dict({k: getattr(args, k) for k in names if getattr(args, k) is not None})
    model = load_model(args.surface, scale=options.scale, inlet=options.inlet, subdivide=options.subdivide or 0)
    if options.sizing != "constant":
        add_centerlines(model, options)
    add_sizing(model, options)
    remesh_surface(model, options)
    write_surface(args.output, model.surface)
    s = model.log[-1].counts
    summary = {"output": args.output, "seconds": model.log[-1].seconds, "warnings": model.warnings,
               **{k: v for k, v in s.items() if k != "operations"}}
    text = "\n".join([f"wrote {args.output}: {s['triangles']} triangles, {s['points']} points in "
                      f"{model.log[-1].seconds:.1f} s ({s['iterations']} iterations)",
                      f"  f <= 1.2: {100 * s['share_f_le_1_2']:.2f}% (max {s['max_f']:.2f}); valence 6: "
                      f"{100 * s['share_valence_6']:.1f}% (range {s['min_valence']}-{s['max_valence']})",
                      f"  edge / target: median {s['edge_ratio_median']:.3f}, 5-95% {s['edge_ratio_p5_p95'][0]:.2f}-"
                      f"{s['edge_ratio_p5_p95'][1]:.2f}"] + [f"warning: {w}" for w in model.warnings])
    return summary, text


def run_mesh(args):
    from vascfem.app.mesh_command import run

    return run(args)


def run_batch(args):
    from vascfem.app.batch import run_batch as batch

    statuses = batch(args.cases, args.output, workers=args.workers, scheduler=args.scheduler, timeout=args.timeout)
    failed = [s for s in statuses if s["status"] != "ok"]
    lines = [f"{s['name']:<24} {s['status']:<7} {'(done before)' if s['skipped'] else ''} {s.get('message', '')}"
             for s in statuses]
    lines.append(f"{len(statuses) - len(failed)} of {len(statuses)} cases ok; summary in {args.output}/summary.csv")
    summary = {"cases": statuses, "failed": len(failed)}
    if failed:
        print("\n".join(lines))
        raise MeshingError(f"{len(failed)} case(s) failed: {', '.join(s['name'] for s in failed)}")
    return summary, "\n".join(lines)


def run_verify(args):
    from vascfem.app.verify_command import run

    return run(args)


def run_demo(args):
    from vascfem.app.example import run_demo as demo

    summary = demo(args.output)
    return summary, summary["text"]


COMMANDS = {
    "info": (run_info, "check and describe a surface: size, units guess, openings, defects"),
    "centerlines": (run_centerlines, "compute the centerlines of a vessel surface; write a VMTK-compatible .vtp"),
    "remesh": (run_remesh, "remesh a vessel surface to the sizing field; write the capped surface with ids"),
    "mesh": (run_mesh, "the whole pipeline: surface -> verified quadratic volume mesh"),
    "batch": (run_batch, "mesh a population of vessels listed in CASES.toml on Dask"),
    "verify": (run_verify, "verify a volume mesh: Jacobians, quality, deviation from T0; JSON + HTML report"),
    "demo": (run_demo, "run the whole pipeline on the built-in example vessel"),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="vascfem", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (func, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.set_defaults(func=func)
        if name != "verify":
            add_common(p)
        if name in ("info", "mesh", "centerlines", "remesh"):
            add_surface_options(p)
        if name == "remesh":
            p.add_argument("-o", "--output", required=True, metavar="OUT.vtp",
                           help="output surface (.vtp .ply .vtu keep CellEntityIds and TargetEdgeLength; .stl does not)")
            p.add_argument("--centerlines", help="use these centerlines (VMTK .vtp/.vtk, .npz, .csv) instead of computing them")
            p.add_argument("--sizing", choices=["radius", "distance", "constant", "vampy"], default=None,
                           help="radius (R_c, default) | distance (D_c) | constant (--edge-length) | vampy")
            p.add_argument("--rel", type=float, default=None, help="R_el: target edge length / vessel size (default 0.3)")
            p.add_argument("--edge-length", type=float, default=None, help="edge length for --sizing constant (mm)")
        if name == "centerlines":
            p.add_argument("-o", "--output", required=True, metavar="CL.vtp",
                           help="output centerlines (.vtp .vtk .npz .csv)")
        if name == "mesh":
            from vascfem.app.mesh_command import add_options

            add_options(p)
        if name == "batch":
            p.add_argument("cases", help="CASES.toml: [defaults] and [[case]] entries (see vascfem.app.batch)")
            p.add_argument("-o", "--output", default="vascfem-batch", help="output folder (default vascfem-batch)")
            p.add_argument("--workers", type=int, default=2, help="local Dask workers (default 2)")
            p.add_argument("--scheduler", default=None, help="address of an existing Dask scheduler, tcp://host:port")
            p.add_argument("--timeout", type=float, default=1800.0, help="seconds per case attempt (default 1800)")
        if name == "verify":
            from vascfem.app.verify_command import add_options as add_verify_options

            add_verify_options(p)
        if name == "demo":
            p.add_argument("-o", "--output", default="vascfem-demo", help="output folder (default vascfem-demo)")
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        summary, text = args.func(args)
    except VascfemError as err:
        print(f"vascfem {args.command}: error: {err}", file=sys.stderr)
        return err.exit_code
    except KeyboardInterrupt:
        print(f"vascfem {args.command}: interrupted", file=sys.stderr)
        return 130
    except Exception as err:  # a bug of ours: say so plainly, keep the traceback for those who ask
        if os.environ.get("VASCFEM_DEBUG"):
            traceback.print_exc()
        print(f"vascfem {args.command}: internal error: {type(err).__name__}: {err}. "
              "This is a bug in vascfem; rerun with VASCFEM_DEBUG=1 for details and report it.",
              file=sys.stderr)
        return 1
    if args.json in (True, "-"):
        print(json.dumps(summary, indent=2, default=_jsonable))
    else:
        print(text)
    return 0


def _jsonable(value):
    """Make numpy scalars and arrays printable as JSON."""
    import numpy as np

    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return str(value)


if __name__ == "__main__":
    sys.exit(main())
