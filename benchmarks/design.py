"""Time to a verified policy: ``decomp-gym design`` on the paper's robots, against the issue's targets.

Usage::

    nice -n 10 python benchmarks/design.py --cases biped manipulator --out /tmp/design-bench
    nice -n 10 python benchmarks/design.py --cases quadcopter --out /tmp/design-bench     # up to an hour

Each case runs :func:`decomp_gym.workflow.design` with its settings into ``OUT/<case>`` (a folder that holds a
design is resumed), and prints the run's wall and CPU seconds (its worker processes' included) against its
time target, and the chosen policy's MuJoCo success against the joint LQR's from the same seeded starts (the
baseline flown in the same run), with the ratio of each to its target:

- ``biped``: ``--budget 180``; target: the run within 3 minutes, at least 95% success from 100 starts.
- ``quadcopter``: ``--budget 3600``, 60 starts; target: the run within an hour, success at least the joint
  LQR's minus 5 points.
- ``manipulator``: the defaults; no target: what it finds is reported as it is (under the spec's 1.5 rad/s rate
  box no decomposed policy is expected to swing up, and the run must then say that no verified decomposition
  was found).

The times are those of the machine the script runs on, loaded or not: the script prints the load average at the
start and the end of each case.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from decomp_gym.workflow import DesignConfig, design


@dataclass(frozen=True)
class Case:
    system: str
    options: dict = field(default_factory=dict)
    seconds: float | None = None  # the time target
    success: float | None = None  # the success target (absolute)
    below_lqr: float | None = None  # or: at least the joint LQR's minus this


CASES = {
    "biped": Case("biped", {"budget": 180.0}, seconds=180.0, success=0.95),
    "quadcopter": Case("quadcopter", {"budget": 3600.0, "starts": 60}, seconds=3600.0, below_lqr=0.05),
    "manipulator": Case("manipulator"),
}


def _cpu() -> float:
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def run(name: str, case: Case, out: Path, budget: float | None = None) -> dict:
    folder = out / name
    config = DesignConfig.from_options(**{**case.options, **({} if budget is None else {"budget": budget})})
    resume = (folder / "design.json").is_file()
    load0, t0, c0 = os.getloadavg()[0], time.perf_counter(), _cpu()
    result = design(case.system, folder, config, resume=resume, progress=lambda line: print(f"   {line}", flush=True))
    wall, cpu, load1 = time.perf_counter() - t0, _cpu() - c0, os.getloadavg()[0]
    doc = result.document
    loop, lqr = doc["chosen"]["closed_loop"], doc["references"]["joint LQR"]
    row = {
        "case": name,
        "wall": doc["elapsed"] if resume else wall,
        "budget": config.budget,
        "cpu": cpu,
        "load": (load0, load1),
        "simulator": doc["simulator"],
        "chosen": doc["chosen"]["tree"],
        "success": loop["success_rate"],
        "lqr_success": lqr["success_rate"],
        "mean_cost": loop["mean_cost"],
        "lqr_cost": lqr["mean_cost"],
        "verified": result.verified,
        "starts": loop["starts"],
        "heuristic": doc["references"].get("heuristic"),
    }
    if case.seconds is not None:
        row["time_ratio"] = row["wall"] / case.seconds
    needed = case.success if case.success is not None else None
    if case.below_lqr is not None:
        needed = lqr["success_rate"] - case.below_lqr
    if needed is not None:
        row["success_needed"] = needed
    row["met"] = (case.seconds is None or row["wall"] <= case.seconds) and (needed is None or row["success"] >= needed)
    return row


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", nargs="+", choices=list(CASES), default=["biped", "manipulator"])
    parser.add_argument("--out", required=True, help="folder of the design runs (one per case)")
    parser.add_argument("--json", help="write the rows to this JSON file")
    parser.add_argument(
        "--budget", type=float, help="every case's budget instead of its own (the targets stay the issue's)"
    )
    args = parser.parse_args(argv)
    out = Path(args.out)
    rows = []
    for name in args.cases:
        print(f"== {name}", flush=True)
        rows.append(run(name, CASES[name], out, args.budget))
    print(
        f"\n{'case':<12} {'wall s':>8} {'CPU s':>8} {'target':>8} {'ratio':>6} {'success':>8} {'LQR':>6} {'verified':>9}  met"
    )
    for r in rows:
        target = CASES[r["case"]].seconds
        print(
            f"{r['case']:<12} {r['wall']:>8.0f} {r['cpu']:>8.0f} {target or 0:>8.0f} {r.get('time_ratio', 0):>6.2f} "
            f"{100 * r['success']:>7.0f}% {100 * r['lqr_success']:>5.0f}% {str(r['verified']):>9}  "
            f"{'yes' if r['met'] else 'NO'} (load {r['load'][0]:.1f} -> {r['load'][1]:.1f}, {r['simulator']})"
        )
        print(f"{'':<12} chosen {r['chosen']}")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
