"""The report's Fig. 3: the biped's optimal (joint) policy beside the paper's heuristic, GA, MCTS and random trees.

The paper's figure shows closed-loop trajectories and basins of the optimal policy (magenta), the heuristic
(blue) and the best trees of GA (yellow), MCTS (cyan) and random sampling (green). Here every policy is solved
by the semi-Lagrangian DP on the same grid: the paper's in the full run (the joint policy's 13.2 M points
take hours on a CPU, so a solved one can be handed in, ``Config.biped_optimal``), a coarse one in ``--quick``.
Beside the figure, the table the paper lacks: each tree's ``err_lqr`` and its true value error against the
optimal policy (:func:`decomp_gym.estimate.true_value_error`).
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

import numpy as np

from . import markdown as md
from .paper import PAPER_TREES

if TYPE_CHECKING:
    from . import Context

__all__ = ["BIPED_COLORS", "BIPED_QUICK", "BIPED_RUNS", "BIPED_STARTS", "biped_policies", "section_biped_loop"]

#: The paper's colours: the optimal policy magenta, the heuristic blue, GA yellow, MCTS cyan, random green.
BIPED_COLORS = {"optimal": "magenta", "Heuristic": "blue", "GA": "gold", "MCTS": "cyan", "Random": "green"}

#: ``--quick``: every policy, the joint one included, on 7 points per state (117,649 points on the joint node).
BIPED_QUICK = {"num_points": 7}

#: Closed-loop starts in state_bounds and basin points per axis: ``--quick`` and the full run.
BIPED_RUNS = {
    "quick": {"starts": 24, "basin_points": 9, "seconds": 4.0},
    "full": {"starts": 200, "basin_points": 15, "seconds": 4.0},
}

#: Starts of the trajectory panel: leaning forward and sinking, leaning back and rising (inside state_bounds).
BIPED_STARTS = ((0.99, np.pi / 2 + 0.38, 0.08, -0.25, 0.15, -0.15), (0.96, np.pi / 2 + 0.32, -0.08, 0.2, -0.15, 0.1))


def biped_policies(ctx: Context) -> tuple[dict, dict]:
    """The optimal policy and the paper's four trees' policies, each solved on the section's grid.

    Returns
    -------
    policies : dict
        Label (``"optimal"``, ``"Heuristic"``, ``"GA"``, ``"MCTS"``, ``"Random"``) -> DecomposedPolicy.
    notes : dict
        Label -> how it was obtained (grid, seconds, iterations), for the text.
    """
    from decomp_gym.synthesis import DecomposedPolicy, solve
    from decomp_gym.systems import get_system
    from decomp_gym.tree import InputTree, parse_tree

    cfg = ctx.config
    system = get_system("biped")
    options = dict(BIPED_QUICK) if cfg.quick else {}
    policies, notes = {}, {}
    if cfg.biped_optimal is not None:
        optimal = DecomposedPolicy.load(cfg.biped_optimal, system)
        if optimal.tree.is_decomposition or not optimal.complete:
            raise ValueError(f"{cfg.biped_optimal} is not a complete joint biped policy ('solve biped joint')")
        options = {"num_points": list(optimal.settings.num_points)}
        notes["optimal"] = f"loaded from {cfg.biped_optimal}"
        policies["optimal"] = optimal
    labels = ["optimal", "Heuristic", "GA", "MCTS", "Random"]
    for label in labels:
        if label in policies:
            continue
        tree = InputTree.undecomposed(system.n, system.m) if label == "optimal" else None
        if tree is None:
            tree = parse_tree(PAPER_TREES["biped"][label][0], system)
        ctx.say(f"Fig. 3: solving the biped's {label} policy ({options or 'the paper grid'})")
        start = time.perf_counter()
        policies[label] = policy = solve(system, tree, seed=cfg.seed, **options)
        notes[label] = f"{time.perf_counter() - start:.1f} s, iterations per node " + ", ".join(
            f"{s.iterations}{'' if s.converged else '*'}" for s in policy.solutions
        )
    return {label: policies[label] for label in labels}, notes


def section_biped_loop(ctx: Context) -> str:
    """Fig. 3: trajectories and basins of the biped's optimal policy and the paper's trees, with their true errors."""
    from decomp_gym import closedloop as cl
    from decomp_gym.estimate import estimate, true_value_error

    cfg = ctx.config
    policies, notes = biped_policies(ctx)
    optimal = policies["optimal"]
    system = optimal.system
    grid = optimal.solutions[0].grid
    where = (
        f"a **coarse** joint grid ({' x '.join(str(k) for k in grid.shape)} = {grid.size:,} points; the paper's has "
        "13,216,476)"
        if grid.size < 13_216_476
        else f"the paper's grid ({grid.size:,} points on the joint node)"
    )
    rows = []
    runs_of = BIPED_RUNS["quick" if cfg.quick else "full"]
    X = cl.sample_states(system, runs_of["starts"], cfg.seed, "state_bounds")
    for label, policy in policies.items():
        ctx.say(f"Fig. 3: the {label} policy's true value error and closed loop")
        runs = cl.simulate(policy, X, system, record=False, seconds=runs_of["seconds"])
        row = [label, md.code(policy.tree.notation(system)) if policy.tree.is_decomposition else "joint (undecomposed)"]
        if label == "optimal":
            row += ["0", "0", "0"]
        else:
            lqr = estimate(system, policy.tree).err_lqr
            got = true_value_error(policy, optimal)
            row += [md.num(lqr), md.num(got.err_true), md.num(got.relative, 3)]
        row += [f"{100 * np.mean(runs.success):.0f}%", f"{np.mean(runs.costs):.4g}", notes[label]]
        rows.append(row)
    trajectories = {}
    for k, x0 in enumerate(np.array(BIPED_STARTS)):
        for label, policy in policies.items():
            trajectories[f"{label} #{k + 1}"] = cl.simulate_one(policy, x0, system, seconds=runs_of["seconds"])
    colors = {f"{label} #{k + 1}": BIPED_COLORS[label] for label in policies for k in range(len(BIPED_STARTS))}
    cl.plot_trajectories(
        trajectories,
        system,
        ctx.out / "biped_trajectories.png",
        title=f"biped: closed loop (dashed: not at the goal after {runs_of['seconds']:g} s)",
        colors=colors,
    )
    points = runs_of["basin_points"]
    basins = {
        label: cl.basin_slice(policy, system, states=("dx", "dz"), points=points, seconds=runs_of["seconds"])
        for label, policy in policies.items()
    }
    cl.plot_basin(
        basins,
        system,
        ctx.out / "biped_basins.png",
        title="biped: basin over (dx, dz), the rest at the goal",
        colors=BIPED_COLORS,
    )
    body = (
        f"{'**quick run**' if cfg.quick else 'full run'}: every policy solved by the semi-Lagrangian DP on {where}, "
        f"seed {cfg.seed}; analytic model, {runs_of['seconds']:g} s, from {len(X)} seeded starts in state_bounds.\n"
    )
    body += (
        "err_true is the mean over state_bounds of V_delta - V*, the quantity err_lqr estimates: each tree's policy "
        "evaluated on the joint grid against the optimal policy's value; relative is the mean of (V_delta - V*) / V*. "
        "The paper shows the figure only (the optimal policy took it 1.7 h on an RTX 2080 Ti).\n\n"
    )
    body += md.image(
        "biped_trajectories.png",
        "Biped: optimal (magenta), heuristic (blue), GA (yellow), MCTS (cyan), random (green)",
    )
    body += "\n" + md.table(
        [
            "policy",
            "tree",
            "err_lqr",
            "err_true",
            "relative",
            f"success from {len(X)} starts",
            "mean cost",
            "solve",
        ],
        rows,
    )
    body += "\n" + md.image("biped_basins.png", f"Biped: basins over (dx, dz), {points}x{points} grid")
    return body
