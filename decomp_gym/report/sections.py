"""The report's sections: each takes the shared :class:`~decomp_gym.report.Context` and returns Markdown."""

from __future__ import annotations

import math
import os
import time
from typing import TYPE_CHECKING

import numpy as np

from ..io import UnsavedResult
from . import markdown as md
from .paper import (
    EXHAUSTIVE_FULL,
    EXHAUSTIVE_QUICK,
    MANIP_COARSE,
    PAPER_DP_SECONDS,
    PAPER_TABLE_II,
    PAPER_TREES,
    QUAD_FULL,
    QUAD_QUICK,
    ROBOTS,
)

__all__ = [
    "MANIP_STARTS",
    "QUADCOPTER_LOOP_TREES",
    "dp_settings",
    "manipulator_basins",
    "manipulator_trajectories",
    "section_counts",
    "section_dp",
    "section_manipulator_loop",
    "section_optima",
    "section_quadcopter_loop",
    "section_search",
    "section_trees",
]

if TYPE_CHECKING:
    from . import Config, Context


#: Column header of closed-loop mean costs: a run that leaves the limits is charged (decomp_gym.costs).
_CHARGED_COST = "mean cost (a run that leaves pays the worst stage cost for the time it did not run)"


def _pyplot():
    import matplotlib.pyplot as plt

    return plt


def _system(name: str):
    from decomp_gym.systems import get_system

    return get_system(name)


def _mode(config: Config) -> str:
    return "**quick run** (short budgets, coarse grids)" if config.quick else "full run (the paper's budgets)"


# ---- section 1: Fig. 2 -----------------------------------------------------------------------------


def section_counts(ctx: Context) -> str:
    """Fig. 2: ``N(n, m)`` for n = 1..12 and m = 2..6, log scale, the robots marked; a table of exact values."""
    from decomp_gym.combinatorics import count

    ns, ms = range(1, 13), range(2, 7)
    values = {(n, m): count(n, m) for n in ns for m in ms}
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    for m in ms:
        ax.semilogy(list(ns), [max(values[n, m], 1) for n in ns], "o-", ms=3, label=f"m = {m} inputs")
    for name, (n, m) in ROBOTS.items():
        ax.semilogy([n], [values[n, m]], "k*", ms=12)
        ax.annotate(
            f"{name}\n{values[n, m]:,}", (n, values[n, m]), textcoords="offset points", xytext=(8, -24), fontsize=8
        )
    ax.set_xlabel("n (state variables)")
    ax.set_ylabel("N(n, m) decompositions")
    ax.set_title("Number of decompositions (exact counts)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(ctx.out / "fig2_counts.png", dpi=120)
    plt.close(fig)
    rows = [[str(n)] + [f"{values[n, m]:,}" for m in ms] for n in ns]
    robots = ", ".join(f"{k} (n={n}, m={m}): {values[n, m]:,}" for k, (n, m) in ROBOTS.items())
    return (
        md.image(
            "fig2_counts.png", "Fig. 2: N(n, m), the number of decompositions, log scale; stars mark the three robots"
        )
        + f"\nThe robots: {robots}.\n\n"
        + md.table(["n \\ m"] + [str(m) for m in ms], rows)
    )


# ---- section 2: certified optima -------------------------------------------------------------------


def section_optima(ctx: Context) -> str:
    """The exhaustive search of the small systems: the certified optimum per system."""
    from decomp_gym.combinatorics import count
    from decomp_gym.exhaustive_search import exhaustive

    cfg = ctx.config
    wanted = EXHAUSTIVE_QUICK if cfg.quick else EXHAUSTIVE_FULL
    rows = []
    notes = []
    for name in cfg.systems:
        system = _system(name)
        total = count(system.n, system.m)
        if name not in wanted:
            why = (
                f"skipped in --quick ({total:,} trees, minutes on two cores); run without --quick"
                if cfg.quick
                else "not certified in this run"
            )
            rows.append([name, f"{total:,}", "no", "-", "-", "-", why])
            continue
        ctx.say(f"exhaustive {name}: {total:,} trees")
        result = exhaustive(system, top=1, workers=cfg.workers)
        if not result.complete:
            ctx.interrupted = True
        best = result.optimum
        ctx.optima[name] = {
            "fitness": best.estimate.fitness,
            "err_lqr": best.estimate.err_lqr,
            "tree": best.tree.notation(system),
            "complete": result.complete,
        }
        rows.append(
            [
                name,
                f"{total:,}",
                "yes" if result.complete else "INCOMPLETE",
                md.num(best.estimate.fitness),
                md.err(best.estimate.err_lqr, best.estimate.floor),
                md.code(best.tree.notation(system)),
                f"{result.seconds:.1f} s",
            ]
        )
    if not cfg.exhaustive:
        notes.append("The exhaustive search was switched off for this run; no optimum is certified.")
    body = "Every decomposition is scored (with provably safe pruning); the best is the certified optimum of F. "
    body += (
        "The times exclude the numba kernels' first-use compile, done before the first section (see the preamble).\n\n"
    )
    body += md.table(
        ["system", "N(n, m)", "certified", "F_opt", "err_lqr", "optimal decomposition", "time / note"], rows
    )
    return md.floor_note(body + ("\n" + "\n".join(notes) + "\n" if notes else ""))


# ---- section 3: Table II ---------------------------------------------------------------------------


def section_search(ctx: Context) -> str:
    """Table II: every method over several runs per system, beside the certified optima and the paper."""
    from decomp_gym.agents.experiment import run_experiment

    cfg = ctx.config
    methods = cfg.search_methods()
    optima = {s: v["fitness"] for s, v in ctx.optima.items() if v.get("complete")}
    total = len(cfg.systems) * len(methods) * cfg.runs
    done = [0]

    def on_run(spec, result) -> None:
        done[0] += 1
        ctx.say(
            f"search run {done[0]}/{total}: {spec.method} on {spec.system}, seed {spec.seed}: {result.unique:,} unique"
        )

    ctx.say(f"search: {total} runs of {', '.join(f'{s} {cfg.seconds[s]:g} s' for s in cfg.systems)}")
    try:
        experiment = run_experiment(
            cfg.systems,
            methods,
            cfg.runs,
            dict(cfg.seconds),
            seed0=cfg.seed,
            optima=optima,
            out=ctx.out / "experiment",
            workers=cfg.workers,
            on_run=on_run,
        )
    except UnsavedResult as exc:  # the runs are done; the table below still shows them
        ctx.say(f"search: {exc}")
        experiment = exc.result
    ctx.experiment = experiment
    rows = []
    for row in experiment.rows:
        opt = ctx.optima.get(row.system)
        paper = PAPER_TABLE_II.get(row.system, {}).get(row.method, ("-", "-", "-"))
        if opt and opt.get("complete"):
            f_opt = md.num(opt["fitness"])
            hit = "-" if row.hit_share is None else f"{row.hit_share:.0%}"
        else:
            f_opt, hit = "not certified", "-"
        unique = f"{row.unique[0]:,.0f} ± {row.unique[1]:,.0f}" if row.runs else "-"
        rows.append(
            [
                row.system,
                row.method,
                str(row.runs),
                md.EXACT if row.exact else md.pair(row.err_lqr),
                md.pair(row.fitness),
                unique,
                md.pair(row.time_to_best, 3),
                f_opt,
                hit,
                paper[0],
                paper[2],
            ]
        )
    budgets = ", ".join(f"{s}: {cfg.seconds[s]:g} s" for s in cfg.systems)
    body = f"{_mode(cfg)}: {cfg.runs} runs per system and method (seeds {cfg.seed}..{cfg.seed + cfg.runs - 1}), budgets per run {budgets}.\n\n"
    body += "Mean ± std over the runs of the best tree's err_lqr and F, the unique decompositions evaluated and the time to the best. "
    body += "F_opt is the certified optimum from the exhaustive search; hit share = runs that reached it. The last two columns are the paper's (5 runs of 300/600/1200 s).\n\n"
    body += md.table(
        [
            "system",
            "method",
            "runs",
            "err_lqr",
            "F",
            "unique",
            "time to best (s)",
            "F_opt",
            "hit share",
            "paper err_lqr",
            "paper unique",
        ],
        rows,
    )
    uncertified = [s for s in cfg.systems if not ctx.optima.get(s, {}).get("complete")]
    for s in uncertified:
        best = _best_found(experiment, s)
        if best is not None:
            body += f"\n**{s}: not certified** (no exhaustive search); the best found by any method is F = {md.num(best[1].fitness)}, err_lqr = {md.err(best[1].err_lqr, best[1].estimate.floor)}: {md.code(best[1].notation)} ({best[0]}).\n"
    if experiment.interrupted:
        ctx.interrupted = True
        body += "\n**Interrupted**: the table holds the runs that finished.\n"
    body += "\n" + md.image(
        "experiment/curves.png", "Best F against time per method and run (log scale; grey band: certified optimum)"
    )
    body += "\nAll runs, curves included: `experiment/experiment.json`; per run: `experiment/runs/`.\n"
    return md.floor_note(body)


def _best_found(experiment, system: str):
    """``(method, ScoredTree)`` of the lowest F over all runs of ``system``, or None."""
    best = None
    for spec, result in experiment.runs:
        if spec.system != system:
            continue
        for tree in result.best:
            if best is None or tree.fitness < best[1].fitness:
                best = (spec.method, tree)
    return best


# ---- section 4: Tables III-V -----------------------------------------------------------------------


def _score(system, text_or_json) -> tuple[object, object]:
    from decomp_gym.estimate import estimate
    from decomp_gym.tree import parse_tree

    tree = parse_tree(text_or_json, system)
    return tree, estimate(system, tree)


def section_trees(ctx: Context) -> str:
    """Tables III-V: the best decomposition per method per robot, and the paper's trees scored by our estimator."""
    cfg = ctx.config
    robots = [s for s in cfg.systems if s in ("cartpole", "biped", "manipulator", "manipulator4", "quadcopter")]
    parts = []
    for name in robots:
        system = _system(name)
        joint = system.m * math.prod(int(k) for k in system.num_points)
        rows = [["optimal (undecomposed)", "pi*", f"{joint:,}", "0", "1", "-"]]
        if ctx.experiment is not None:
            for method in cfg.search_methods():
                found = [
                    (spec, t)
                    for spec, r in ctx.experiment.runs
                    if spec.system == name and spec.method == method
                    for t in r.best
                ]
                if not found:
                    continue
                spec, best = min(found, key=lambda p: p[1].fitness)
                rows.append(
                    [
                        f"{method} (ours, seed {spec.seed})",
                        md.code(best.notation),
                        f"{best.tree.num_policy_parameters(system.num_points):,}",
                        md.err(best.err_lqr, best.estimate.floor),
                        md.num(best.f_comp),
                        md.num(best.fitness),
                    ]
                )
        paper_key = "manipulator" if name.startswith("manipulator") else name
        for label, (text, params) in PAPER_TREES.get(paper_key, {}).items():
            try:
                tree, est = _score(system, text)
            except ValueError as exc:
                rows.append([f"{label} (paper)", md.code(text), f"paper: {params}", f"does not parse: {exc}", "-", "-"])
                continue
            ours = tree.num_policy_parameters(system.num_points)
            rows.append(
                [
                    f"{label} (paper)",
                    md.code(tree.notation(system)),
                    f"{ours:,} (paper: {params})",
                    md.err(est.err_lqr, est.floor),
                    md.num(est.f_comp),
                    md.num(est.fitness),
                ]
            )
        opt = ctx.optima.get(name)
        if opt and opt.get("complete"):
            tree, est = _score(system, opt["tree"])
            rows.append(
                [
                    "certified optimum",
                    md.code(opt["tree"]),
                    f"{tree.num_policy_parameters(system.num_points):,}",
                    md.err(est.err_lqr, est.floor),
                    md.num(est.f_comp),
                    md.num(est.fitness),
                ]
            )
        table = {
            "biped": "Table III",
            "manipulator": "Table IV",
            "manipulator4": "Table IV",
            "quadcopter": "Table V",
        }.get(name, "Extra (not in the paper)")
        parts.append(
            f"### {table}: {name}\n\n"
            + md.table(
                ["decomposition from", "delta (paper notation)", "# policy parameters", "err_lqr", "F_comp", "F"], rows
            )
        )
    note = "Each search row is the tree of lowest F over that method's runs. The paper's trees are scored by our estimator (docs/spec.md section 2).\n"
    note += "The quadcopter's Pareto tree of the paper lists pi_T under two nodes; it is transcribed with pi_T under F_phi only (this gives the paper's 14,263,214 parameters). "
    note += "Our parameter counts follow the spec (sum over nodes of |U_v| prod num_points[X^_v]); they match the paper's everywhere except the manipulator's MCTS tree, "
    note += "where the paper's 97,682 counts one table per node instead of one per input (ours: 2 x 97,682).\n\n"
    return md.floor_note(note + "\n".join(parts))


# ---- section 5: policy compute times ---------------------------------------------------------------


def dp_settings(system, quick: bool) -> dict:
    """DP overrides of the compute-time section: fewer iterations in ``quick``, the system's defaults otherwise."""
    return {"max_iter": min(200, int(system.max_iter))} if quick else {}


def _iterations(policy) -> str:
    return ", ".join(f"{s['iterations']}{'' if s['converged'] else '*'}" for s in policy.summary())


#: The quadcopter's paper trees the closed-loop section solves, in order; the compute-time table points at the first.
QUADCOPTER_LOOP_TREES = ("Pareto", "Heuristic")


def section_dp(ctx: Context) -> str:
    """DP time on this CPU for the GA decompositions of the biped and the manipulator, beside the paper's.

    Both solvers run: the semi-Lagrangian one (the default) and the paper's scheme (``method="paper"``).
    The quadcopter's row names the tree whose solve the closed-loop section times. The kernels were
    compiled before the report's first section (:func:`decomp_gym.warmup.warm_up`), so no row contains that.
    """
    try:
        from decomp_gym.synthesis import solve
    except Exception as exc:  # noqa: BLE001 - another helper's module; its absence only drops this section
        return f"Policy synthesis is not available (`{type(exc).__name__}: {exc}`); no compute times.\n"
    cfg = ctx.config
    rows = []
    for name in ("biped", "manipulator"):
        system = _system(name)
        tree, _ = _score(system, PAPER_TREES[name]["GA"][0])
        for method in ("semi_lagrangian", "paper"):
            options = {**(dp_settings(system, cfg.quick) if method == "paper" else {}), "method": method}
            ctx.say(f"DP: {name} GA decomposition, {method} ({options})")
            start = time.perf_counter()
            try:
                policy = solve(system, tree, seed=cfg.seed, **options)
            except Exception as exc:  # noqa: BLE001 - report the failure in the row
                rows.append(
                    [
                        name,
                        "GA " + md.code(tree.notation(system)),
                        method,
                        "-",
                        f"failed: {type(exc).__name__}: {exc}",
                        f"{PAPER_DP_SECONDS[name]:g}",
                        "-",
                    ]
                )
                continue
            wall = time.perf_counter() - start
            if method == "semi_lagrangian":
                ctx.policies[name] = policy
                grid = "system grid"
            else:
                cap = options.get("max_iter", system.max_iter)
                grid = f"system grid, max_iter {cap}" + (" (quick: fewer iterations)" if "max_iter" in options else "")
            rows.append(
                [
                    name,
                    "GA " + md.code(tree.notation(system)),
                    method,
                    grid,
                    f"{wall:.2f}",
                    f"{PAPER_DP_SECONDS[name]:g}",
                    _iterations(policy),
                ]
            )
    quad = QUADCOPTER_LOOP_TREES[0]
    quad_tree, _ = _score(_system("quadcopter"), PAPER_TREES["quadcopter"][quad][0])
    rows.append(
        [
            "quadcopter",
            f"{quad} " + md.code(quad_tree.notation(_system("quadcopter"))),
            "semi_lagrangian",
            "-",
            f"solved and timed in 'Closed loop: the quadcopter' (this {quad} tree)",
            f"{PAPER_DP_SECONDS['quadcopter']:g} (its GA tree)",
            "-",
        ]
    )
    body = f"{_mode(cfg)}. On this machine's CPU ({os.cpu_count()} cores), one process: the semi-Lagrangian DP (the default: "
    body += "steps of about one cell, evaluation to a relative value tolerance of 1e-6, deterministic minimisation per input) "
    body += "and docs/spec.md section 4's modified policy iteration (`method=\"paper\"`). The paper's times are MATLAB on an RTX 2080 Ti. "
    body += "No time here includes the numba kernels' first-use compile: it was done before the first section (see the preamble).\n\n"
    body += md.table(
        [
            "system",
            "decomposition",
            "solver",
            "settings",
            "our DP time (s)",
            "paper (s)",
            "iterations per node (* = not converged)",
        ],
        rows,
    )
    if cfg.quick:
        body += "\n**Quick run:** the paper scheme's iteration cap is lowered, so its times are lower bounds of a converged solve.\n"
    return body


# ---- section 6: closed loop ------------------------------------------------------------------------


#: The manipulator's two swing-up starts of its trajectory figure.
MANIP_STARTS = ((np.pi - 0.8, 0.5, -0.5, 0.4, 0, 0, 0, 0), (np.pi + 0.9, -0.6, 0.3, 0.0, 0.3, 0, 0, 0))


def manipulator_trajectories(policies: dict, system, out) -> dict:
    """Roll each policy out from :data:`MANIP_STARTS` and plot them to ``out/manipulator_trajectories.png``.

    Parameters
    ----------
    policies : dict
        Label -> policy (anything :func:`decomp_gym.closedloop.simulate` takes).
    system : System
        The manipulator.
    out : pathlib.Path
        Folder of the figure.

    Returns
    -------
    dict
        Label -> the :class:`~decomp_gym.closedloop.BatchRollout` from the starts (runs may leave the limits).
    """
    from decomp_gym import closedloop as cl

    x0s = np.array(MANIP_STARTS)
    runs = {label: cl.simulate(pol, x0s, system, stop_outside_limits=False) for label, pol in policies.items()}
    trajs = {label: [run.trajectory(k) for k in range(len(x0s))] for label, run in runs.items()}
    cl.plot_trajectories(
        trajs,
        system,
        out / "manipulator_trajectories.png",
        title="manipulator swing-up from two starts, one colour per policy (dashed: not at the goal after 4 s)",
    )
    return runs


def manipulator_basins(policies: dict, system, out, points: int) -> dict:
    """Basin slices over ``(theta_1, theta_2)`` of every policy but the LQR, plotted to ``out/manipulator_basins.png``.

    Parameters
    ----------
    policies : dict
        Label -> policy; labels containing ``"LQR"`` are left out.
    system : System
        The manipulator.
    out : pathlib.Path
        Folder of the figure.
    points : int
        Grid points per axis of the slice.

    Returns
    -------
    dict
        Label -> :class:`~decomp_gym.closedloop.Basin`.
    """
    from decomp_gym import closedloop as cl

    slices = {
        label: cl.basin_slice(pol, system, states=("theta_1", "theta_2"), points=points)
        for label, pol in policies.items()
        if "LQR" not in label
    }
    cl.plot_basin(
        slices,
        system,
        out / "manipulator_basins.png",
        title="manipulator: basin over (theta_1, theta_2), the rest at the goal",
    )
    return slices


def section_manipulator_loop(ctx: Context) -> str:
    """The manipulator: decentralised (GA) against joints 1-2 / 3-4 coupled (MCTS), trajectories and basins."""
    from decomp_gym import closedloop as cl
    from decomp_gym.synthesis import solve

    cfg = ctx.config
    system = _system("manipulator")
    # the full run solves both trees on the paper's grids; --quick on a coarse one
    options = {"num_points": MANIP_COARSE["num_points"]} if cfg.quick else {}
    tag = "coarse" if cfg.quick else "system grid"
    policies, times = {}, {}
    for label in ("GA", "MCTS"):
        tree, _ = _score(system, PAPER_TREES["manipulator"][label][0])
        ctx.say(f"closed loop: solving the manipulator's {label} decomposition ({tag})")
        start = time.perf_counter()
        policies[f"{label} ({tag})"] = solve(system, tree, seed=cfg.seed, **options)
        times[label] = time.perf_counter() - start
    if "manipulator" in ctx.policies and cfg.quick:
        policies["GA (system grid)"] = ctx.policies["manipulator"]
    policies["LQR (joint)"] = cl.lqr_policy(system)
    manipulator_trajectories(policies, system, ctx.out)
    X = cl.sample_states(system, 32 if cfg.quick else 200, cfg.seed, "state_bounds")
    rows = []
    for label, pol in policies.items():
        runs = cl.simulate(pol, X, system, record=False)
        free = cl.simulate(pol, X, system, record=False, stop_outside_limits=False)
        rows.append(
            [
                label,
                f"{100 * np.mean(runs.success):.0f}%",
                f"{100 * np.mean(runs.terminated):.0f}%",
                f"{100 * np.mean(free.success):.0f}%",
                f"{np.mean(runs.costs):.4g}",
            ]
        )
    points = 9 if cfg.quick else 15
    manipulator_basins(policies, system, ctx.out, points)
    grid = "coarse grid (9 points per angle, 7 per rate)" if cfg.quick else "system grid (the paper's)"
    body = f"{_mode(cfg)}. Both decompositions solved by the semi-Lagrangian DP on the same {grid} (GA {times['GA']:.1f} s, MCTS {times['MCTS']:.1f} s); analytic model, 4 s.\n"
    body += "The paper: the decentralised policy swings up, the coupled one (lower err_lqr) diverges under the input limits.\n\n"
    body += md.image(
        "manipulator_trajectories.png",
        "Manipulator: closed-loop trajectories, GA (decentralised) vs MCTS (1-2/3-4 coupled) vs joint LQR",
    )
    header = ["policy", f"success from {len(X)} states in state_bounds", "left the limits (run stopped)"]
    body += "\n" + md.table(header + ["success if runs may leave the limits", _CHARGED_COST], rows)
    if cfg.quick:
        body += "\nGA (system grid) is the policy of the compute-time section."
    body += " The joint LQR is unconstrained by the grid but clipped to the input limits.\n"
    body += "\n" + md.image(
        "manipulator_basins.png", f"Manipulator: basin of attraction over (theta_1, theta_2), {points}x{points} grid"
    )
    return body


def section_quadcopter_loop(ctx: Context) -> str:
    """The quadcopter: the Pareto tree (the certified optimum) and the heuristic against the joint LQR."""
    from decomp_gym import closedloop as cl
    from decomp_gym.synthesis import solve

    cfg = ctx.config
    system = _system("quadcopter")
    policies, notes = {}, []
    for label in QUADCOPTER_LOOP_TREES:
        tree, est = _score(system, PAPER_TREES["quadcopter"][label][0])
        # the heuristic's nodes are small: the system grid always; the Pareto tree's 8-D node is coarse in --quick
        options = dict(QUAD_QUICK) if (cfg.quick and label == "Pareto") else dict(QUAD_FULL)
        ctx.say(f"closed loop: solving the quadcopter's {label} tree ({options})")
        start = time.perf_counter()
        policies[f"{label} (DP)"] = policy = solve(system, tree, seed=cfg.seed, **options)
        seconds = time.perf_counter() - start
        grid = (
            f"the paper's grid, nodes over {options['max_node_points']:,} points coarsened"
            if "max_node_points" in options
            else "the paper's grid"
        )
        notes.append(
            f"{label} {md.code(tree.notation(system))} (err_lqr = {md.err(est.err_lqr, est.floor)}): {grid}, h_max {options.get('h_max', 0.01)} s, "
            f"{seconds:.1f} s, iterations per node {_iterations(policy)}"
        )
    lqr = cl.lqr_policy(system)
    policies["LQR (joint)"] = lqr
    x0 = np.array([1.2, 0.4, -0.3, 0.3, 0.5, -0.5, 0.3, 0.2, -0.2, 0.1])
    trajs = {
        label: cl.simulate_one(pol, x0, system, stop_outside_limits="LQR" in label) for label, pol in policies.items()
    }
    cl.plot_trajectories(
        trajs, system, ctx.out / "quadcopter_trajectories.png", title="quadcopter: hover from a tilted, moving start"
    )
    X = cl.sample_states(system, 24 if cfg.quick else 200, cfg.seed, "state_bounds")  # already inside limits
    rows = []
    for label, pol in policies.items():
        runs = cl.simulate(pol, X, system, record=False, dt=1e-3)
        rows.append(
            [
                label,
                f"{100 * np.mean(runs.success):.0f}%",
                f"{100 * np.mean(runs.terminated):.0f}%",
                f"{np.mean(runs.costs):.4g}",
            ]
        )
    points = 9 if cfg.quick else 13
    sl = {
        label: cl.basin_slice(pol, system, states=("phi", "dy"), points=points, box=system.state_bounds[[1, 5]])
        for label, pol in policies.items()
    }
    _, _, phis, dys = next(iter(sl.values())).axes
    span = f"phi in [{phis[0]:.3g}, {phis[-1]:.3g}], dy in [{dys[0]:.3g}, {dys[-1]:.3g}]"
    cl.plot_basin(
        sl,
        system,
        ctx.out / "quadcopter_basins.png",
        title="quadcopter: basin over (phi, dy) in state_bounds clipped to limits, the rest at the goal",
    )
    body = (
        f"{_mode(cfg)}. Solved by the semi-Lagrangian DP: "
        + "; ".join(notes)
        + ". Analytic model, inputs held 1 ms, 4 s.\n"
    )
    body += (
        "The paper: the heuristic fails to stabilise the attitude and bring the quadcopter to rest; the Pareto tree "
    )
    body += (
        "(here the certified optimum, T -> F_phi -> F_theta beside F_psi) is the decomposition worth its policy.\n\n"
    )
    body += md.image(
        "quadcopter_trajectories.png", "Quadcopter: the Pareto and heuristic decompositions vs the joint LQR"
    )
    body += "\n" + md.table(
        [
            "policy",
            f"success from {len(X)} states in state_bounds (clipped to limits)",
            "left the limits",
            _CHARGED_COST,
        ],
        rows,
    )
    body += "\n" + md.image(
        "quadcopter_basins.png",
        f"Quadcopter: basin over (phi, dy), {points}x{points} grid over state_bounds clipped to limits ({span})",
    )
    return md.floor_note(body)
