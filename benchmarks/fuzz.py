"""The long fuzz run: hundreds of corrupted shared surfaces through `vascfem info` and `vascfem mesh`
(the generators of tests/fuzz_cases.py), counted by outcome. Results: benchmarks/README.md.

    python benchmarks/fuzz.py --check 300 --file 150 --mesh 60 -o fuzz.json
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from fuzz_cases import case_from_seed, run_case  # noqa: E402

DATA = Path(os.environ.get("VASCFEM_DATA", ROOT.parent / "shared" / "data"))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    for kind, n in (("check", 300), ("file", 150), ("mesh", 60)):
        parser.add_argument(f"--{kind}", type=int, default=n, help=f"number of {kind} cases (default {n})")
    parser.add_argument("--first-seed", type=int, default=1000, help="seeds start here (CI runs 0..35)")
    parser.add_argument("-o", "--output", default=None, help="write the counts and every violation as JSON")
    args = parser.parse_args()
    counts, violations, messages = collections.Counter(), [], collections.Counter()
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as folder:
        for kind in ("check", "file", "mesh"):
            for seed in range(args.first_seed, args.first_seed + getattr(args, kind)):
                case = case_from_seed(seed, kind)
                outcome = run_case(case, DATA, Path(folder) / f"{kind}{seed}")
                counts[(kind, outcome["exit"])] += 1
                counts["violations"] += bool(outcome["violations"])
                counts["internal errors"] += outcome["exit"] == 1
                counts["outputs left on failure"] += any("left on failure" in v for v in outcome["violations"])
                messages[outcome["message"].split(": error: ")[-1].split(";")[0][-90:] if outcome["exit"] else "ok"] += 1
                if outcome["violations"]:
                    violations.append({"case": case, **outcome})
                    print("VIOLATION", case, outcome, flush=True)
    result = {"machine": f"{platform.node()} {platform.machine()} {os.cpu_count()} cores, Python {platform.python_version()}",
              "date": time.strftime("%Y-%m-%d"), "seconds": round(time.perf_counter() - t0, 1),
              "cases": sum(v for k, v in counts.items() if isinstance(k, tuple)),
              "by_kind_and_exit": {f"{k[0]} exit {k[1]}": v for k, v in sorted((k, v) for k, v in counts.items() if isinstance(k, tuple))},
              "violations": counts["violations"], "internal_errors": counts["internal errors"],
              "outputs_left_on_failure": counts["outputs left on failure"],
              "top_messages": messages.most_common(25), "violating_cases": violations}
    text = json.dumps(result, indent=1, default=str)
    if args.output:
        Path(args.output).write_text(text)
    print(json.dumps({k: v for k, v in result.items() if k != "violating_cases"}, indent=1, default=str))


if __name__ == "__main__":
    main()
