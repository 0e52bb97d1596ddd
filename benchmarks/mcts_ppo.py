"""MCTS (raw and log values), MaskablePPO (flat and factored+table) against GA and random sampling, at equal unique evaluations.

For each system every method gets the same budget of unique fitness evaluations (one shared-nothing
Evaluator per run). The script prints the best ``F`` after 10%, 25%, 50% and 100% of it, the ratio of
the final best to the certified optimum (the exhaustive searches' optima, README: biped 4.0774e-08,
manipulator 3.3750e-11, quadcopter 2.93162e-20; brute force for the small systems), the unique
evaluations each method needed to reach that optimum ("-": not within the budget) and the wall time.
Then it checks the targets: PPO (factored + table) reaches the optimum within 3x the evaluations GA
needed (the median over the same seeds); a quadcopter PPO training step (factored + table) takes under
5 ms, timed for stop 19's settings (one env) and the defaults (8 envs) in the same run. Both PPO
variants run :class:`~decomp_gym.agents.ppo.PpoSettings`' defaults (risk-seeking, 8 envs; ``-o KEY=VALUE``
changes one, e.g. ``-o novelty=0.01``). ``--reference-evals N`` also runs GA with a budget of ``N`` (the row
``ga (reference budget)``; its ``F@`` columns are at fractions of the common budget, its final ratio at ``N``);
where GA misses the optimum within the common budget in a seed, its evaluations to the optimum in that run set
PPO's target instead.
With ``--out``, ``<system>_ratio.png`` draws best ``F`` / optimum against unique evaluations for every
method and seed.

Methods: ``mcts raw`` (the paper's UCT on ``F``), ``mcts log`` (``Q`` on the normalised ``log10 F``),
``mcts log/c=0.1`` (log values with a tenth of the exploration bonus; the three MCTS rows print their
rollouts and UCT selections: with no selection they are the same search, which is what 10,000 evaluations
give on the manipulator and the quadcopter, whose roots have 5,348 and 21,476 children to expand first,
see :mod:`decomp_gym.agents.mcts`), ``ga``, ``random``,
``ppo flat/keys`` (the flat ``Discrete`` action over every split, key-matrix observation) and
``ppo factored/table`` (the split in exactly masked sub-steps, node-table observation). GA and random
sampling score in batches of 200, so their curves have a point per batch ("-": no batch finished yet).
PPO's learning curves (episode return against env steps, best ``F`` against unique evaluations, the
optimum dashed) go to ``--out``.

Step times: env steps per second with random legal actions (flat and factored, fitness cache warm, so
this is the env's own cost) and PPO's training wall time per env step (policy, update and scoring).

On the cart-pole (44 trees) it also checks that PPO learns: the mean return of its last training
episodes and its deterministic policy's return against the expected return of random valid actions.

Usage::

    python benchmarks/mcts_ppo.py                      # 10,000 evaluations a robot (44 on the small ones), one seed
    # README's figures (about 35 minutes at load 10 on 2 cores):
    python benchmarks/mcts_ppo.py --systems biped manipulator --seeds 0 1 2 --ppo-timesteps 100000 \
        --flat-timesteps 5000 --learning-timesteps 0 --no-step-rates --out runs/mcts_ppo
    python benchmarks/mcts_ppo.py --systems quadcopter --seeds 0 1 2 --ppo-timesteps 100000 --flat-timesteps 1000 \
        --reference-evals 50000 --out runs/mcts_ppo

README's figures, 10,000 unique evaluations (best ``F`` seen / certified optimum; "after N": the unique
evaluations to the optimum; target: 3 x GA's median of those):

- biped, seeds 0-2: factored PPO the optimum after 3,118 / 3,120 / 3,613 (target 6,393: met); GA after
  1,385 / 2,694 / 2,131.
- manipulator, seeds 0-2: factored PPO after 4,345 / - (136x) / 5,840 (target 6,339: missed in seed 1); GA
  after 2,113 / 1,868 / 3,253. Seed 1 settles on ``[pi_{tau_1, tau_2}, pi_{tau_3, tau_4}]`` (return 0.3224,
  258x): one split further is worth 0.005, the optimum (0.4189) is two splits further, and the elite ties on
  that tree. ``-o novelty=0.01`` reaches the optimum there after 3,781, and in seed 0 after 4,014, but not in
  seed 2 (192x), and on the biped after 2,830 / 1,984 / - (1.24x): 4 of 6 against the defaults' 5 of 6;
  ``-o novelty=0.005`` the biped after 2,888 / 2,702 / 3,989 but no manipulator seed (375 / 177 / 177x).
- quadcopter, seeds 0-2: GA 1.000 / 6.3e6 / 1.001x at 10,000; at 50,000 (``--reference-evals``) GA reaches
  the optimum after 10,827 / 38,534 / 34,159, so PPO's target is 102,477. Factored PPO: 4.1 / 87 / 1.4e4x
  at 10,000, so it is behind GA there; MCTS 4,880 / 87 / 87x, random 5,225 / 4,954 / 4,876x, flat PPO (1k
  steps) 1.4e4x in all three.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np

from decomp_gym.agents import METHODS
from decomp_gym.agents.result import Budget, SearchResult
from decomp_gym.combinatorics import count, enumerate_all
from decomp_gym.envs.decomposition import DecompositionEnv
from decomp_gym.estimate import Evaluator
from decomp_gym.splitting import score
from decomp_gym.systems import get_system
from decomp_gym.tree import parse_tree

#: The certified optima of the exhaustive searches (README; tests/test_mcts.py and test_estimate.py hold them).
OPTIMUM_TREES = {
    "biped": "[pi_{tau_l}(l_r), pi_{F_r}(l_r, dz, pi_{tau_l}), pi_{F_l}(alpha_r, dx), pi_{tau_r}(theta, dtheta)]",
    "manipulator": "[pi_{tau_1}(theta_1, dtheta_1), pi_{tau_2}(theta_2, dtheta_2), pi_{tau_3}(theta_3, dtheta_3), pi_{tau_4}(theta_4, dtheta_4)]",
    "quadcopter": "[pi_{T}(z, dz), pi_{F_phi}(z, phi, dy, dz, dphi, pi_{T}), pi_{F_theta}(z, phi, theta, dx, dy, dz, dphi, dtheta, pi_{F_phi}), pi_{F_psi}(psi, dpsi)]",
}
DEFAULT_EVALS = {"cartpole": 44, "manipulator2": 44, "biped": 10000, "manipulator": 10000, "quadcopter": 10000}
FRACTIONS = (0.1, 0.25, 0.5, 1.0)
PPO_VARIANTS = {"ppo flat/keys": ("flat", "keys"), "ppo factored/table": ("factored", "table")}
REACHED = 1 + 1e-9
REFERENCE = "ga (reference budget)"


def best_at(result: SearchResult, evals: float) -> float:
    """Best ``F`` after ``evals`` unique evaluations, from the best-so-far curve."""
    best = math.inf
    for point in result.curve:
        if point.evals <= evals:
            best = min(best, point.best_fitness)
    return best


def evals_to(result: SearchResult, target: float) -> int | None:
    """The unique evaluations after which the best ``F`` was within ``REACHED`` of ``target``."""
    return next((p.evals for p in result.curve if p.best_fitness <= target * REACHED), None)


def optimum(name: str) -> float | None:
    """The certified optimum: the exhaustive searches' trees, rescored; brute force where cheap."""
    system = get_system(name)
    if name in OPTIMUM_TREES:
        return Evaluator(system)(parse_tree(OPTIMUM_TREES[name], system)).fitness
    if count(system.n, system.m) <= 20_000:
        return min(e.fitness for e in Evaluator(system).evaluate(list(enumerate_all(system.n, system.m))))
    return None


def run_methods(
    name: str,
    evals: int,
    seeds: list[int],
    ppo_timesteps: dict[str, int],
    ppo: list[str],
    out: Path | None,
    opt: float | None,
    skip: set[str],
    ppo_options: dict,
    reference_evals: int | None = None,
):
    system = get_system(name)
    budget = Budget(evals=evals)
    rows = []
    plans: list[tuple[str, object, dict, int]] = [
        ("mcts raw", METHODS["mcts"], {"value": "raw"}, evals),
        ("mcts log", METHODS["mcts"], {"value": "log"}, evals),
        ("mcts log/c=0.1", METHODS["mcts"], {"value": "log", "exploration": 0.1}, evals),
        ("ga", METHODS["ga"], {}, evals),
        ("random", METHODS["random"], {}, evals),
    ]
    if reference_evals:
        plans.append((REFERENCE, METHODS["ga"], {}, reference_evals))
    for label, search, options, limit in plans:
        if label in skip:
            continue
        for seed in seeds:
            start = time.perf_counter()
            result = search(system, Budget(evals=limit), seed=seed, **options)
            rows.append((label, seed, result, time.perf_counter() - start, None))
            if "selections" in result.settings:  # value and exploration act only in selection (agents.mcts)
                print(
                    f"  [{name}] {label} seed {seed}: {result.settings['rollouts']} rollouts, "
                    f"{result.settings['selections']} UCT selections",
                    flush=True,
                )
    for label in ppo:
        from decomp_gym.agents.ppo import train_ppo
        from decomp_gym.plots import plot_learning_curve

        action, observation = PPO_VARIANTS[label]
        for seed in seeds:
            start = time.perf_counter()
            result = train_ppo(
                system,
                seed=seed,
                budget=budget,
                timesteps=ppo_timesteps[action],
                action=action,
                observation=observation,
                **ppo_options,
            )
            seconds = time.perf_counter() - start
            rows.append((label, seed, result.search, seconds, result))
            policy = result.policy.fitness if result.policy else math.nan
            ratio = f" ({policy / opt:.3g}x optimum)" if opt else ""
            print(
                f"  [{name}] {label} seed {seed}: {result.env_steps} env steps ({seconds / max(result.env_steps, 1) * 1e3:.2f} ms each), {result.evaluations} look-ups, {result.unique} unique; policy F = {policy:.4e}{ratio}",
                flush=True,
            )
            if out is not None:
                path = out / f"{name}_{action}_{observation}_seed{seed}.png"
                plot_learning_curve(
                    result.episode_returns,
                    result.episode_ends,
                    result.search.curve,
                    path,
                    title=f"{label} on {name}, seed {seed}, {evals} unique evaluations",
                    optimum=opt,
                )
                print(f"  [{name}] learning curve: {path}")
    return rows


def _num(value: float) -> str:
    return "-" if math.isinf(value) else f"{value:.3e}"


def print_table(name: str, evals: int, rows, opt: float | None) -> dict[str, list]:
    reference = opt if opt is not None else min(best_at(r, math.inf) for _, _, r, _, _ in rows)
    label = "certified optimum" if opt is not None else "best found here"
    print(f"\n## {name}: budget {evals} unique evaluations; {label} F = {reference:.6e}")
    head = " | ".join(f"F@{int(f * 100)}%" for f in FRACTIONS)
    print(f"| method | seed | {head} | final/opt | evals to opt | unique | s |")
    print("|" + "---|" * (len(FRACTIONS) + 6))
    reached: dict[str, list] = {}
    for method, seed, result, seconds, _ in rows:
        figures = " | ".join(_num(best_at(result, f * evals)) for f in FRACTIONS)
        ratio = best_at(result, math.inf) / reference
        hit = evals_to(result, reference)
        reached.setdefault(method, []).append(hit)
        print(
            f"| {method} | {seed} | {figures} | {ratio:.4g} | {'-' if hit is None else hit} | {result.unique} | {seconds:.1f} |"
        )
    return reached


def print_targets(name: str, evals: int, reached: dict[str, list], rows) -> None:
    """PPO against 3 x the unique evaluations GA needed to reach the optimum (its median over the same seeds).

    GA's run at ``--reference-evals`` gives the figure when GA at the common budget misses the optimum in a seed.
    """
    ga = reached.get("ga", [])
    if not (ga and all(h is not None for h in ga)) and reached.get(REFERENCE):
        ga = reached[REFERENCE]
    for label in PPO_VARIANTS:
        if label not in reached:
            continue
        hits = reached[label]
        if ga and all(h is not None for h in ga):
            limit = 3 * float(np.median(ga))
            ok = all(h is not None and h <= limit for h in hits)
            print(
                f"target [{name}] {label} reaches the optimum within 3 x GA's median evaluations ({limit:.0f}; GA per"
                f" seed {ga}): {'met' if ok else 'MISSED'} (PPO per seed {hits})"
            )
        elif not ga:
            print(f"target [{name}] {label}: GA not run (--skip); PPO reached the optimum after {hits}")
        else:
            print(
                f"target [{name}] {label}: GA did not reach the optimum within {evals} evaluations in every seed"
                f" ({ga}); PPO reached it after {hits}"
            )
        steps = [(r.env_steps, s) for m, _, _, s, r in rows if m == label]
        if steps:
            ms = 1e3 * sum(s for _, s in steps) / sum(n for n, _ in steps)
            print(f"  [{name}] {label}: {ms:.2f} ms per training env step, {1e3 / ms:,.0f} steps/s (all seeds)")


def plot_ratios(name: str, evals: int, rows, reference: float, path: Path) -> None:
    """Best ``F`` / optimum against unique evaluations, one line per method and seed (log axes)."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.2))
    colours = {}
    for method, _seed, result, _, _ in rows:
        if not result.curve:
            continue
        first = method not in colours
        colour = colours.setdefault(method, f"C{len(colours)}")
        xs = [max(p.evals, 1) for p in result.curve] + [max(result.unique, 1)]
        ys = [p.best_fitness / reference for p in result.curve] + [result.curve[-1].best_fitness / reference]
        ax.step(
            xs,
            ys,
            where="post",
            color=colour,
            alpha=0.8,
            label=method if first else None,
        )
    ax.set(
        xscale="log",
        yscale="log",
        xlabel="unique evaluations",
        ylabel="best F / certified optimum",
        title=f"{name}: best tree so far, {evals} unique evaluations",
    )
    ax.axhline(1.0, color="k", ls="--", lw=0.8)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    print(f"  [{name}] ratio curves: {path}")


def training_step_times(name: str, timesteps: int) -> None:
    """PPO (factored + table) wall time per training env step: one env (stop 19's settings) against the defaults."""
    from decomp_gym.agents.ppo import PpoSettings, train_ppo

    system = get_system(name)
    before = {"n_envs": 1, "n_steps": 256, "batch_size": 64, "gae_lambda": 0.95, "elite": None}
    configs = {"one env (before)": before, "defaults (after)": {}}
    print(f"\n## {name}: PPO (factored + table) training time per env step, {timesteps} steps, cold fitness cache")
    print("| settings | n_envs | rollout | ms per env step | steps/s |")
    print("|---|---|---|---|---|")
    times = {}
    train_ppo(system, seed=0, timesteps=256, n_steps=128, action="factored", observation="table")  # warm-up
    for label, options in configs.items():
        cfg = PpoSettings(**{**options, "action": "factored", "observation": "table", "timesteps": timesteps})
        start = time.perf_counter()
        result = train_ppo(Evaluator(system), seed=0, settings=cfg)
        times[label] = (time.perf_counter() - start) / result.env_steps
        print(
            f"| {label} | {cfg.n_envs} | {cfg.n_envs * cfg.n_steps} | {times[label] * 1e3:.3f} | {1 / times[label]:,.0f} |"
        )
    print(
        f"speed-up of the defaults: {times['one env (before)'] / times['defaults (after)']:.2f}x; target < 5 ms: "
        f"{'met' if times['defaults (after)'] < 5e-3 else 'MISSED'}"
    )


def env_step_rates(names: list[str], episodes: int = 60) -> None:
    """Env steps per second with random legal actions, cache warm (the same episodes played twice)."""
    print(f"\n## env steps per second (random legal actions, {episodes} episodes, fitness cache warm)")
    print("| system | action | observation | actions | steps/s | ms/step |")
    print("|---|---|---|---|---|---|")
    for name in names:
        system = get_system(name)
        evaluator = Evaluator(system)
        for action in ("flat", "factored"):
            for observation in ("keys", "table"):
                env = DecompositionEnv(system, evaluator=evaluator, action=action, observation=observation)
                for _timed in (False, True):
                    rng = np.random.default_rng(0)
                    steps, start = 0, time.perf_counter()
                    for _ in range(episodes):
                        env.reset()
                        done = False
                        while not done:
                            _, _, terminated, truncated, _ = env.step(
                                int(rng.choice(np.flatnonzero(env.action_masks())))
                            )
                            steps += 1
                            done = terminated or truncated
                seconds = time.perf_counter() - start
                print(
                    f"| {name} | {action} | {observation} | {env.action_space.n} | {steps / seconds:,.0f} | {seconds / steps * 1e3:.3f} |"
                )


def cartpole_learning(timesteps: int, seeds: list[int]) -> None:
    from decomp_gym.agents.ppo import train_ppo

    system = get_system("cartpole")
    scores = [score(e.fitness) for e in Evaluator(system).evaluate(list(enumerate_all(system.n, system.m)))]
    random_return = float(np.mean(scores))
    print(
        f"\n## cart-pole learning ({timesteps} PPO steps): random valid actions return {random_return:.4f} on average; the best tree returns {max(scores):.4f}"
    )
    print("| variant | seed | mean return, first 10% | mean return, last 10% | policy return | policy F |")
    print("|---|---|---|---|---|---|")
    for label, (action, observation) in PPO_VARIANTS.items():
        for seed in seeds:
            result = train_ppo(system, seed=seed, timesteps=timesteps, action=action, observation=observation)
            returns = np.array(result.episode_returns)
            tenth = max(1, len(returns) // 10)
            policy_return = score(result.policy.fitness)
            print(
                f"| {label} | {seed} | {returns[:tenth].mean():.4f} | {returns[-tenth:].mean():.4f} | {policy_return:.4f} | {result.policy.fitness:.3e} |"
            )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--systems", nargs="+", default=["cartpole", "biped", "manipulator", "quadcopter"])
    parser.add_argument("--evals", type=int, default=None, help="budget for every system (default: per system, small)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument(
        "--ppo-timesteps",
        type=int,
        default=50_000,
        help="PPO's step cap (the evaluation budget usually stops it first)",
    )
    parser.add_argument(
        "--flat-timesteps", type=int, default=None, help="a lower step cap for flat PPO (its quadcopter step is slow)"
    )
    parser.add_argument(
        "--ppo-option",
        "-o",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a PpoSettings field for both variants, e.g. -o ent_coef=0.05",
    )
    parser.add_argument(
        "--ppo",
        nargs="*",
        default=list(PPO_VARIANTS),
        choices=list(PPO_VARIANTS),
        help="PPO variants to run (none: skip PPO)",
    )
    parser.add_argument(
        "--skip", nargs="*", default=[], help="search methods to leave out, e.g. random 'mcts log/c=0.1'"
    )
    parser.add_argument("--out", type=Path, default=None, help="folder for PPO's learning-curve PNGs")
    parser.add_argument(
        "--learning-timesteps", type=int, default=4000, help="PPO steps of the cart-pole learning check (0: skip)"
    )
    parser.add_argument(
        "--reference-evals",
        type=int,
        default=None,
        help=f"also run GA with this budget ({REFERENCE!r}); its evaluations to the optimum set PPO's target when GA"
        " misses it within the common budget",
    )
    parser.add_argument("--no-step-rates", action="store_true", help="skip the env steps-per-second table")
    parser.add_argument(
        "--step-time-steps",
        type=int,
        default=4096,
        help="env steps of the quadcopter training-time comparison, one env against the defaults (0: skip)",
    )
    args = parser.parse_args()
    ppo_options = {}
    for item in args.ppo_option:
        key, _, value = item.partition("=")
        ppo_options[key] = float(value) if any(c in value for c in ".e") else int(value)
    print(
        f"settings: systems {args.systems}, evals {args.evals or 'per system'}, seeds {args.seeds}, PPO caps {args.ppo_timesteps} / flat {args.flat_timesteps}, PPO options {ppo_options}",
        flush=True,
    )
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
    for name in args.systems:
        evals = args.evals or DEFAULT_EVALS.get(name, 2000)
        opt = optimum(name)
        caps = {"factored": args.ppo_timesteps, "flat": args.flat_timesteps or args.ppo_timesteps}
        rows = run_methods(
            name, evals, args.seeds, caps, args.ppo, args.out, opt, set(args.skip), ppo_options, args.reference_evals
        )
        reached = print_table(name, evals, rows, opt)
        print_targets(name, evals, reached, rows)
        if args.out is not None and rows:
            reference = opt if opt is not None else min(best_at(r, math.inf) for _, _, r, _, _ in rows)
            plot_ratios(name, evals, rows, reference, args.out / f"{name}_ratio.png")
    if args.step_time_steps and "quadcopter" in args.systems:
        training_step_times("quadcopter", args.step_time_steps)
    if not args.no_step_rates:
        env_step_rates([n for n in args.systems if n in OPTIMUM_TREES] or ["biped"])
    if args.learning_timesteps and args.ppo:
        cartpole_learning(args.learning_timesteps, args.seeds)


if __name__ == "__main__":
    main()
