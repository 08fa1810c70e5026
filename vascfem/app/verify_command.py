"""`vascfem verify MESH`: read a volume mesh (ours or another tool's), run every suite that applies,
print a summary, write the JSON / HTML report; exit 4 when a gate fails."""

from __future__ import annotations

import argparse
import json
import sys

from vascfem.errors import VerificationError

from verification.gates import DEFAULT_THRESHOLDS


def _threshold(text: str) -> float | None:
    """Return a threshold from the command line: a number, or None for "off"."""
    if text.lower() in ("off", "none"):
        return None
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number or 'off', got '{text}'") from None


def add_options(p: argparse.ArgumentParser) -> None:
    """Add the verify arguments: the mesh, the reference, outputs, and one flag per gate threshold."""
    p.add_argument("mesh", help="volume mesh (.msh .vtu .xdmf .h5), linear or quadratic tet/prism")
    p.add_argument("--reference", metavar="T0", help="reference lumen surface to measure the wall deviation against")
    p.add_argument("--scale", type=float, default=1.0, help="multiply the coordinates of MESH and T0 by S")
    p.add_argument("--edge-length", type=float, default=None, metavar="L",
                   help="target edge length for the size conformity (default: T0's TargetEdgeLength data if any)")
    p.add_argument("--json", nargs="?", const="-", default=None, metavar="F",
                   help="write the JSON report to F; without F (or F = -) print it instead of the summary")
    p.add_argument("--report", metavar="F.html", help="write the HTML report (plots, gates, worst elements)")
    for key, default in DEFAULT_THRESHOLDS.items():
        p.add_argument("--" + key.replace("_", "-"), type=_threshold, default=default, metavar="X",
                       help=f"gate threshold (default {default if default is not None else 'off'}; 'off' disables)")


def read_mesh(path, scale: float = 1.0):
    """Return the VolumeMesh in `path` (by suffix, through exporters.read), coordinates × scale."""
    from exporters import read

    from vascfem.surface import io as surface_io

    scale = surface_io.PARAMS["scale"].checked(scale)
    mesh = read(path)
    mesh.points = mesh.points * scale
    return mesh


def run(args):
    """Run `vascfem verify`; return (summary, text) or raise VerificationError after writing the reports."""
    from vascfem.surface.io import read_surface

    from verification.report import build_report, failure_message, write_html, write_json

    mesh = read_mesh(args.mesh, args.scale)
    reference = read_surface(args.reference, scale=args.scale) if args.reference else None
    thresholds = {k: getattr(args, k) for k in DEFAULT_THRESHOLDS}
    sizing = args.edge_length
    if sizing is None and reference is not None:
        sizing = reference.point_data.get("TargetEdgeLength")  # a `vascfem remesh` output carries its target
    report = build_report(mesh, reference=reference, sizing=sizing, thresholds=thresholds, source=str(args.mesh))
    if args.json not in (None, "-"):
        write_json(args.json, report)
    if args.report:
        write_html(args.report, report, mesh)
    text = summary_text(report)
    if not report["passed"]:
        print(json.dumps(report, indent=2) if args.json == "-" else text)
        sys.stdout.flush()
        raise VerificationError(failure_message(report) + ". See --report F.html for every failing element")
    return report, text


def summary_text(report: dict) -> str:
    """Return the human summary: counts, volume, every active gate, the main metrics."""
    mesh = report["mesh"]
    lines = [f"{report['source']}: order {mesh['order']}, {mesh['points']} points, "
             + ", ".join(f"{n} {t}" for t, n in {**mesh["cells"], **mesh["facets"]}.items()),
             f"  volume {mesh['volume']:.6g}" + (f", reference {mesh['reference_volume']:.6g} "
                                                 f"(error {mesh['volume_error']:+.3%})" if "reference_volume" in mesh else "")]
    for name, s in report["metrics"].items():
        if "min" in s:
            lines.append(f"  {name:<34} min {s['min']:<11.4g} median {s['median']:<11.4g} max {s['max']:.4g}")
    for g in report["gates"]:
        if g["passed"] is not None:
            lines.append(f"  gate {g['name']:<16} {g['rule']:<16} worst {g['value']:.4g}  "
                         f"{'pass' if g['passed'] else 'FAIL (%d)' % g['failures']}")
    lines += [f"  note: {n}" for n in report["notes"]]
    lines.append("PASSED" if report["passed"] else "FAILED: " + ", ".join(report["failed"]))
    return "\n".join(lines)
