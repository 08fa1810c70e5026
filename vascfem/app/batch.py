"""`vascfem batch`: mesh a population of vessels on Dask distributed.

CASES.toml:

    [defaults]            # MeshOptions fields shared by every case
    rel = 0.3
    boundary_layer = 3

    [[case]]
    name = "carotid"      # unique; names the output files
    surface = "data/carotid_bifurcation.stl"   # relative to the CASES.toml folder
    scale = 1000          # any MeshOptions field overrides the defaults
    output = "msh"        # output suffix: msh (default), xdmf, h5, vtu

Each case runs `vascfem mesh` in its own child process (Gmsh keeps global state and TetGen can
crash), inside a Dask task, with a timeout; a failed case is retried once with the fallback
options (FALLBACK). Every case leaves `OUT/status/NAME.json`; `OUT/summary.csv` has one row per
case. A rerun skips the cases whose status is "ok" and whose output file exists. A case whose
Dask worker dies (SIGKILL, out of memory) is marked failed with that reason while the others go
on (the scheduler does not hand it to another worker); the meshing child dies with its worker.
"""

from __future__ import annotations

import csv
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

from vascfem.base.atomic import atomic_output
from vascfem.errors import BadInputError
from vascfem.pipeline import MeshOptions, read_toml

FALLBACK = {"boundary_layer": 2, "bl_thickness": 0.15}
"""Options changed for the one retry of a failed case: a thinner layer with fewer sublayers."""

SUMMARY_COLUMNS = ["name", "status", "attempts", "seconds", "points", "cells", "output", "message"]


def read_cases(path) -> list[dict]:
    """Return the cases of a CASES.toml, each with its merged options, surface and output paths resolved."""
    path = Path(path)
    data = read_toml(path, "cases file")
    defaults = data.get("defaults", {})
    cases = data.get("case", [])
    if not cases:
        raise BadInputError(f"{path}: no [[case]] entries; each needs at least name and surface")
    seen, result = set(), []
    for i, case in enumerate(cases):
        case = dict(case)
        name, surface = case.pop("name", None), case.pop("surface", None)
        suffix = case.pop("output", "msh").lstrip(".")
        if not name or not surface:
            raise BadInputError(f"{path}: case {i + 1} needs both 'name' and 'surface'")
        if name in seen:
            raise BadInputError(f"{path}: case name '{name}' is used twice")
        seen.add(name)
        options = {**defaults, **case}
        MeshOptions.from_dict(options, source=f"{path} case '{name}'")
        result.append({"name": name, "surface": str((path.parent / surface).resolve()),
                       "suffix": suffix, "options": options})
    return result


def run_case(case: dict, out_dir: str, timeout: float) -> dict:
    """Return the status of one case, meshed in a child process; retried once with FALLBACK."""
    out = Path(out_dir)
    status = {"name": case["name"], "surface": case["surface"], "attempts": 0, "status": "failed"}
    t0 = time.perf_counter()
    for options in (case["options"], {**case["options"], **FALLBACK}):
        status["attempts"] += 1
        config = out / "cases" / f"{case['name']}.attempt{status['attempts']}.toml"
        config.write_text("".join(f"{k} = {json.dumps(v)}\n" for k, v in options.items()))
        output = out / f"{case['name']}.{case['suffix']}"
        cmd = [sys.executable, "-m", "vascfem.app.cli", "mesh", case["surface"], "-o", str(output),
               "--config", str(config), "--json"]
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, preexec_fn=_die_with_parent)
        except subprocess.TimeoutExpired:
            status.update(exit_code=None, message=f"timed out after {timeout:.0f} s")
            continue
        status["exit_code"] = proc.returncode
        if proc.returncode < 0:
            status["message"] = (f"the meshing process was killed by {signal.Signals(-proc.returncode).name} "
                                 "(out of memory? try a larger rel or a lower max_cells)")
            continue
        if proc.returncode == 0:
            summary = json.loads(proc.stdout)
            status.update(status="ok", output=str(output), message="", points=summary["points"],
                          cells=sum(summary["cells"].values()), summary=summary, options=options)
            break
        status["message"] = (proc.stderr.strip().splitlines() or ["no message"])[-1]
        if proc.returncode == 2:
            break  # bad input: a retry with other meshing options cannot help
    status["seconds"] = round(time.perf_counter() - t0, 2)
    write_status(out, status)
    return status


def write_status(out: Path, status: dict) -> None:
    """Write OUT/status/NAME.json atomically."""
    with atomic_output(out / "status" / f"{status['name']}.json") as tmp:
        tmp.write_text(json.dumps(status, indent=2))


def _die_with_parent() -> None:
    """In the meshing child: ask Linux to SIGKILL it when its parent (the Dask worker) dies, so a killed
    worker leaves no orphan that would still write the case's output."""
    import ctypes

    try:
        ctypes.CDLL(None).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def is_done(case: dict, out_dir: Path) -> bool:
    """Return True when the case has an "ok" status and its output file exists."""
    path = out_dir / "status" / f"{case['name']}.json"
    if not path.is_file():
        return False
    status = json.loads(path.read_text())
    return status.get("status") == "ok" and Path(status.get("output", "")).is_file()


def run_batch(cases_file, out_dir, workers: int = 2, scheduler: str | None = None,
              timeout: float = 1800.0) -> list[dict]:
    """Return the status of every case after meshing the pending ones on Dask; writes summary.csv."""
    from dask.distributed import Client, LocalCluster

    cases = read_cases(cases_file)
    out = Path(out_dir)
    for sub in ("", "status", "cases"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    pending = [c for c in cases if not is_done(c, out)]
    if pending:
        if scheduler:
            client = Client(scheduler)
        else:
            import dask

            with dask.config.set({"distributed.scheduler.allowed-failures": 0}):  # a dead worker fails its case
                cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                       dashboard_address=None)
            client = Client(cluster)
        try:
            futures = client.map(run_case, pending, out_dir=str(out.resolve()), timeout=timeout,
                                 pure=False, key=[f"case-{c['name']}" for c in pending])
            for case, future in zip(pending, futures):
                if future.exception() is not None:  # the worker died (SIGKILL, out of memory): its case alone fails
                    write_status(out, {"name": case["name"], "surface": case["surface"], "status": "failed",
                                       "attempts": 1, "exit_code": None,
                                       "message": f"the Dask worker running it died ({type(future.exception()).__name__}: "
                                                  f"{future.exception()}); rerun to retry"})
        finally:
            client.close()
            if not scheduler:
                cluster.close()
    statuses = []
    for c in cases:
        status = json.loads((out / "status" / f"{c['name']}.json").read_text())
        status["skipped"] = c not in pending
        statuses.append(status)
    write_summary(out / "summary.csv", statuses)
    return statuses


def write_summary(path: Path, statuses: list[dict]) -> None:
    """Write one CSV row per case (SUMMARY_COLUMNS)."""
    with atomic_output(path) as tmp, open(tmp, "w", newline="") as f:
        writer = csv.DictWriter(f, SUMMARY_COLUMNS, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(statuses)
