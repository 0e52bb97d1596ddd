"""MCTS (raw and log values) and MaskablePPO against GA and random sampling, at equal unique evaluations.

For each system every method gets the same budget of unique fitness evaluations (one shared-nothing
Evaluator per run) and the script prints the best ``F`` after 10%, 25%, 50% and 100% of it, the ratio
of the final best to the certified optimum where one is known (brute force for the small systems; the
recorded biped optimum) or else to the best any method found in this run, and the wall time.

MCTS variants: ``raw`` (the paper's UCT on ``F``), ``log`` (``Q`` on the normalised ``log10 F``) and
``log/c=0.1`` (log values with a tenth of the paper's exploration bonus). GA and random sampling
score in batches of 200, so their curves have a point per batch ("-": no batch finished yet).

On the cart-pole (44 trees) it also checks that PPO learns: the mean return of its last training
episodes and its deterministic policy's return against the expected return of random valid actions
(the mean of ``score(F)`` over the 44 trees, since every cart-pole episode is one split).

Usage::

    python benchmarks/mcts_ppo.py                      # shrunken: small budgets, one seed
    python benchmarks/mcts_ppo.py --evals 20000 --seeds 0 1 2 --ppo-timesteps 100000
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from decomp_gym.agents import METHODS
from decomp_gym.agents.result import Budget, SearchResult
from decomp_gym.combinatorics import count, enumerate_all
from decomp_gym.estimate import Evaluator
from decomp_gym.splitting import score
from decomp_gym.systems import get_system

#: The biped's certified optimum (tests/test_mcts.py records how it was obtained).
BIPED_OPTIMUM = 4.077376679144666e-08

DEFAULT_EVALS = {"cartpole": 44, "manipulator2": 44, "biped": 2000, "manipulator": 2000, "quadcopter": 1500}
FRACTIONS = (0.1, 0.25, 0.5, 1.0)


def best_at(result: SearchResult, evals: float) -> float:
    """Best ``F`` after ``evals`` unique evaluations, from the best-so-far curve."""
    best = math.inf
    for point in result.curve:
        if point.evals <= evals:
            best = min(best, point.best_fitness)
    return best


def optimum(name: str) -> float | None:
    """The certified optimum, where cheap or recorded."""
    if name == "biped":
        return BIPED_OPTIMUM
    system = get_system(name)
    if count(system.n, system.m) <= 20_000:
        return min(e.fitness for e in Evaluator(system).evaluate(list(enumerate_all(system.n, system.m))))
    return None


def run_methods(name: str, evals: int, seeds: list[int], ppo_timesteps: int, with_ppo: bool) -> list[tuple[str, int, SearchResult, float]]:
    system = get_system(name)
    budget = Budget(evals=evals)
    rows = []
    plans: list[tuple[str, object, dict]] = [
        ("mcts raw", METHODS["mcts"], {"value": "raw"}),
        ("mcts log", METHODS["mcts"], {"value": "log"}),
        ("mcts log/c=0.1", METHODS["mcts"], {"value": "log", "exploration": 0.1}),
    ]
    if "ga" in METHODS:
        plans.append(("ga", METHODS["ga"], {}))
    if "random" in METHODS:
        plans.append(("random", METHODS["random"], {}))
    for label, search, options in plans:
        for seed in seeds:
            start = time.perf_counter()
            result = search(system, budget, seed=seed, **options)
            rows.append((label, seed, result, time.perf_counter() - start))
    if with_ppo:
        from decomp_gym.agents.ppo import train_ppo

        for seed in seeds:
            start = time.perf_counter()
            ppo = train_ppo(system, seed=seed, budget=budget, timesteps=ppo_timesteps)
            rows.append(("ppo", seed, ppo.search, time.perf_counter() - start))
            policy = ppo.policy.fitness if ppo.policy else math.nan
            print(f"  [{name}] ppo seed {seed}: {ppo.env_steps} env steps, {ppo.evaluations} look-ups, {ppo.unique} unique; policy F = {policy:.3e}")
    return rows


def _num(value: float) -> str:
    return "-" if math.isinf(value) else f"{value:.3e}"


def print_table(name: str, evals: int, rows, opt: float | None) -> None:
    reference = opt if opt is not None else min(best_at(r, math.inf) for _, _, r, _ in rows)
    label = "optimum" if opt is not None else "best found here"
    print(f"\n## {name}: budget {evals} unique evaluations; {label} F = {reference:.4e}")
    head = " | ".join(f"F@{int(f * 100)}%" for f in FRACTIONS)
    print(f"| method | seed | {head} | final/ref | unique | s |")
    print("|" + "---|" * (len(FRACTIONS) + 5))
    for method, seed, result, seconds in rows:
        figures = " | ".join(_num(best_at(result, f * evals)) for f in FRACTIONS)
        ratio = best_at(result, math.inf) / reference
        print(f"| {method} | {seed} | {figures} | {ratio:.3g} | {result.unique} | {seconds:.1f} |")


def cartpole_learning(timesteps: int, seeds: list[int]) -> None:
    from decomp_gym.agents.ppo import train_ppo

    system = get_system("cartpole")
    scores = [score(e.fitness) for e in Evaluator(system).evaluate(list(enumerate_all(system.n, system.m)))]
    random_return = float(np.mean(scores))
    print(f"\n## cart-pole learning ({timesteps} PPO steps): random valid actions return {random_return:.4f} on average; the best tree returns {max(scores):.4f}")
    print("| seed | mean return, first 10% | mean return, last 10% | policy return | policy F |")
    print("|---|---|---|---|---|")
    for seed in seeds:
        result = train_ppo(system, seed=seed, timesteps=timesteps)
        returns = np.array(result.episode_returns)
        tenth = max(1, len(returns) // 10)
        policy_return = score(result.policy.fitness)
        print(f"| {seed} | {returns[:tenth].mean():.4f} | {returns[-tenth:].mean():.4f} | {policy_return:.4f} | {result.policy.fitness:.3e} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--systems", nargs="+", default=["cartpole", "biped", "manipulator", "quadcopter"])
    parser.add_argument("--evals", type=int, default=None, help="budget for every system (default: per system, small)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--ppo-timesteps", type=int, default=8000, help="PPO's step cap (the evaluation budget usually stops it first)")
    parser.add_argument("--no-ppo", action="store_true")
    parser.add_argument("--learning-timesteps", type=int, default=4000, help="PPO steps of the cart-pole learning check (0: skip)")
    args = parser.parse_args()
    for name in args.systems:
        evals = args.evals or DEFAULT_EVALS.get(name, 2000)
        rows = run_methods(name, evals, args.seeds, args.ppo_timesteps, not args.no_ppo)
        print_table(name, evals, rows, optimum(name))
    if args.learning_timesteps and not args.no_ppo:
        cartpole_learning(args.learning_timesteps, args.seeds)


if __name__ == "__main__":
    main()
