"""The MCTS's choices checked on systems it was not designed on: random linear systems with brute-force optima.

The default MCTS's settings were chosen on the three robots; a choice that only suits them would show here.
Each system is a random stable-ish linear system (``A = N(0, 1) - 1.5 I``, random ``B``, ``Q``, ``R`` and grid
sizes, seeded), small enough that every decomposition is scored once for the optimum. Every method gets the
whole tree count as its budget and stops once it has seen that optimum; the figure is the unique evaluations it
took (the same accounting as ``mcts_ppo.py``: the MCTS prior costs none).

Usage::

    python benchmarks/held_out.py                      # three (6, 3) systems and one (5, 4), seeds 0-2
    python benchmarks/held_out.py --methods mcts ga --seeds 0
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import time

import numpy as np

from decomp_gym.agents import METHODS
from decomp_gym.agents.result import Budget
from decomp_gym.combinatorics import count, enumerate_all
from decomp_gym.estimate import Evaluator
from decomp_gym.systems import get_system
from decomp_gym.systems.linear_kernel import LinearDynamics

SYSTEMS = ((6, 3, 100), (6, 3, 101), (6, 3, 102), (5, 4, 100))
"""``(n, m, seed)`` of the held-out systems (10,512 and 89,804 decompositions)."""

VARIANTS = {
    "mcts": ("mcts", {}),
    "mcts chunk=4": ("mcts", {"chunk": 4}),
    "mcts chunk=32": ("mcts", {"chunk": 32}),
    "mcts exploration=0.25": ("mcts", {"exploration": 0.25}),
    "mcts no prior (random order)": ("mcts", {"temperature": 1e9}),
    "mcts-paper": ("mcts", {"variant": "paper"}),
    "ga": ("ga", {}),
}
"""Label -> (method, options): the default MCTS, two other first batches, one other setting, no prior, the paper's, GA."""


def held_out_system(n: int, m: int, seed: int):
    """A coupled linear system of ``n`` states and ``m`` inputs, drawn from ``default_rng(seed)`` (not a robot)."""
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, n)) - 1.5 * np.eye(n)
    B = rng.normal(size=(n, m))
    return dataclasses.replace(
        get_system("cartpole"),
        name=f"lin{n}x{m}_{seed}",
        state_names=tuple(f"x{i}" for i in range(n)),
        input_names=tuple(f"u{j}" for j in range(m)),
        dynamics=LinearDynamics(A, B),
        goal=np.zeros(n),
        u0=np.zeros(m),
        Q=np.diag(rng.uniform(0.5, 2.0, n)),
        R=np.diag(rng.uniform(0.05, 0.2, m)),
        limits=[[-1, 1]] * n,
        state_bounds=[[-0.5, 0.5]] * n,
        lims=[[-5, 5]] * m,
        num_points=rng.integers(5, 30, n),
        num_action_samples=rng.integers(2, 12, m),
        goal_tolerances={},
        env_id=None,
        env_kwargs={},
        camera=None,
    )


def evals_to_optimum(system, optimum: float, method: str, options: dict, seed: int) -> int | None:
    """Unique evaluations after which a fresh run first saw ``optimum`` (``None``: not within every tree)."""

    def stop(info) -> None:
        if info.best_fitness <= optimum:
            raise KeyboardInterrupt  # searches keep what they found on an interrupt

    budget = Budget(evals=count(system.n, system.m))
    result = METHODS[method](Evaluator(system), budget, seed, progress=stop, **options)
    return next((p.evals for p in result.curve if p.best_fitness <= optimum), None)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--methods", nargs="+", default=list(VARIANTS), help=f"default {list(VARIANTS)}")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    args = parser.parse_args()
    unknown = sorted(set(args.methods) - set(VARIANTS))
    if unknown:
        parser.error(f"unknown methods {unknown}; known: {list(VARIANTS)}")
    print("| system | trees | " + " | ".join(args.methods) + " |")
    print("|---|---|" + "---|" * len(args.methods))
    for n, m, k in SYSTEMS:
        system = held_out_system(n, m, k)
        optimum = min(e.fitness for e in Evaluator(system).evaluate(list(enumerate_all(n, m))))
        cells = []
        for label in args.methods:
            method, options = VARIANTS[label]
            start = time.perf_counter()
            hits = [evals_to_optimum(system, optimum, method, options, seed) for seed in args.seeds]
            median = np.median([math.inf if h is None else h for h in hits])
            per_seed = " / ".join("-" if h is None else f"{h:,}" for h in hits)
            cells.append(f"{median:,.0f} ({per_seed}; {time.perf_counter() - start:.0f} s)")
        print(f"| {system.name} | {count(n, m):,} | " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":
    main()
