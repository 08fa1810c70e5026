"""`vascfem mesh`: options (one flag per declared parameter), progress per stage, verification, export."""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import NamedTuple

from vascfem.app.flags import FORMAT_PARAMS, add_surface_command, check_output_suffix, format_of, options_from_args
from vascfem.boundaries import format_boundaries
from vascfem.errors import BadInputError, VerificationError
from vascfem.pipeline import GROUPS, STAGE_NAMES, mesh_vessel

OUTPUT_SUFFIXES = (".msh", ".xdmf", ".h5", ".vtu", ".vtkhdf")
OUTPUT_FOLDERS = ("mesh-complete",)
"""Outputs that are folders, named by their folder (svMultiPhysics' DIR/mesh-complete)."""


def add_options(p: argparse.ArgumentParser) -> None:
    """Add SURFACE, -o, --config, --report and one flag per parameter of every stage (`vascfem.pipeline.GROUPS`)."""
    p.add_argument("-o", "--output", required=True, action="append",
                   help=f"output mesh ({' '.join(OUTPUT_SUFFIXES)}, or DIR/mesh-complete for svMultiPhysics); "
                        "repeat for several formats")
    p.add_argument("--report", help="also write the verification report (.html or .json)")
    add_surface_command(p, STAGE_NAMES[-1], GROUPS)


def run(args, mesh=mesh_vessel):
    """Run the pipeline on args.surface and write args.output; return (summary, text).

    `mesh(surface, options, progress=...)` makes the MeshModel (`vascfem adapt` gives its own)."""
    outputs = [check_output_suffix(o, OUTPUT_SUFFIXES, "meshes", OUTPUT_FOLDERS) for o in args.output]
    check_format_flags(args, outputs)
    for out in outputs:
        if out.suffix.lower() == ".xdmf" and out.with_suffix(".h5") in outputs:
            raise BadInputError(f"{out} keeps its heavy data in {out.with_suffix('.h5')}, which is also asked "
                                "for as a native .h5 output; give one of them another name")
    options = options_from_args(args)
    from vascfem.base.guards import time_limit

    with time_limit(options.timeout, hard=True):  # the whole run, writes included
        return _run(args, options, outputs, mesh)


def check_format_flags(args, outputs: list[Path]) -> None:
    """BadInputError when a flag of a file format (--ascii, --xdmf-profile, ...) is given and no output has
    that format: an option that would be silently ignored (a mesh-complete folder takes none)."""
    kinds = {o.name if o.name in OUTPUT_FOLDERS else o.suffix.lower() for o in outputs}
    stray = [p for p in FORMAT_PARAMS if getattr(args, p.name, None) is not None and format_of(p.name) not in kinds]
    if stray:
        raise BadInputError("; ".join(f"{p.flag} applies to {format_of(p.name)} output, which no -o asks for"
                                      for p in stray) + f" (outputs: {', '.join(sorted(kinds))}; "
                            "mesh-complete takes no options); drop the flag or add such an output")


def _run(args, options, outputs: list[Path], mesh=mesh_vessel):
    """Return (summary, text) of the pipeline, verification and writes (`run` without the time limit)."""
    stages = _Progress(quiet=args.json)
    try:
        return _mesh_and_write(args, options, outputs, stages, mesh)
    finally:
        stages.stop()


def _mesh_and_write(args, options, outputs, stages, mesh=mesh_vessel) -> tuple[dict, str]:
    from vascfem.base.memory import CHILD_PEAKS, span

    children_before = len(CHILD_PEAKS)  # a library process may run several meshes: this run's children only
    model = mesh(args.surface, options, progress=stages.start)
    stages.start("verify")
    with span() as verified:
        verdict = verify(model, args.report, str(args.surface))
    if not verdict.passed and not options.allow_invalid:
        stages.done()
        from verification.report import failure_message

        raise VerificationError(
            f"{failure_message(verdict.report)}. Not written to {', '.join(map(str, outputs))}; "
            "run with --report F.html to see where, or --allow-invalid to write it anyway")
    from vascfem.base.guards import check_deadline

    check_deadline()  # the verification above may have run past it
    from exporters import write_model  # vtk and h5py load only when a mesh is written

    stages.start("write")
    with span() as written:
        boundaries = None  # the first write integrates them (beside a .msh's, in a second thread)
        for out in outputs:
            boundaries = write_model(out, model, boundaries=boundaries, probes=options.probes,
                                     **writer_options(out, options, model.volume))
    stages.done()
    summary = _summary(model, verdict, outputs) | {"boundaries": boundaries, "after_stages": _spans(verified, written, children_before)}
    return summary, _text(summary)


class Verdict(NamedTuple):
    """The verification of a mesh before it is written."""

    passed: bool
    failed: list[str]
    """Names of the failed gates."""
    by: str
    """What decided: the full report, the quadratic stage's certification, or the Jacobian suite."""
    report: dict
    """The report (or the gates) in the shape `verification.report.failure_message` reads."""


def verify(model, report_path: str | None, source: str) -> Verdict:
    """Return the verification of model.volume.

    With a report path, every suite and gate of `verification.report` runs and the report is
    written. Without one only the validity gate is needed, and for order 2 the quadratic stage has
    already certified every element by its Bézier bounds (it raises otherwise), so it is not
    computed twice; an order-1 mesh gets the Jacobian suite.
    """
    if report_path:
        from verification.report import build_report, write_report

        report = build_report(model.volume, reference=model.capped, sizing=model.sizing, log=model.log, source=source)
        write_report(report_path, report, mesh=model.volume)
        return Verdict(report["passed"], report["failed"], "verification.report (every gate)", report)
    if model.volume.order == 2:
        return Verdict(True, [], "quadratic stage: certified Bezier bounds of det J > 0", {"gates": []})
    from verification.jacobian import jacobian_suite

    suite = jacobian_suite(model.volume)
    return Verdict(suite["valid"], [] if suite["valid"] else ["jacobian"], "verification.jacobian suite",
                   {"gates": [_jacobian_gate(suite)]})


def _jacobian_gate(suite: dict) -> dict:
    """Return the Jacobian suite as a gate in the shape `failure_message` reads."""
    items = [{"items": b["cell_type"], "index": i, "location": c}
             for b in suite["blocks"] for i, c in zip(b["invalid_cells"], b["invalid_centroids"])]
    worst = min((b["min_det_jacobian"] for b in suite["blocks"]), default=0.0)
    return {"name": "jacobian", "passed": suite["valid"], "rule": "certified det J lower bound > 0",
            "value": worst, "failures": suite["invalid"], "items": items}


def writer_options(out: Path, options, mesh) -> dict:
    """Return the exporter options for this output suffix (from the `output` parameters)."""
    suffix = out.suffix.lower()
    if suffix == ".xdmf":
        has_prisms = any(b.type.startswith("wedge") for b in mesh.cells)
        return {"profile": options.xdmf_profile, "split_prisms": has_prisms and options.xdmf_profile == "fenics",
                "layout": options.xdmf_layout}
    if suffix == ".vtkhdf":
        return {"profile": options.vtkhdf_profile}
    if suffix == ".msh":
        return {"binary": not options.ascii and options.msh_version == "4.1", "version": options.msh_version}
    return {}


def _spans(verified: dict, written: dict, children_before: int) -> list[dict]:
    """Return the verification's and the writes' seconds and peak memory, in the shape of a stage's entry,
    with the largest own peak of the core mesher's child processes of the run (`vascfem.base.memory`)."""
    from vascfem.base.memory import children_peak_mb

    return [{"name": "verify", "seconds": round(verified["seconds"], 3), "peak_mb": verified["peak_mb"]},
            {"name": "write", "seconds": round(written["seconds"], 3), "peak_mb": written["peak_mb"]},
            {"name": "children", "peak_mb": children_peak_mb(children_before)}]


def _summary(model, verdict: Verdict, outputs) -> dict:
    vol = model.volume
    return {
        "outputs": [str(o) for o in outputs],
        "order": vol.order,
        "points": len(vol.points),
        "cells": {b.type: len(b.data) for b in vol.cells},
        "facets": {b.type: len(b.data) for b in vol.facets},
        "boundary_ids": {str(k): v for k, v in model.facet_names.items()},
        "stages": [{"name": r.name, "seconds": round(r.seconds, 3), "peak_mb": r.peak_mb, **r.counts} for r in model.log],
        "seconds": round(sum(r.seconds for r in model.log), 3),
        "warnings": model.warnings,
        "verification": {"passed": verdict.passed, "failed": verdict.failed, "by": verdict.by},
    }


def _text(summary: dict) -> str:
    lines = [f"wrote {', '.join(summary['outputs'])} (order {summary['order']}, {summary['points']} points)"]
    lines += [f"  {k}: {v}" for k, v in {**summary["cells"], **summary["facets"]}.items()]
    lines.append("  boundary ids: " + ", ".join(f"{k} {v}" for k, v in summary["boundary_ids"].items()))
    if "boundaries" in summary:
        lines += ["  " + line for line in format_boundaries(summary["boundaries"]).splitlines()]
    lines += [f"  {s['name']:<12} {s['seconds']:8.2f} s" for s in summary["stages"]]
    lines.append(f"  total        {summary['seconds']:8.2f} s")
    lines += [f"warning: {w}" for w in summary["warnings"]]
    return "\n".join(lines)


class _Progress:
    """Progress on stderr: while a stage runs, a spinner with its elapsed time; when it ends, one line
    with its time. Silent with --json or when stderr is not a terminal (a log file or a pipe gets
    the summary and the errors only)."""

    def __init__(self, quiet: bool, console=None):
        import sys

        self.quiet = quiet or not (console.is_terminal if console else sys.stderr.isatty())
        if console is None and not self.quiet:  # rich only for a terminal (its import costs ~40 ms)
            from rich.console import Console

            console = Console(stderr=True)
        self.console = console
        self.name, self.t0, self.live = None, 0.0, None

    def start(self, name: str) -> None:
        self.done()
        self.name, self.t0 = name, time.perf_counter()
        if not self.quiet:
            from rich.progress import Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

            self.live = Progress(SpinnerColumn(), TextColumn("[bold]{task.description}"), TimeElapsedColumn(),
                                 console=self.console, transient=True)
            self.live.add_task(name, total=None)
            self.live.start()

    def done(self) -> None:
        """End the running stage with its line: ✓ name, seconds."""
        name = self.name
        self.stop()
        if name and not self.quiet:
            self.console.print(f"[green]✓[/green] {name:<12} {time.perf_counter() - self.t0:6.2f} s")

    def stop(self) -> None:
        """Stop the spinner and forget the running stage without a line (a failed stage gets its error instead)."""
        if self.live is not None:
            self.live.stop()
            self.live = None
        self.name = None
