"""Accuracy of the DP solvers against the discounted CARE on linear-quadratic problems, and its order.

Usage::

    python benchmarks/accuracy.py                                   # both problems, both solvers
    python benchmarks/accuracy.py --problems lq2 --points 11 21 41 81
    python benchmarks/accuracy.py --variants courant=0.5 interpolation=multilinear --no-paper
    python benchmarks/accuracy.py --json benchmarks/accuracy.json

Two problems whose exact value is ``x' P x`` with ``P`` from the discounted CARE (``A - lambda/2 I``,
``lambda = -ln(gamma) / dt``), input limits inactive inside ``state_bounds`` (``lq_problems.py``):

- ``lq2``: the linear-quadratic check of ``tests/test_semi_lagrangian.py`` (an unstable 2-state
  system, one input), solved jointly;
- ``lq4``: two decoupled damped double integrators (4 states, 2 inputs), solved by the decomposition
  that matches the blocks, so that each node's value is its block's ``x' P_i x`` exactly.

For each grid (``--points`` per state) the script solves with the semi-Lagrangian solver (the default
settings, and each ``--variants`` entry with one change) and with the paper scheme (``method="paper"``),
each seeded, and prints the wall time and two errors over the grid nodes inside ``state_bounds``: the
largest absolute error relative to the largest exact value there (the test's figure) and the mean
absolute error relative to the mean exact value. The observed order is ``log(e_k / e_{k+1}) /
log(s_k / s_{k+1})`` over consecutive grids (``s`` the spacing). Last, the equal-time comparison: for
each paper-scheme run, the semi-Lagrangian error at the same wall time, interpolated log-log between
its runs on either side (or the error of its slowest run that is still faster, when none is slower). For
every pair of grids ``n`` and ``(n + 1) / 2`` of a semi-Lagrangian label, the Richardson combination ``2 V_n -
V_(n+1)/2`` at the coarse grid's nodes is measured too (it cancels a first-order error term).
Timings are wall seconds of this process; on a shared machine they move with the load, so compare
the solvers within one run.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np
from key_values import key_values
from lq_problems import PROBLEMS, block_values

from decomp_gym.io import atomic_path
from decomp_gym.synthesis import solve
from decomp_gym.systems.problem import ControlProblem


def errors(system: ControlProblem, policy) -> dict:
    """Largest and mean absolute value error over the grid nodes inside ``state_bounds``, relative to the exact
    value's largest and mean there, over every node of the policy (pooled)."""
    diff, exact = [], []
    for sol in policy.solutions:
        x = sol.grid.points()
        bounds = system.state_bounds[list(sol.grid.dims)]
        inside = np.all((x >= bounds[:, 0] - 1e-12) & (x <= bounds[:, 1] + 1e-12), axis=1)
        P = block_values(system, sol.grid.dims, sol.inputs)
        truth = np.einsum("gi,ij,gj->g", x, P, x)[inside]
        diff.append(sol.value[inside] - truth)
        exact.append(truth)
    diff, exact = np.concatenate(diff), np.concatenate(exact)
    return {
        "max_error": float(np.abs(diff).max() / exact.max()),
        "mean_error": float(np.abs(diff).mean() / exact.mean()),
        "mean_bias": float(diff.mean() / exact.mean()),
    }


def run(problem: str, points: int, options: dict, keep: dict | None = None) -> dict:
    system, tree = PROBLEMS[problem](points)
    start = time.perf_counter()
    policy = solve(system, tree, seed=0, **options)
    wall = time.perf_counter() - start
    if keep is not None:
        keep[points] = (system, policy)
    return {
        "points": points,
        "spacing": float(system.limits[0, 1] - system.limits[0, 0]) / (points - 1),
        "wall": wall,
        "converged": all(s.converged for s in policy.solutions),
        "iterations": [s.iterations for s in policy.solutions],
        **errors(system, policy),
    }


def richardson(solved: dict) -> list[dict]:
    """``2 V_fine - V_coarse`` at the coarse grid's nodes, for every pair of grids ``n`` and ``(n + 1) / 2`` solved.

    A first-order error ``V_h = V + C h + O(h^2)`` cancels in that combination; the coarse grid's nodes are the
    fine grid's even ones. The errors are taken as :func:`errors` takes them, over the coarse nodes."""
    rows = []
    for fine in sorted(solved):
        coarse = (fine + 1) // 2
        if fine % 2 == 0 or coarse not in solved:
            continue
        system, fine_policy = solved[fine]
        _, coarse_policy = solved[coarse]
        diff, exact = [], []
        for f, c in zip(fine_policy.solutions, coarse_policy.solutions):
            even = f.value.reshape(f.grid.shape)[tuple(slice(None, None, 2) for _ in f.grid.shape)].reshape(-1)
            x = c.grid.points()
            bounds = system.state_bounds[list(c.grid.dims)]
            inside = np.all((x >= bounds[:, 0] - 1e-12) & (x <= bounds[:, 1] + 1e-12), axis=1)
            P = block_values(system, c.grid.dims, c.inputs)
            truth = np.einsum("gi,ij,gj->g", x, P, x)[inside]
            diff.append((2 * even - c.value)[inside] - truth)
            exact.append(truth)
        diff, exact = np.concatenate(diff), np.concatenate(exact)
        rows.append(
            {
                "points": fine,
                "coarse_points": coarse,
                "spacing": float(system.limits[0, 1] - system.limits[0, 0]) / (fine - 1),
                "max_error": float(np.abs(diff).max() / exact.max()),
                "mean_error": float(np.abs(diff).mean() / exact.mean()),
            }
        )
    return rows


def orders(rows: list[dict], key: str) -> list[float]:
    return [float(np.log(a[key] / b[key]) / np.log(a["spacing"] / b["spacing"])) for a, b in zip(rows[:-1], rows[1:])]


def error_at(rows: list[dict], seconds: float, key: str) -> float:
    """The error of the runs ``rows`` at ``seconds`` of wall time, log-log interpolated between neighbours."""
    ordered = sorted(rows, key=lambda r: r["wall"])
    faster = [r for r in ordered if r["wall"] <= seconds]
    slower = [r for r in ordered if r["wall"] > seconds]
    if not faster:
        return float("nan")
    if not slower:
        return min(r[key] for r in faster)
    a, b = faster[-1], slower[0]
    t = np.log(seconds / a["wall"]) / np.log(b["wall"] / a["wall"])
    return float(np.exp((1 - t) * np.log(a[key]) + t * np.log(b[key])))


DEFAULT_POINTS = {"lq2": [11, 21, 41, 81], "lq4": [16, 31, 61]}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--problems", nargs="+", choices=list(PROBLEMS), default=list(PROBLEMS))
    parser.add_argument("--points", type=int, nargs="+", help="grid points per state (default: per problem)")
    parser.add_argument("--set", nargs="+", metavar="KEY=VALUE", help="settings of every semi-Lagrangian run")
    parser.add_argument("--variants", nargs="+", default=[], metavar="KEY=VALUE", help="extra semi-Lagrangian runs")
    parser.add_argument("--no-paper", action="store_true", help="skip the paper scheme")
    parser.add_argument("--paper-points", type=int, nargs="+", help="grids of the paper scheme (default: --points)")
    parser.add_argument("--json", help="write the figures to this JSON file (atomically)")
    args = parser.parse_args(argv)
    common = key_values(args.set)
    out: dict = {}
    for problem in args.problems:
        grids = args.points or DEFAULT_POINTS[problem]
        run(problem, min(grids), {"max_iter": 2})  # loads (or compiles) the compiled loops outside the timings
        run(problem, min(grids), {"max_iter": 2, "method": "paper"})
        labels = [("semi_lagrangian", common)] + [(v, {**common, **key_values([v])}) for v in args.variants]
        if not args.no_paper:
            labels.append(("paper", {"method": "paper"}))
        out[problem] = {}
        for label, options in labels:
            rows, solved = [], {}
            for points in args.paper_points or grids if label == "paper" else grids:
                row = run(problem, points, options, solved)
                rows.append(row)
                print(
                    f"{problem} {label:>24} {points:4d} points: {row['wall']:8.2f} s, max error {row['max_error']:.4f}, "
                    f"mean error {row['mean_error']:.4f} (bias {row['mean_bias']:+.4f}), converged {row['converged']}, "
                    f"iterations {row['iterations']}",
                    flush=True,
                )
            entry = {"options": options, "runs": rows}
            if len(rows) > 1:
                entry["order_max"] = orders(rows, "max_error")
                entry["order_mean"] = orders(rows, "mean_error")
                print(
                    f"{problem} {label:>24} observed order: max {np.round(entry['order_max'], 2).tolist()}, "
                    f"mean {np.round(entry['order_mean'], 2).tolist()}",
                    flush=True,
                )
            extrapolated = richardson(solved) if label != "paper" else []
            if extrapolated:
                entry["richardson"] = extrapolated
                for row in extrapolated:
                    print(
                        f"{problem} {label:>24} Richardson {row['coarse_points']}/{row['points']} points: max error "
                        f"{row['max_error']:.4f}, mean error {row['mean_error']:.4f}",
                        flush=True,
                    )
                if len(extrapolated) > 1:
                    entry["richardson_order_mean"] = orders(extrapolated, "mean_error")
            out[problem][label] = entry
        if "paper" in out[problem]:
            sl_rows = out[problem]["semi_lagrangian"]["runs"]
            for row in out[problem]["paper"]["runs"]:
                same = next((r for r in sl_rows if r["points"] == row["points"]), None)
                at = error_at(sl_rows, row["wall"], "mean_error")
                row["semi_lagrangian_same_grid"] = None if same is None else same["mean_error"]
                row["semi_lagrangian_same_time"] = at
                print(
                    f"{problem} paper {row['points']} points, {row['wall']:.2f} s: mean error {row['mean_error']:.4f}; "
                    f"semi-Lagrangian on the same grid {same['mean_error'] if same else float('nan'):.4f}, "
                    f"at the same wall time {at:.4f}",
                    flush=True,
                )
    if args.json:
        with atomic_path(args.json) as tmp, open(tmp, "w") as handle:
            json.dump(out, handle, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
