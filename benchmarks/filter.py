"""Throughput of the closed-loop LQR estimate (``err_cl``) against a straightforward per-tree loop, same run.

Usage::

    python benchmarks/filter.py                                  # manipulator, 64 starts x 4 s
    python benchmarks/filter.py --system quadcopter --trees 10 --baseline-trees 1
    python benchmarks/filter.py --basin quadcopter --samples 10000   # basin of the joint LQR (fused vs numpy)

The batched estimate runs every tree's ``K_delta`` from every start in one fused RK4 batch
(:func:`decomp_gym.closedloop.linear.run_linear`). The baseline runs one tree at a time through
``simulate`` with a plain callable policy (batched numpy RK4 over the starts, the system's ``f``),
which is what the code did before the fused kernel. BLAS is pinned to one thread; numba runs on one
thread. The first run compiles the kernels (about 20 s), cached on disk afterwards; the script warms
them up before timing.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from threadpoolctl import threadpool_limits

from decomp_gym.closedloop import simulate
from decomp_gym.combinatorics import sample_uniform
from decomp_gym.estimate import Evaluator, decomposed_gain
from decomp_gym.estimate.closed_loop import closed_loop_estimates, draw_starts
from decomp_gym.systems import get_system


def _trees(system, count: int, seed: int, max_err: float = 0.1):
    """Random trees with ``err_lqr < max_err``: a shortlist's kind, whose runs mostly last the horizon."""
    rng = np.random.default_rng(seed)
    evaluator = Evaluator(system)
    out = []
    while len(out) < count:
        for tree in sample_uniform(system.n, system.m, 2000, rng):
            if evaluator(tree).err_lqr < max_err and len(out) < count:
                out.append((tree, decomposed_gain(system, tree)))
    return out


def bench_filter(name: str, trees: int, baseline_trees: int, starts: int, seconds: float, dt_multiple: int = 1) -> None:
    system = get_system(name)
    picked = _trees(system, trees, 0)
    X0 = draw_starts(system, starts, 0)
    closed_loop_estimates(system, [t for t, _ in picked[:1]], starts=X0, seconds=0.01)  # compile or load the kernel
    t = time.perf_counter()
    fused = closed_loop_estimates(
        system,
        [t for t, _ in picked],
        starts=X0,
        seconds=seconds,
        gains=[K for _, K in picked],
        dt_multiple=dt_multiple,
    )
    fused_s = time.perf_counter() - t
    t = time.perf_counter()
    base = []
    for _, K in picked[:baseline_trees]:
        run = simulate(
            lambda x, K=K: system.u0 - (x - system.goal) @ K.T,
            X0,
            system,
            seconds=seconds,
            dt=dt_multiple * system.dt,
            stop_outside_limits=False,
            record=False,
        )
        base.append(float(np.mean(run.costs)))
    base_s = time.perf_counter() - t
    # the gains' own runs agree with the loop wherever no run was charged (the loop does not charge)
    agree = [abs(f.cost - b) / b for f, b in zip(fused, base) if f.charged == 0]
    fused_rate, base_rate = trees / fused_s, baseline_trees / base_s
    print(
        f"{name}: {starts} starts x {seconds:g} s, RK4 step {dt_multiple} x dt = {dt_multiple * system.dt:g} s,"
        " one core"
    )
    charged = float(np.mean([f.charged for f in fused]))
    # only a run that diverges stops early, and it is charged: the steps it skips are at most this share of all
    bound = 1 / (1 - charged) if charged < 1 else float("inf")
    print(
        f"  batched err_cl: {trees} trees (+ the joint LQR) in {fused_s:.2f} s = {fused_rate:.1f} trees/s"
        f" ({charged:.0%} of the runs charged; the runs that stopped early raise this rate by at most {bound:.2f}x)"
    )
    print(f"  per-tree loop:  {baseline_trees} trees in {base_s:.2f} s = {base_rate:.2f} trees/s")
    print(
        f"  ratio {fused_rate / base_rate:.1f}x; mean cost agreement on uncharged trees:"
        f" max rel diff {max(agree, default=float('nan')):.1e}"
    )


def bench_basin(name: str, samples: int, seconds: float) -> None:
    from decomp_gym.closedloop import basin, lqr_policy

    system = get_system(name)
    policy = lqr_policy(system)
    basin(policy, system, samples=2, seconds=0.01, bounds="state_bounds")  # compile or load
    t = time.perf_counter()
    fast = basin(policy, system, samples=samples, seconds=seconds, bounds="state_bounds")
    fast_s = time.perf_counter() - t
    few = max(1, samples // 50)
    t = time.perf_counter()
    slow = basin(lambda x: policy(x), system, samples=few, seconds=seconds, bounds="state_bounds")
    slow_s = (time.perf_counter() - t) * samples / few
    same = np.array_equal(slow.success, fast.success[:few])
    print(
        f"basin {name} --policy lqr, {samples} samples x {seconds:g} s:"
        f" fused {fast_s:.1f} s (success {fast.success_rate:.3f});"
        f" numpy path projected from {few} samples {slow_s:.0f} s; ratio {slow_s / fast_s:.1f}x;"
        f" same outcomes on the first {few}: {same}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--system", default="manipulator")
    parser.add_argument("--trees", type=int, default=40)
    parser.add_argument("--baseline-trees", type=int, default=3)
    parser.add_argument("--starts", type=int, default=64)
    parser.add_argument("--seconds", type=float, default=4.0)
    parser.add_argument(
        "--dt-multiple",
        type=int,
        default=1,
        help="RK4 step in units of the system's dt (docs/spec.md section 7 allows a documented multiple)",
    )
    parser.add_argument("--basin", default=None, metavar="SYSTEM", help="time a basin of the joint LQR instead")
    parser.add_argument("--samples", type=int, default=10000)
    args = parser.parse_args()
    with threadpool_limits(1):
        if args.basin:
            bench_basin(args.basin, args.samples, args.seconds)
        else:
            bench_filter(args.system, args.trees, args.baseline_trees, args.starts, args.seconds, args.dt_multiple)


if __name__ == "__main__":
    main()
