"""The `vascfem` command line: one command, one subcommand per job (see README.md).

Each subcommand is a function `run_X(args) -> (summary dict, human text)`; `main` prints the
text (or the summary as JSON with --json) and maps vascfem's exceptions to exit codes:
0 success, 2 bad input or usage, 3 meshing failed, 4 the result failed verification.

The subcommands that read a surface run the pipeline's stages (`vascfem.pipeline.run_pipeline`) up
to the stage they need, and take the flags of exactly those stages' parameters (`vascfem.app.flags`).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import traceback

from vascfem.base import warmup
from vascfem.errors import MeshingError, VascfemError


def run_info(args):
    from vascfem.app.flags import options_from_args
    from vascfem.app.info import describe_surface, format_description

    summary = describe_surface(args.surface, options=options_from_args(args))
    return summary, format_description(summary)


def run_centerlines(args):
    from vascfem.app.flags import check_output_suffix, options_from_args
    from vascfem.centerlines.io import SUFFIXES, write_centerlines
    from vascfem.pipeline import run_pipeline

    output = check_output_suffix(args.output, SUFFIXES, "centerlines")
    model = run_pipeline(args.surface, options_from_args(args), until=args.until)
    cl, record = model.centerlines, model.log[-1]
    write_centerlines(output, cl)
    lengths = cl.line_lengths()
    summary = {"output": str(output), "lines": cl.n_lines, "points": len(cl.points),
               "line_lengths": lengths.tolist(), "radius_min": float(cl.radius.min()),
               "radius_max": float(cl.radius.max()), "seconds": record.seconds, "warnings": model.warnings}
    outlets = sorted((o for o in model.openings if o.role != "inlet"), key=lambda o: o.cap_id)
    text = "\n".join([f"wrote {output}: {cl.n_lines} centerline(s), {len(cl.points)} points, "
                      f"radius {cl.radius.min():.3g}-{cl.radius.max():.3g}, in {record.seconds:.1f} s"]
                     + [f"  line {k}: inlet -> {o.name}, {length:.2f} long" for k, (o, length) in
                        enumerate(zip(outlets, lengths))]
                     + [f"warning: {w}" for w in model.warnings])
    return summary, text


def run_remesh(args):
    from vascfem.app.flags import check_output_suffix, options_from_args
    from vascfem.pipeline import run_pipeline
    from vascfem.surface.io import WRITE_SUFFIXES, write_surface

    output = check_output_suffix(args.output, WRITE_SUFFIXES, "surfaces")
    model = run_pipeline(args.surface, options_from_args(args), until=args.until)
    write_surface(output, model.surface)
    s, seconds = model.remesh_stats, model.log[-1].seconds
    summary = {"output": str(output), "seconds": seconds, "warnings": model.warnings,
               **{k: v for k, v in s.as_dict().items() if k != "operations"}}
    text = "\n".join([f"wrote {output}: {s.triangles} triangles, {s.points} points in "
                      f"{seconds:.1f} s ({s.iterations} iterations)",
                      f"  f <= 1.2: {100 * s.share_f_le_1_2:.2f}% (max {s.max_f:.2f}); valence 6: "
                      f"{100 * s.share_valence_6:.1f}% (range {s.min_valence}-{s.max_valence})",
                      f"  edge / target: median {s.edge_ratio_median:.3f}, 5-95% {s.edge_ratio_p5_p95[0]:.2f}-"
                      f"{s.edge_ratio_p5_p95[1]:.2f}"] + [f"warning: {w}" for w in model.warnings])
    return summary, text


def run_mesh(args):
    from vascfem.app.mesh_command import run

    return run(args)


def run_adapt(args):
    from vascfem.app.adapt_command import run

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


def run_convert(args):
    from vascfem.app.convert_command import run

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
    "adapt": (run_adapt, "mesh the surface again, sized by the Hessian of a solution on an earlier mesh of it"),
    "batch": (run_batch, "mesh a population of vessels listed in CASES.toml on Dask"),
    "verify": (run_verify, "verify a volume mesh: Jacobians, quality, deviation from T0; JSON + HTML report"),
    "convert": (run_convert, "convert a volume mesh between .msh .xdmf .h5 .vtu .vtkhdf through vascfem's own "
                             "reader and writers (prism18 node order kept, unlike meshio)"),
    "demo": (run_demo, "run the whole pipeline on the built-in example vessel"),
}

SURFACE_COMMANDS = {"info": "extensions", "centerlines": "centerlines", "remesh": "remesh"}
"""Subcommand -> the last pipeline stage it runs (`mesh` runs them all, see mesh_command)."""


def build_parser() -> argparse.ArgumentParser:
    from vascfem.app.flags import add_surface_command

    parser = argparse.ArgumentParser(prog="vascfem", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (func, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.set_defaults(func=func)
        if name != "verify":
            p.add_argument("--json", action="store_true", help="print a machine-readable summary on stdout")
        if name in SURFACE_COMMANDS:
            add_surface_command(p, SURFACE_COMMANDS[name])
        if name == "remesh":
            p.add_argument("-o", "--output", required=True, metavar="OUT.vtp",
                           help="output surface (.vtp .ply .vtu keep CellEntityIds and TargetEdgeLength; .stl does not)")
        if name == "centerlines":
            p.add_argument("-o", "--output", required=True, metavar="CL.vtp",
                           help="output centerlines (.vtp .vtk .npz .csv)")
        if name == "mesh":
            from vascfem.app.mesh_command import add_options

            add_options(p)
        if name == "adapt":
            from vascfem.app.adapt_command import add_options as add_adapt_options

            add_adapt_options(p)
        if name == "batch":
            p.add_argument("cases", help="CASES.toml: [defaults] and [[case]] entries (see vascfem.app.batch)")
            p.add_argument("-o", "--output", default="vascfem-batch", help="output folder (default vascfem-batch)")
            p.add_argument("--workers", type=int, default=2, help="local Dask workers (default 2)")
            p.add_argument("--scheduler", default=None, help="address of an existing Dask scheduler, tcp://host:port")
            p.add_argument("--timeout", type=float, default=1800.0, help="seconds per case attempt (default 1800)")
        if name == "verify":
            from vascfem.app.verify_command import add_options as add_verify_options

            add_verify_options(p)
        if name == "convert":
            from vascfem.app.convert_command import add_options as add_convert_options

            add_convert_options(p)
        if name == "demo":
            p.add_argument("-o", "--output", default="vascfem-demo", help="output folder (default vascfem-demo)")
    return parser


def main(argv=None) -> int:
    """Run the command line `argv` (a list of words) and return its exit code; with argv None, run sys.argv's and
    end the process with its exit code (`exit_now`): the console script and `python -m vascfem.app.cli`."""
    if argv is None:
        exit_now(_main(sys.argv[1:]))
    return _main(argv)


def exit_now(code: int) -> None:
    """End the process with exit code `code` as the interpreter's exit does, less its teardown: every thread but
    this one joined (thread pools told to stop first), the atexit handlers run (the warm-up child stopped, the
    centerlines child reaped, temporary folders removed), stdout and stderr flushed, then os._exit. The teardown
    freed every object and module one by one, numba's compiled kernels included: 0.3-0.6 s after a mesh of
    cerebral_arteries was written. The files are closed by then (every writer closes its own)."""
    import atexit
    import threading

    shutdown = getattr(threading, "_shutdown", None)  # what Py_Finalize runs first (CPython 3.11-3.13 alike)
    if shutdown is None:
        sys.exit(code)
    shutdown()
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe (`vascfem ... | head`): the interpreter's own exit code then
            code = code or 120
    os._exit(code)


def _main(argv: list[str]) -> int:
    warmup.start(next((a for a in argv if not a.startswith("-")), ""))  # before build_parser's imports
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
