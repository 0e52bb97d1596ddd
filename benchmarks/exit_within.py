"""Expert iteration run until its best ``F`` is within a ratio of the certified optimum: the learned agent's
quadcopter target of issue 30 (within 1.01 x at 50,000 evaluations), which ``mcts_ppo.py`` cannot show cheaply.

``mcts_ppo.py`` stops a run only at the optimum itself; on the quadcopter expert iteration comes within 1.00001 x
early without seeing it, so each run there spends all 50,000 evaluations. A run that is within the ratio after
``N <= 50,000`` evaluations is within it at 50,000 too (the best ``F`` only improves), so stopping there gives
the same answer to the target. Settings are the leaderboard's (``mdp_leaderboard.EXIT``, a twentieth of the
budget per search phase); the accounting is ``mcts_ppo.py``'s.

Usage::

    python benchmarks/exit_within.py                                # quadcopter, seeds 0-4, 1.01 x, 50,000
    python benchmarks/exit_within.py --system biped --ratio 1 --evals 10000
"""

from __future__ import annotations

import argparse
import time

from mdp_leaderboard import EXIT

from decomp_gym.agents.ppo import train_ppo
from decomp_gym.agents.result import Budget
from decomp_gym.estimate import Evaluator
from decomp_gym.optima import certified_optimum
from decomp_gym.systems import get_system


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--system", default="quadcopter")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--ratio", type=float, default=1.01, help="stop once best F <= ratio x the optimum")
    parser.add_argument("--evals", type=int, default=50_000, help="the budget of unique evaluations")
    args = parser.parse_args()
    if not args.ratio >= 1:
        parser.error(f"--ratio must be at least 1, got {args.ratio}")
    optimum = certified_optimum(args.system).fitness
    goal = args.ratio * optimum

    def stop(info) -> None:
        if info.best_fitness <= goal:
            raise KeyboardInterrupt  # training stops on it and keeps what it found

    print(f"{args.system}: stop within {args.ratio} x the optimum F = {optimum:.6e}, budget {args.evals:,}")
    for seed in args.seeds:
        start = time.perf_counter()
        settings = {**EXIT, "guide_evals": max(64, args.evals // 20)}
        result = train_ppo(
            Evaluator(get_system(args.system)), seed, budget=Budget(evals=args.evals), progress=stop, **settings
        )
        curve = result.search.curve
        hit = next((p.evals for p in curve if p.best_fitness <= goal), None)
        policy = "-" if result.policy is None else f"{result.policy.fitness / optimum:.3g}"
        print(
            f"seed {seed}: within {args.ratio} x after {'-' if hit is None else f'{hit:,}'} evaluations; "
            f"best / optimum {curve[-1].best_fitness / optimum:.6g}; updates {result.search.settings['updates']}; "
            f"policy's own tree / optimum {policy}; {time.perf_counter() - start:.0f} s",
            flush=True,
        )


if __name__ == "__main__":
    main()
