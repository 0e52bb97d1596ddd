"""Stage 7, report: ``report.md`` and its figures (the chosen tree, the Pareto front with the candidates and the
choice, the chosen policy's trajectories against the joint LQR's, a basin slice, and the estimates against the
measured cost), written from ``design.json``'s content."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from ..closedloop import basin_slice, env_factory, lqr_policy, rollout, simulate_one
from ..costs import start_box
from ..estimate.lqr import reference
from ..io import write_text_atomic
from ..plots import draw_tree, plot_basin, plot_estimates, plot_front, plot_trajectories
from ..report import markdown as md
from ..synthesis import DecomposedPolicy
from ..systems.problem import ControlProblem
from ..tree import parse_tree
from .store import DesignFolder
from .verify import verification_starts

__all__ = ["COARSE_GRID_CAVEAT", "basin_states", "write_report"]

COARSE_GRID_CAVEAT = (
    "A coarse grid can mislead: the closed loop of a policy solved on a coarse grid says little about the same tree "
    "on a fine one. On the quadcopter, trees that fly on the paper's grid fail from most starts when their 8-D node "
    "is coarsened to 3-5 points per state."
)


def basin_states(system: ControlProblem) -> tuple[int, int]:
    """The two states the report's basin slice spans: those whose deviation over the start box costs the joint
    LQR most (``P*_ii`` times the squared width of the box)."""
    box = start_box(system)
    weight = np.diag(reference(system).P) * (box[:, 1] - box[:, 0]) ** 2
    first, second = np.argsort(-weight, kind="stable")[:2]
    return int(first), int(second)


def _coarse(system: ControlProblem, settings: dict) -> bool:
    points = settings.get("num_points") or list(system.num_points)
    return settings.get("max_node_points") is not None or any(p < q for p, q in zip(points, system.num_points))


def _fmt(value, digits: int = 4) -> str:
    if value is None:
        return "-"
    if isinstance(value, str):
        return value
    if isinstance(value, float) and not math.isfinite(value):
        return "inf"
    return f"{value:.{digits}g}"


def _pct(value) -> str:
    return "-" if value is None else f"{100 * value:.0f}%"


def write_report(
    system: ControlProblem, folder: DesignFolder, document: dict, simulator: str, say: Callable[[str], None]
) -> None:
    """Draw the figures under ``figures/`` and write ``report.md`` (each atomically) from ``document``."""
    figures = folder.path("figures")
    figures.mkdir(parents=True, exist_ok=True)
    rows = document["candidates"]
    chosen = document["chosen"]
    stages = document["stages"]
    tree = parse_tree(chosen["tree_json"], system)
    policy = DecomposedPolicy.load(folder.path("policy.npz"), system)
    lqr = lqr_policy(system)
    label = f"candidate {chosen['index']}"
    say("report: figures")

    draw_tree(system, tree, figures / "tree.png", title=f"{label}: {tree.notation(system)}")

    points = {f"candidate {r['index']}": (r["f_comp"], max(r["fitness"] / r["f_comp"], 1e-300)) for r in rows}
    plot_front(
        points,
        figures / "front.png",
        front=[f"candidate {r['index']}" for r in rows if r["pareto"]],
        marked=[f"candidate {r['index']}" for r in rows if r["solved"]],
        chosen=label,
        ylabel="F_err = 1 - exp(-max(|err_lqr|, eps))",
        title=f"{system.name}: candidates ({stages['candidates']['method']}), solved ringed, chosen starred",
    )

    x0 = verification_starts(system, 1, document["config"]["seed"])[0]
    seconds = document["config"]["seconds"]
    if simulator == "mujoco":
        factory = env_factory(system)
        trajs = {label: rollout(policy, factory, x0, system, seconds=seconds)}
        trajs["joint LQR"] = rollout(lqr, factory, x0, system, seconds=seconds)
    else:
        trajs = {label: simulate_one(policy, x0, system, seconds=seconds)}
        trajs["joint LQR"] = simulate_one(lqr, x0, system, seconds=seconds)
    where = f"{system.env_id} (MuJoCo)" if simulator == "mujoco" else "the analytic model"
    plot_trajectories(trajs, system, figures / "trajectories.png", title=f"{system.name} in {where}, the first start")

    i, j = basin_states(system)
    box = start_box(system)[[i, j]]
    box = np.column_stack([np.minimum(box[:, 0], system.goal[[i, j]]), np.maximum(box[:, 1], system.goal[[i, j]])])
    points_per_state = document["config"]["basin_points"]
    slices = {
        name: basin_slice(pol, system, states=(i, j), points=points_per_state, box=box, seconds=seconds)
        for name, pol in ((label, policy), ("joint LQR", lqr))
    }
    plot_basin(
        slices,
        system,
        figures / "basin.png",
        title=f"basin over ({system.state_names[i]}, {system.state_names[j]}) over the start box and the goal, the rest "
        "at the goal (analytic model)",
    )

    flown = [r for r in rows if r["closed_loop"] is not None]
    measured = {f"candidate {r['index']}": r["closed_loop"]["mean_cost"] for r in flown}
    estimates = {
        "err_lqr": {f"candidate {r['index']}": float(r["err_lqr"]) for r in flown},
        "err_cl": {f"candidate {r['index']}": float(r["err_cl"]) for r in flown if r["err_cl"] is not None},
    }
    plot_estimates(
        estimates,
        measured,
        figures / "estimates.png",
        chosen=label,
        correlations=document["rank_correlation"],
        title=f"{system.name}: estimates against the mean cost measured in {where}",
    )
    write_text_atomic(folder.path("report.md"), _markdown(system, document, simulator, slices, (i, j)))
    say(f"report: {folder.path('report.md')}")


def _markdown(system: ControlProblem, document: dict, simulator: str, slices: dict, axes: tuple[int, int]) -> str:
    stages, config, rows = document["stages"], document["config"], document["candidates"]
    chosen, choice = document["chosen"], stages["choose"]
    refs = document["references"]
    lqr = refs["joint LQR"]
    starts = stages["verify"]["starts"]
    label = f"candidate {chosen['index']}"
    loop = chosen["closed_loop"]
    if simulator == "mujoco":
        where = f"in the MuJoCo env `{system.env_id}`"
    elif config["simulator"] == "analytic":
        where = "on the analytic model (RK4 on f), as asked (`--analytic`)"
    else:
        where = f"on the analytic model (RK4 on f): {system.name} names no MuJoCo env"
    verdict = (
        f"**Verified**: it reaches the joint LQR's success within {100 * config['margin']:.0f} points."
        if choice["verified"]
        else f"**No verified decomposition was found**: no candidate reaches the joint LQR's success within "
        f"{100 * config['margin']:.0f} points. The best is written anyway; do not trust it to do the job."
    )
    out = [f"# Design: {system.name}\n"]
    out.append(
        f"Chosen: **{label}** {md.code(chosen['tree'])}: {_pct(loop['success_rate'])} success from {starts} seeded "
        f"starts {where}, mean discounted cost {_fmt(loop['mean_cost'])}, {_pct(loop['left_limits'])} left the "
        f"limits; the joint LQR (inputs clipped): {_pct(lqr['success_rate'])}, {_fmt(lqr['mean_cost'])}. {verdict}\n"
    )
    out.append(f"Why: {choice['reason']}.\n")
    out.append(
        "The policy is `policy.npz` (for `decomp-gym rollout`, `basin` and `show`); every candidate's is under "
        "`policies/`, and `design.json` holds every stage.\n"
    )
    out.append("## Stages\n")
    cand = stages["candidates"]
    budget = stages["budget"]
    scr = stages["screen"]
    solve = stages["solve"]
    kept = sum(f["kept"] for f in budget["fits"])
    stage_rows = [
        [
            "candidates",
            f"{cand['method']}: {len(cand['candidates'])} distinct trees"
            + (
                " (certified top and Pareto set)"
                if cand["certified"]
                else " (best of the GA runs and the NSGA-II front)"
            ),
            f"{cand['seconds']:.1f} s",
        ],
        [
            "budget",
            f"{kept} fit {budget['allowance']:,.0f} s (load x{budget['slowdown']:.2g}); "
            f"{len(budget['fits']) - kept} dropped",
            "-",
        ],
        [
            "screen",
            f"err_cl from {scr['starts']} starts, orders the {len(scr['screened'])} kept",
            f"{scr['seconds']:.1f} s",
        ],
        [
            "solve",
            f"{len(solve['jobs'])} solved: {', '.join(j['label'] for j in solve['jobs'])}",
            f"{sum(s['seconds'] for s in solve['solved']):.1f} s of DP",
        ],
        ["verify", f"{len(stages['verify']['flown'])} policies from {starts} starts {where}", "-"],
        ["choose", f"{label} ({'verified' if choice['verified'] else 'NOT verified'})", "-"],
    ]
    out.append(md.table(["stage", "what", "time"], stage_rows))
    out.append(f"Whole run: {document['elapsed']:.0f} s wall of a budget of {config['budget']:.0f} s.\n")
    written = document["solver_settings"]
    settings = {**written, **written.get("solver", {})}  # the common part and the solver's (flat in 0.1.0's files)
    grid = f"grid {settings['num_points']}" + (
        f", nodes over {settings['max_node_points']:,} points coarsened" if settings.get("max_node_points") else ""
    )
    out.append(f"DP: {settings['method']}, {grid}, h_max {settings.get('h_max', '-')} s, seed {config['seed']}.\n")
    if _coarse(system, settings):
        out.append(f"> {COARSE_GRID_CAVEAT}\n")
    out.append("## Candidates\n")
    table = []
    for r in rows:
        cl = r["closed_loop"]
        note = "**chosen**" if r["chosen"] else (r["dropped_because"] or ("" if r["solved"] else "not solved"))
        table.append(
            [
                str(r["index"]),
                md.code(r["tree"]),
                _fmt(r["err_lqr"]),
                _fmt(r["err_cl"]),
                f"{r['params']:,}",
                _fmt(r["projected_dp_seconds"], 3),
                _fmt(r["measured_dp_seconds"], 3),
                "-" if cl is None else _pct(cl["success_rate"]),
                "-" if cl is None else _fmt(cl["mean_cost"]),
                "-" if cl is None else _pct(cl["left_limits"]),
                note,
            ]
        )
    out.append(
        md.table(
            [
                "#",
                "tree",
                "err_lqr",
                "err_cl",
                "params",
                "DP s projected",
                "DP s measured",
                "success",
                "cost",
                "left",
                "",
            ],
            table,
        )
    )
    out.append("## References\n")
    ref_rows = [
        [name, _pct(v["success_rate"]), _fmt(v["mean_cost"]), _pct(v["left_limits"])] for name, v in refs.items()
    ]
    heuristic = solve.get("heuristic")
    if system.heuristic is None:
        ref_rows.append(["heuristic", "-", "-", f"{system.name} names none"])
    elif heuristic:
        ref_rows.append(["heuristic", "-", "-", heuristic])
    out.append(md.table(["reference", "success", "mean cost", "left the limits"], ref_rows))
    corr = document["rank_correlation"]
    out.append("## Do the estimates rank the policies?\n")
    out.append(
        f"Spearman rank correlation with the mean cost measured here, over the {corr['flown']} candidates flown "
        f"(1: the same order; '-': fewer than three, or a constant): err_lqr {_fmt(corr['err_lqr'], 2)}, err_cl "
        f"{_fmt(corr['err_cl'], 2)}, F {_fmt(corr['fitness'], 2)}. Projected against measured DP time: "
        f"{_fmt(corr['projected_dp_seconds'], 2)}. The estimates order the candidates; only the closed loop "
        "decides.\n"
    )
    i, j = axes
    out.append("## Figures\n")
    out.append(md.image("figures/tree.png", f"The chosen tree, {label}"))
    out.append(
        md.image("figures/front.png", "Candidates on (F_comp, F_err), the Pareto front, the solved ones and the choice")
    )
    out.append(
        md.image("figures/trajectories.png", f"The chosen policy against the joint LQR from the first start, {where}")
    )
    shares = ", ".join(f"{name} {100 * b.success_rate:.0f}%" for name, b in slices.items())
    out.append(
        md.image(
            "figures/basin.png",
            f"Basin slice over ({system.state_names[i]}, {system.state_names[j]}) over the start box and the goal, the "
            f"other states at the goal, analytic model: {shares}",
        )
    )
    out.append(md.image("figures/estimates.png", "Each flown candidate's estimates against its measured mean cost"))
    return "\n".join(out)
