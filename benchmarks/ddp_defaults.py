"""The DDP estimate's defaults: the light defaults against the spec's, and the probes behind its time model.

Usage::

    python benchmarks/ddp_defaults.py --probe                     # seconds per step and iteration at 1, 4, 16 starts
    python benchmarks/ddp_defaults.py --compare manipulator       # default (light) against 16 starts x 4 s x 50
    python benchmarks/ddp_defaults.py --compare manipulator --baseline 4 4 10 --baseline 16 2 10 --no-defaults

``--compare`` (what DDP_TIME_MODEL is fitted to) scores the same trees (the paper's GA and MCTS manipulator trees by default, or ``--trees`` in the
paper's notation) with :func:`~decomp_gym.estimate.ddp_estimates` at its defaults for the system
(:func:`~decomp_gym.estimate.ddp.default_settings`) and at each ``--baseline`` (the spec's 16 starts x 4 s x 50
iterations by default), in the same run, and prints each tree's ``err_ddp``, success rate and rank under each,
the wall and CPU times, their ratios to the first and the projection of
:func:`~decomp_gym.estimate.ddp.projected_seconds`. ``--probe`` times iLQR iterations of the joint problem (a
fixed number: ``tol=0``) at several start counts and fits ``c_step + c_start_step * S`` seconds per step and
iteration. BLAS is pinned to one thread.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from threadpoolctl import threadpool_limits

from decomp_gym.estimate import ddp
from decomp_gym.estimate.closed_loop import draw_starts
from decomp_gym.systems import get_system
from decomp_gym.tree import parse_tree

TREES = {
    "manipulator": [
        "[pi_{tau_1}(theta_1, dtheta_1), pi_{tau_2}(theta_2, dtheta_2), pi_{tau_3}(theta_3, dtheta_3), "
        "pi_{tau_4}(theta_4, dtheta_4)]",
        "[pi_{tau_1, tau_2}(theta_1, theta_2, dtheta_1, dtheta_2), pi_{tau_3, tau_4}(theta_3, theta_4, dtheta_3, "
        "dtheta_4)]",
    ],
}


def probe(names: list[str], counts: list[int], seconds: float, iterations: int) -> None:
    rows, times = [], []
    for name in names:
        system = get_system(name)
        h, N, _ = ddp._steps(system, seconds, None)
        for S in counts:
            x0 = draw_starts(system, S, 0)
            ddp.solve_ddp(system, x0, seconds=2 * h, max_iter=1)  # warm the caches
            start = time.perf_counter()
            policy = ddp.solve_ddp(system, x0, seconds=seconds, max_iter=iterations, tol=0.0)
            wall = time.perf_counter() - start
            per = wall / (N * policy.iterations)
            rows.append((1.0, float(S)))
            times.append(per)
            print(
                f"{name:12s} S={S:3d} N={N:5d} {policy.iterations} iterations: {wall:7.2f} s, {per * 1e3:.3f} ms/step/it"
            )
    coef, *_ = np.linalg.lstsq(np.array(rows), np.array(times), rcond=None)
    print(f"fit: c_step = {coef[0]:.3g} s, c_start_step = {coef[1]:.3g} s (DDP_TIME_MODEL has {ddp.DDP_TIME_MODEL})")
    model = ddp.DDP_TIME_MODEL
    for (_, S), t in zip(rows, times):
        print(f"  S={S:3.0f}: model/measured {(model['c_step'] + model['c_start_step'] * S) / t:.2f}")


def _score(system, trees, **settings):
    start, cpu = time.perf_counter(), time.process_time()
    found = ddp.ddp_estimates(system, trees, **settings)
    return found, time.perf_counter() - start, time.process_time() - cpu


def compare(name: str, notations: list[str], baselines: list[tuple[int, float, int]], defaults_too: bool) -> None:
    system = get_system(name)
    trees = [parse_tree(t, system) for t in notations]
    defaults = ddp.default_settings(system)
    print(f"{name}: step {defaults['step'] * 1e3:g} ms; defaults {defaults}")
    runs = [("defaults", {})] if defaults_too else []
    runs += [
        (f"{b[0]} starts x {b[1]:g} s x {b[2]} iterations", dict(starts=b[0], seconds=b[1], max_iter=b[2]))
        for b in baselines
    ]
    rank = lambda found: np.argsort(np.argsort([f.err_ddp for f in found])) + 1  # noqa: E731
    first = None
    for label, settings in runs:
        found, wall, cpu = _score(system, trees, **settings)
        projected = ddp.projected_seconds(system, trees, **settings)
        ratio = "" if first is None else f"; {wall / first[0]:.1f}x wall, {cpu / first[1]:.1f}x CPU of the first"
        first = first or (wall, cpu)
        print(f"{label}: {wall:.1f} s wall, {cpu:.1f} s CPU (projected {projected:.0f} s){ratio}", flush=True)
        for tree, f, r in zip(trees, found, rank(found)):
            print(
                f"  err_ddp {f.err_ddp:.4g} (rank {r}, success {f.success_rate:.0%}, {f.status}): {tree.notation(system)}",
                flush=True,
            )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--probe", action="store_true")
    parser.add_argument("--systems", nargs="+", default=["manipulator", "quadcopter"])
    parser.add_argument("--counts", type=int, nargs="+", default=[1, 4, 16])
    parser.add_argument("--seconds", type=float, default=0.3, help="probe horizon")
    parser.add_argument("--iterations", type=int, default=2, help="probe iterations")
    parser.add_argument("--compare", metavar="SYSTEM")
    parser.add_argument("--trees", nargs="+", help="trees in the paper's notation (default: the paper's, where known)")
    parser.add_argument(
        "--baseline",
        nargs=3,
        type=float,
        action="append",
        metavar=("STARTS", "SECONDS", "ITER"),
        help="settings to compare with the defaults (repeatable; default: the spec's 16 4 50)",
    )
    parser.add_argument("--no-defaults", action="store_true", help="run only the --baseline settings")
    args = parser.parse_args()
    with threadpool_limits(1):
        if args.probe:
            probe(args.systems, args.counts, args.seconds, args.iterations)
        if args.compare:
            baselines = [(int(b[0]), b[1], int(b[2])) for b in (args.baseline or [[16, 4.0, 50]])]
            compare(args.compare, args.trees or TREES[args.compare], baselines, not args.no_defaults)


if __name__ == "__main__":
    main()
