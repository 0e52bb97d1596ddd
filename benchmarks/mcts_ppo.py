"""The splitting MDP's agents against GA, at equal unique evaluations, 5 seeds: the targets of issue 30, the curves,
and every choice of the default MCTS measured against the paper's variant.

Every run is a run of the leaderboard's protocol (``benchmarks/mdp_leaderboard.py``, docs/mdp.md): a fresh
Evaluator, a budget of unique evaluations (10,000 on the biped and the manipulator, 50,000 on the quadcopter),
the best ``F`` seen against the certified optimum shipped with the package, and the run stopped once it has seen
that optimum (its best ``F`` cannot improve after it). Accounting, the same for every method: a unique evaluation
is a tree the Evaluator scored for the run; the MCTS prior (the children's exact ``F_comp`` and lost joint LQR
gain, no Riccati or Lyapunov solve per tree) and the networks cost none; expert iteration's PPO updates replay
trees the search scored, so they cost none either.

Methods: ``mcts`` (the default, prior-ordered widening), ``mcts-paper`` (the paper's, raw values),
``ga``, ``random``, ``ppo-exit`` (expert iteration: MaskablePPO guided by the MCTS, its policy the MCTS's prior)
and, with ``--plain-ppo``, ``ppo-factored`` (MaskablePPO on its own, factored action, node table). With
``--ablations``, the default MCTS with one setting changed at a time (:data:`ABLATIONS`), on the same seeds.

Targets (printed as met / MISSED):

1. ``mcts`` reaches the certified optimum within 3 x GA's median unique evaluations (to that optimum, over the
   same seeds) on the biped, the manipulator and the quadcopter, in at least 4 of 5 seeds per robot;
2. ``ppo-exit`` does the same on the biped and the manipulator, and on the quadcopter comes within 1.01 x the
   optimum at 50,000 evaluations in at least 3 of 5 seeds.

With ``--out DIR`` every run is kept as JSON (a rerun reuses them: interrupt and resume freely) and
``SYSTEM_curves.png`` draws best ``F`` / optimum against unique evaluations: each method's median over the seeds,
and every seed faintly.

Usage (several hours on a shared 2-core machine: most of it the quadcopter's runs that spend all 50,000
evaluations, and expert iteration there)::

    python benchmarks/mcts_ppo.py --out runs/mcts_ppo
    python benchmarks/mcts_ppo.py --systems biped --seeds 0 1 --methods mcts ga    # a quick look
    python benchmarks/mcts_ppo.py --out runs/mcts_ppo --ablations                   # and the MCTS design choices
    python benchmarks/mcts_ppo.py --methods mcts --ablations "mcts chunk=4"        # one of them
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
from mdp_leaderboard import AGENTS, BUDGETS, SEEDS, Run, _search, kept_run

from decomp_gym.optima import certified_optimum

METHODS = ("mcts", "mcts-paper", "ga", "random", "ppo-exit")
ABLATIONS = {
    "mcts chunk=4": {"chunk": 4},
    "mcts chunk=32": {"chunk": 32},
    "mcts widen=0.5": {"widen": 0.5},
    "mcts widen=2": {"widen": 2.0},
    "mcts exploration=0.25": {"exploration": 0.25},
    "mcts exploration=1": {"exploration": 1.0},
    "mcts temperature=1": {"temperature": 1.0},
    "mcts mix=0.5": {"mix": 0.5},
    "mcts no prior (random order)": {"temperature": 1e9},
    "mcts raw values": {"value": "raw"},
    "mcts-paper log values": {"variant": "paper", "value": "log"},
}
"""The default MCTS with one choice changed (``temperature=1e9`` drowns the prior: a uniformly random opening order)."""
FRACTIONS = (0.1, 0.25, 0.5, 1.0)


def runs_for(names, systems, seeds, out: Path | None, evals: int | None) -> list[Run]:
    """Run (or reload from ``out``) every method on every system and seed."""
    return [
        kept_run(name, system, seed, evals or BUDGETS[system], out)
        for system in systems
        for name in names
        for seed in seeds
    ]


def _median_hits(hits: list[int | None]) -> float:
    return float(np.median([math.inf if h is None else h for h in hits]))


def print_table(system: str, runs: list[Run]) -> dict[str, list]:
    """Best F / optimum at fractions of the budget, evaluations to the optimum, per method and seed."""
    optimum = certified_optimum(system)
    budget = max(r.budget for r in runs)
    print(f"\n## {system}: {budget:,} unique evaluations; certified optimum F = {optimum.fitness:.6e}")
    head = " | ".join(f"F/opt @{int(f * 100)}%" for f in FRACTIONS)
    print(f"| method | seed | {head} | evals to opt | unique | s |")
    print("|" + "---|" * (len(FRACTIONS) + 5))
    hits: dict[str, list] = {}
    for run in runs:
        ratios = " | ".join(_ratio(run.best_at(f * run.budget) / optimum.fitness) for f in FRACTIONS)
        hit = run.evals_to(optimum)
        hits.setdefault(run.agent, []).append(hit)
        print(
            f"| {run.agent} | {run.seed} | {ratios} | {'-' if hit is None else f'{hit:,}'} | {run.unique:,} | {run.seconds:.0f} |"
        )
    print(
        "\n| method | optimum reached | evals to opt, median | per seed | evals to 1.01 x opt, median |"
        " best/opt at the budget, worst seed |"
    )
    print("|---|---|---|---|---|---|")
    for name, values in hits.items():
        own = [r for r in runs if r.agent == name]
        worst = max(r.best_at(r.budget) for r in own) / optimum.fitness
        median = _median_hits(values)
        close = _median_hits([next((e for e, f in r.curve if f <= 1.01 * optimum.fitness), None) for r in own])
        per_seed = " / ".join("-" if h is None else f"{h:,}" for h in values)
        print(
            f"| {name} | {sum(h is not None for h in values)} of {len(values)} | {_count(median)} | {per_seed} |"
            f" {_count(close)} | {_ratio(worst)} |"
        )
    return hits


def _count(value: float) -> str:
    return "-" if math.isinf(value) else f"{value:,.0f}"


def _ratio(value: float) -> str:
    return "-" if math.isinf(value) else f"{value:.4g}"


def print_targets(system: str, runs: list[Run], hits: dict[str, list]) -> None:
    optimum = certified_optimum(system)
    ga = hits.get("ga")
    if not ga:
        print(f"target [{system}]: GA not run, no limit")
        return
    limit = 3 * _median_hits(ga)
    for name in ("mcts", "ppo-exit"):
        if name not in hits:
            continue
        within = [h is not None and h <= limit for h in hits[name]]
        need = 4 if len(within) == 5 else math.ceil(0.8 * len(within))
        label = f"{sum(within)} of {len(within)} seeds within {limit:,.0f} (3 x GA's median {limit / 3:,.0f})"
        if name == "ppo-exit" and system == "quadcopter":
            close = [r.best_at(50_000) <= 1.01 * optimum.fitness for r in runs if r.agent == name]
            need_close = 3 if len(close) == 5 else math.ceil(0.6 * len(close))
            verdict = "met" if sum(close) >= need_close else "MISSED"
            print(
                f"target [{system}] {name} within 1.01 x the optimum at 50,000 evaluations in {need_close} of"
                f" {len(close)} seeds: {verdict} ({sum(close)} of {len(close)}; reaching the optimum itself: {label})"
            )
            continue
        verdict = "met" if sum(within) >= need else "MISSED"
        print(
            f"target [{system}] {name} reaches the optimum within 3 x GA's median evaluations in {need} of {len(within)} seeds: {verdict} ({label}; per seed {hits[name]})"
        )


def plot_curves(system: str, runs: list[Run], path: Path) -> None:
    """Best F / optimum against unique evaluations: the median over the seeds per method, each seed faintly."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from decomp_gym.plots import save_figure

    optimum = certified_optimum(system)
    budget = max(r.budget for r in runs)
    grid = np.unique(np.geomspace(1, budget, 400).astype(int))
    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    for k, name in enumerate(dict.fromkeys(r.agent for r in runs)):
        colour, style = f"C{k % 10}", ("-", "--", "-.", ":")[k % 4]  # styles: curves that coincide stay visible
        curves = []
        for run in (r for r in runs if r.agent == name):
            ratio = np.array([run.best_at(x) for x in grid]) / optimum.fitness
            curves.append(ratio)
            ax.step(grid, ratio, where="post", color=colour, alpha=0.2, lw=0.8)
        ax.step(
            grid,
            np.median(curves, axis=0),
            where="post",
            color=colour,
            ls=style,
            lw=1.8,
            label=f"{name} (median of {len(curves)})",
        )
    ax.axhline(1.0, color="k", ls="--", lw=0.8)
    ax.set(xscale="log", yscale="log", xlabel="unique evaluations", ylabel="best F / certified optimum")
    ax.set_title(f"{system}: best decomposition seen so far")
    ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)
    print(f"  [{system}] curves: {path}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--systems", nargs="+", default=list(BUDGETS))
    parser.add_argument("--seeds", type=int, nargs="+", default=list(SEEDS))
    parser.add_argument("--methods", nargs="+", default=list(METHODS), help=f"default {list(METHODS)}")
    parser.add_argument("--plain-ppo", action="store_true", help="also MaskablePPO on its own (ppo-factored)")
    parser.add_argument(
        "--ablations",
        nargs="*",
        default=None,
        metavar="LABEL",
        help=f"also the default MCTS with one choice changed: the labels given, or all of {list(ABLATIONS)}",
    )
    parser.add_argument("--evals", type=int, default=None, help="one budget for every system (default: the protocol's)")
    parser.add_argument("--out", type=Path, default=None, help="keep every run as JSON here, and draw the curves")
    args = parser.parse_args()
    names = list(args.methods) + (["ppo-factored"] if args.plain_ppo else [])
    if args.ablations is not None:
        labels = args.ablations or list(ABLATIONS)
        unknown = sorted(set(labels) - set(ABLATIONS))
        if unknown:
            parser.error(f"unknown ablations {unknown}; known: {list(ABLATIONS)}")
        for label in labels:
            AGENTS[label] = _search("mcts", **ABLATIONS[label])
        names += labels
    print(
        "accounting: a unique evaluation is a tree the Evaluator scored for the run; the MCTS prior, the networks and"
        " expert iteration's PPO updates (which replay scored trees) cost none; runs stop once the certified optimum"
        " is seen (the best F cannot improve after it)",
        flush=True,
    )
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
    for system in args.systems:
        runs = runs_for(names, [system], args.seeds, args.out, args.evals)
        hits = print_table(system, runs)
        print_targets(system, runs, hits)
        if args.out is not None:
            main_runs = [r for r in runs if r.agent in (*METHODS, "ppo-factored")]
            plot_curves(system, main_runs, args.out / f"{system}_curves.png")
        policies = [(r.seed, r.extra["policy_fitness"]) for r in runs if "policy_fitness" in r.extra]
        if policies:
            opt = certified_optimum(system).fitness
            print(
                f"  [{system}] learned policies' own trees, F / optimum per seed: "
                + ", ".join(f"{f / opt:.4g}" for _, f in policies)
            )


if __name__ == "__main__":
    main()
