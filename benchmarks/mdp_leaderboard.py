"""The splitting MDP as a benchmark: every agent of the project on one protocol, and a place to add yours.

Protocol (docs/mdp.md):

- **Envs.** ``PolicyDecomp-Decompose-Biped-v0``, ``-Manipulator-v0``, ``-Quadcopter-v0`` (:data:`ENV_IDS`), with their
  default options (flat action, key observation; any option of the env may be used).
- **Budget.** Unique fitness evaluations, the number of distinct trees the env's Evaluator scored
  (``info["evaluations"]``): 10,000 on the biped and the manipulator, 50,000 on the quadcopter (:data:`BUDGETS`).
  Whatever an agent computes without scoring a tree (a network, a prior from the system's matrices) is free; every
  tree scored counts once, however often it is looked up again.
- **Score.** ``F_opt / F_best`` in ``[0, 1]``, where ``F_best`` is the least ``F`` the agent saw within the budget
  and ``F_opt`` the certified optimum shipped with the package (:func:`decomp_gym.optima.certified_optimum`,
  from complete exhaustive searches). Also reported: the evaluations after which the agent first saw the optimum.
- **Seeds.** 0 to 4; the table gives the median and the worst seed, and in how many seeds the optimum was reached.

A run stops when its budget is spent or when it has seen the certified optimum: the best ``F`` seen cannot improve
after that, so the score and the evaluations to the optimum are those of the full run (``--no-stop`` runs on).

Agents (:data:`AGENTS`): the project's searches (``mcts``, the prior MCTS; ``mcts-paper``; ``ga``; ``random``;
``nsga2``), its learned agents (``ppo-exit``, expert iteration: MaskablePPO guided by the MCTS;
``ppo-factored``, MaskablePPO on its own with the factored action and the node table) and ``env-random``, random
legal actions through ``gymnasium.make`` only: the template of an outside agent. To add yours, write
``def my_agent(env, seed): ...`` that steps ``env`` (a Gymnasium env of the protocol, already made) until it
raises :class:`BudgetSpent`, and register it with ``ENV_AGENTS["my-agent"] = my_agent``; or run this file
with ``--agent-module my_module`` whose ``AGENTS`` dict holds such functions.

Usage::

    python benchmarks/mdp_leaderboard.py                           # every agent, 5 seeds, the three robots
    python benchmarks/mdp_leaderboard.py --agents mcts env-random --systems biped --seeds 0 1
    python benchmarks/mdp_leaderboard.py --quick                   # small budgets on manipulator3, one seed
    python benchmarks/mdp_leaderboard.py --out runs/mdp            # also keep every run as JSON (resumable)
    python benchmarks/mdp_leaderboard.py --from runs/mdp           # the table of runs kept before
"""

from __future__ import annotations

import argparse
import importlib
import json
import math
import re
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import gymnasium as gym
import numpy as np

from decomp_gym.agents import METHODS
from decomp_gym.agents.common import ProgressInfo
from decomp_gym.agents.result import Budget, SearchResult
from decomp_gym.estimate import Evaluator
from decomp_gym.io import write_json_atomic
from decomp_gym.optima import certified_optimum
from decomp_gym.systems import get_system

ENV_IDS = {
    "biped": "PolicyDecomp-Decompose-Biped-v0",
    "manipulator": "PolicyDecomp-Decompose-Manipulator-v0",
    "quadcopter": "PolicyDecomp-Decompose-Quadcopter-v0",
}
BUDGETS = {"biped": 10_000, "manipulator": 10_000, "quadcopter": 50_000}
SEEDS = (0, 1, 2, 3, 4)
QUICK = {"systems": ["manipulator3"], "evals": 1_000, "seeds": [0]}


@dataclass
class Run:
    """One agent's run on one system and seed: its best-so-far curve and what it cost.

    Attributes
    ----------
    agent, system : str
    seed, budget : int
    curve : list of [evals, best F]
        Each improvement of the best ``F`` seen, at the unique evaluations it came after.
    unique : int
        Unique evaluations spent.
    seconds : float
        Wall-clock seconds.
    stopped : bool
        The run ended early because it had seen the certified optimum.
    extra : dict
        Agent-specific figures (e.g. the learned policy's own tree).
    """

    agent: str
    system: str
    seed: int
    budget: int
    curve: list
    unique: int
    seconds: float
    stopped: bool = False
    extra: dict = field(default_factory=dict)

    def best_at(self, evals: float) -> float:
        """The best ``F`` seen after ``evals`` unique evaluations (``inf`` before the first)."""
        return min((f for e, f in self.curve if e <= evals), default=math.inf)

    def evals_to(self, optimum) -> int | None:
        """The unique evaluations after which the optimum was first seen (``None``: not within the budget)."""
        return next((int(e) for e, f in self.curve if optimum.reached(f)), None)


class BudgetSpent(Exception):
    """Raised by :class:`BudgetedEnv` once an outside agent has used its evaluation budget."""


class BudgetedEnv(gym.Wrapper):
    """Counts an outside agent's unique evaluations and best ``F`` from the env's ``info``; raises at the budget.

    Parameters
    ----------
    env : gymnasium.Env
        A splitting-MDP env (``info["evaluations"]`` and ``info["fitness"]`` after every step).
    budget : int
        Unique evaluations allowed.
    stop : callable, optional
        ``stop(best F) -> bool``: end the run early (the protocol stops at the certified optimum).
    """

    def __init__(self, env: gym.Env, budget: int, stop: Callable[[float], bool] | None = None) -> None:
        super().__init__(env)
        self.budget, self.stop = int(budget), stop
        self.start = None
        self.best = math.inf
        self.curve: list[list[float]] = []
        self.unique = 0
        self.stopped = False

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        if self.start is None:
            self.start = info["evaluations"]
        return obs, info

    def step(self, action):
        if self.unique >= self.budget or self.stopped:
            raise BudgetSpent(f"the budget of {self.budget} unique evaluations is spent")
        out = self.env.step(action)
        info = out[4]
        self.unique = info["evaluations"] - self.start
        if info["fitness"] is not None and info["fitness"] < self.best:
            self.best = info["fitness"]
            self.curve.append([self.unique, self.best])
            if self.stop is not None and self.stop(self.best):
                self.stopped = True
        return out


# ---- the agents ----------------------------------------------------------------------------------

SearchAgent = Callable[[Evaluator, Budget, int, Callable], SearchResult]
EnvAgent = Callable[[gym.Env, int], None]


def _search(method: str, **options) -> SearchAgent:
    def agent(evaluator, budget, seed, progress):
        return METHODS[method](evaluator, budget, seed, progress=progress, **options)

    return agent


def _ppo(**options) -> SearchAgent:
    def agent(evaluator, budget, seed, progress):
        from decomp_gym.agents.ppo import train_ppo

        settings = dict(options)
        if settings.get("guide") == "mcts":  # about 20 search phases, each followed by a PPO update
            settings.setdefault("guide_evals", max(64, int(budget.evals) // 20))
        result = train_ppo(evaluator, seed, budget=budget, progress=progress, **settings)
        policy = result.policy
        extra = {} if policy is None else {"policy_fitness": policy.fitness, "policy_tree": policy.notation}
        return result.search, {**extra, "env_steps": result.env_steps}

    return agent


def random_env_agent(env: gym.Env, seed: int) -> None:
    """An outside agent: uniformly random legal actions, through the Gymnasium API alone (until BudgetSpent)."""
    rng = np.random.default_rng(seed)
    _, info = env.reset(seed=seed)
    while True:
        action = int(rng.choice(np.flatnonzero(info["action_mask"])))
        _, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            _, info = env.reset()


EXIT = {"guide": "mcts", "action": "flat", "observation": "table", "head": "split", "timesteps": 10**9}
EXIT |= {"n_envs": 4, "n_steps": 64, "batch_size": 256}
AGENTS: dict[str, SearchAgent] = {
    "mcts": _search("mcts"),
    "mcts-paper": _search("mcts", variant="paper"),
    "ga": _search("ga"),
    "random": _search("random"),
    "nsga2": _search("nsga2"),
    "ppo-exit": _ppo(**EXIT),
    "ppo-factored": _ppo(action="factored", observation="table", timesteps=100_000),
}
"""The project's agents, as functions ``(evaluator, budget, seed, progress) -> SearchResult`` (or with extras)."""

ENV_AGENTS: dict[str, EnvAgent] = {"env-random": random_env_agent}
"""Outside agents, as functions ``(env, seed)`` that step a Gymnasium env of the protocol until ``BudgetSpent``."""


def run_agent(name: str, system: str, seed: int, budget: int, stop_at_optimum: bool = True) -> Run:
    """Run one agent of :data:`AGENTS` or :data:`ENV_AGENTS` under the protocol; see the module docstring."""
    optimum = certified_optimum(system) if system in _certified() else None
    stop = (lambda best: optimum.reached(best)) if (stop_at_optimum and optimum is not None) else None
    start = time.perf_counter()
    if name in ENV_AGENTS:
        env = BudgetedEnv(
            gym.make(ENV_IDS.get(system, "PolicyDecomp-Decompose-v0"), **_env_kwargs(system)), budget, stop
        )
        try:
            ENV_AGENTS[name](env, seed)
        except BudgetSpent:
            pass
        return Run(name, system, seed, budget, env.curve, env.unique, time.perf_counter() - start, env.stopped)

    stopped = False

    def progress(info: ProgressInfo) -> None:
        nonlocal stopped
        if stop is not None and stop(info.best_fitness):
            stopped = True
            raise KeyboardInterrupt  # every search stops on it and keeps what it found

    out = AGENTS[name](Evaluator(get_system(system)), Budget(evals=budget), seed, progress)
    result, extra = out if isinstance(out, tuple) else (out, {})
    curve = [[p.evals, p.best_fitness] for p in result.curve]
    return Run(name, system, seed, budget, curve, result.unique, time.perf_counter() - start, stopped, extra)


def _env_kwargs(system: str) -> dict:
    return {} if system in ENV_IDS else {"system": system}


def _certified() -> set[str]:
    from decomp_gym.optima import certified_systems

    return set(certified_systems())


# ---- the table ------------------------------------------------------------------------------------


def run_path(folder: Path, run_key: tuple[str, str, int, int]) -> Path:
    """Where ``--out`` keeps the run ``(agent, system, seed, budget)``."""
    agent, system, seed, budget = run_key
    return folder / f"{system}_{re.sub(r'[^A-Za-z0-9_.=-]+', '_', agent)}_seed{seed}_{budget}.json"


def kept_run(name: str, system: str, seed: int, budget: int, out: Path | None, stop_at_optimum: bool = True) -> Run:
    """:func:`run_agent`, or the run kept in ``out`` by an earlier call; a new run is kept there (atomically)."""
    path = None if out is None else run_path(out, (name, system, seed, budget))
    if path is not None and path.is_file():
        return Run(**json.loads(path.read_text()))
    run = run_agent(name, system, seed, budget, stop_at_optimum=stop_at_optimum)
    if path is not None:
        write_json_atomic(path, asdict(run))
    optimum = certified_optimum(system)
    print(
        f"  [{system}] {name} seed {seed}: best F / optimum {run.best_at(budget) / optimum.fitness:.4g} after"
        f" {run.unique:,} unique evaluations, {run.seconds:.0f} s{' (optimum seen)' if run.stopped else ''}",
        flush=True,
    )
    return run


def load_runs(folder: Path) -> list[Run]:
    """The runs kept in ``folder`` (by ``--out``)."""
    return [Run(**json.loads(p.read_text())) for p in sorted(folder.glob("*.json"))]


def table(runs: list[Run]) -> str:
    """The leaderboard, one block per system, agents by median score then median evaluations to the optimum."""
    lines = []
    for system in dict.fromkeys(r.system for r in runs):
        optimum = certified_optimum(system)
        group: dict[str, list[Run]] = {}
        for r in runs:
            if r.system == system:
                group.setdefault(r.agent, []).append(r)
        budget = max(r.budget for rs in group.values() for r in rs)
        lines += [
            f"\n## {system} ({ENV_IDS.get(system, 'PolicyDecomp-Decompose-v0')}): budget {budget:,} unique evaluations,"
            f" F_opt = {optimum.fitness:.6e}",
            "",
            "| agent | seeds | score F_opt/F_best, median | worst seed | optimum reached | evals to optimum, median |"
            " evals to optimum, per seed | s per run, median |",
            "|---|---|---|---|---|---|---|---|",
        ]
        rows = []
        for agent, rs in group.items():
            rs = sorted(rs, key=lambda r: r.seed)
            scores = [optimum.score(r.best_at(r.budget)) for r in rs]
            hits = [r.evals_to(optimum) for r in rs]
            reached = [h for h in hits if h is not None]
            median_hits = float(np.median([h if h is not None else math.inf for h in hits]))
            rows.append((-float(np.median(scores)), median_hits, agent, rs, scores, hits, reached))
        for _, median_hits, agent, rs, scores, hits, reached in sorted(rows, key=lambda r: r[:3]):
            per_seed = " / ".join("-" if h is None else f"{h:,}" for h in hits)
            median = "-" if math.isinf(median_hits) else f"{median_hits:,.0f}"
            seconds = float(np.median([r.seconds for r in rs]))
            lines.append(
                f"| {agent} | {len(rs)} | {np.median(scores):.4g} | {min(scores):.4g} | {len(reached)} of {len(rs)} |"
                f" {median} | {per_seed} | {seconds:.0f} |"
            )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--agents", nargs="+", default=None, help="agents to run (default: all)")
    parser.add_argument("--systems", nargs="+", default=list(BUDGETS), help="systems (default: the three robots)")
    parser.add_argument("--seeds", type=int, nargs="+", default=list(SEEDS))
    parser.add_argument("--evals", type=int, default=None, help="one budget for every system (default: BUDGETS)")
    parser.add_argument("--quick", action="store_true", help=f"a small trial: {QUICK}")
    parser.add_argument("--no-stop", action="store_true", help="run on after the certified optimum is seen")
    parser.add_argument("--out", type=Path, default=None, help="keep every run as JSON here; runs kept are reused")
    parser.add_argument("--from", dest="source", type=Path, default=None, help="print the table of runs kept here")
    parser.add_argument("--agent-module", default=None, help="a module whose AGENTS dict holds env agents to add")
    args = parser.parse_args()
    if args.source is not None:
        print(table(load_runs(args.source)))
        return
    if args.agent_module:
        ENV_AGENTS.update(importlib.import_module(args.agent_module).AGENTS)
    if args.quick:
        args.systems, args.evals, args.seeds = QUICK["systems"], QUICK["evals"], QUICK["seeds"]
    names = args.agents or [*AGENTS, *ENV_AGENTS]
    unknown = sorted(set(names) - set(AGENTS) - set(ENV_AGENTS))
    if unknown:
        raise SystemExit(f"unknown agents {unknown}; known: {sorted([*AGENTS, *ENV_AGENTS])}")
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
    runs: list[Run] = []
    try:
        for system in args.systems:
            budget = args.evals or BUDGETS.get(system, 2_000)
            for name in names:
                for seed in args.seeds:
                    runs.append(kept_run(name, system, seed, budget, args.out, stop_at_optimum=not args.no_stop))
    except KeyboardInterrupt:
        print("interrupted: the table of the runs finished so far", flush=True)
    if runs:
        print(table(runs))


if __name__ == "__main__":
    main()
