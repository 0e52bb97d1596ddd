"""Trees scored per second: the batched Evaluator against a straightforward per-tree scipy implementation.

Both run in this process on one core (BLAS pinned to one thread), on the same uniformly drawn trees.
Then the exhaustive block path is timed on a sample of its tasks, and optionally whole exhaustive runs.

    python benchmarks/estimator.py                      # all robots, quick
    python benchmarks/estimator.py --exhaustive biped   # also a full certified run (both cores)
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from threadpoolctl import threadpool_limits

from decomp_gym import combinatorics

# The module itself: the package's name ``decomp_gym.exhaustive`` is the function of the curated API.
from decomp_gym import exhaustive_search as exhaustive_module
from decomp_gym.estimate import Evaluator, estimate, reference
from decomp_gym.systems import get_system
from decomp_gym.warmup import warm_up


def random_unique(system, count: int, seed: int):
    rng = np.random.default_rng(seed)
    seen, out = set(), []
    while len(out) < count:
        for tree in combinatorics.sample_uniform(system.n, system.m, count, rng):
            if tree.key() not in seen:
                seen.add(tree.key())
                out.append(tree)
    return out[:count]


def time_evaluator(system, trees) -> float:
    Evaluator(system).evaluate(trees[:20])  # loads the compiled kernels (timed apart, in main)
    evaluator = Evaluator(system)
    start = time.perf_counter()
    evaluator.evaluate(trees)
    return len(trees) / (time.perf_counter() - start)


def time_reference(system, trees) -> float:
    ref = reference(system)
    start = time.perf_counter()
    for tree in trees:
        estimate(system, tree, ref)
    return len(trees) / (time.perf_counter() - start)


def time_blocks(system, min_trees: int, seed: int, chunk: int = 8192) -> float:
    """Trees per second of the exhaustive path (one core, no pruning), on chunks drawn like its work.

    Tasks are drawn with probability proportional to their tree counts, and each gives one chunk
    of ``chunk`` consecutive trees in the order the exhaustive search scores them (by ``F_comp``).
    """
    exhaustive_module._init_worker(system)
    evaluator = exhaustive_module._WORKER["evaluator"]
    tasks = exhaustive_module._tasks(system.n, system.m)
    sizes = np.array([t[3] for t in tasks], dtype=float)
    rng = np.random.default_rng(seed)
    done = 0
    elapsed = 0.0
    while done < min_trees:
        task = tasks[rng.choice(len(tasks), p=sizes / sizes.sum())]
        shape, _, masks = exhaustive_module.task_masks(task, system.n)
        order = np.argsort(evaluator.f_comp_block(shape, masks), kind="stable")
        start = rng.integers(0, max(1, len(order) - chunk + 1))
        block = masks[order[start : start + chunk]]
        began = time.perf_counter()
        evaluator.evaluate_block(shape, block)
        elapsed += time.perf_counter() - began
        done += len(block)
    return done / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--systems", nargs="+", default=["biped", "manipulator", "quadcopter"])
    parser.add_argument("--trees", type=int, default=2000, help="random unique trees for the Evaluator")
    parser.add_argument("--baseline-trees", type=int, default=200, help="trees for the per-tree scipy baseline")
    parser.add_argument("--block-trees", type=int, default=30000, help="trees for the exhaustive block path")
    parser.add_argument("--exhaustive", nargs="*", default=[], help="systems to search exhaustively (both cores)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    print(f"first calls, compiling or loading the kernels (numba cache): {warm_up(args.systems)}")
    print(
        f"{'system':12s} {'baseline/s':>11s} {'Evaluator/s':>12s} {'ratio':>7s} {'blocks/s':>10s} {'ratio':>7s}  {'N(n,m)':>12s} {'projected exhaustive, 2 cores':>30s}"
    )
    with threadpool_limits(1):
        for name in args.systems:
            system = get_system(name)
            trees = random_unique(system, args.trees, args.seed)
            base = time_reference(system, trees[: args.baseline_trees])
            fast = time_evaluator(system, trees)
            blocks = time_blocks(system, args.block_trees, args.seed)
            total = combinatorics.count(system.n, system.m)
            projected = total / (2 * blocks)
            print(
                f"{name:12s} {base:11.0f} {fast:12.0f} {fast / base:7.1f} {blocks:10.0f} {blocks / base:7.1f}  {total:12,d} {projected / 60:27.1f} min"
            )
    for name in args.exhaustive:
        system = get_system(name)
        result = exhaustive_module.exhaustive(system, top=3)
        best = result.optimum
        print(
            f"exhaustive {name}: {result.count:,} trees in {result.seconds:.1f} s ({result.count / result.seconds:,.0f} trees/s), "
            f"optimum F = {best.estimate.fitness:.4e}, err = {best.estimate.err_lqr:.4g}: {best.tree.notation(system)}"
        )


if __name__ == "__main__":
    main()
