"""Rank correlation of ``err_lqr``, ``err_cl`` and ``err_ddp`` with the closed-loop cost of the DP policies in MuJoCo.

Usage (docs/results.md's "Estimate validation" figures; the DP runs and the DDP runs were made apart and joined)::

    decomp-gym exhaustive biped --top 10 --out biped_exhaustive.json
    python benchmarks/estimates.py --system biped --top-from biped_exhaustive.json \
        --set max_node_points=20000 --ddp-starts 0 --out dp
    python benchmarks/estimates.py --system biped --top-from biped_exhaustive.json \
        --set max_node_points=20000 --ddp-starts 8 --ddp-seconds 2 --ddp-iter 10 --no-dp --out ddp
    python benchmarks/estimates.py --system biped --top-from biped_exhaustive.json \
        --set max_node_points=20000 --ddp-starts 8 --ddp-seconds 2 --ddp-iter 10 \
        --reuse dp/biped.json ddp/biped.json --out joined
    decomp-gym exhaustive manipulator --top 10 --workers 1 --yes --out manipulator_exhaustive.json  # 17 min
    python benchmarks/estimates.py --system manipulator --top-from manipulator_exhaustive.json \
        --ddp-starts 4 --ddp-seconds 2 --ddp-iter 10 --out manipulator
    decomp-gym exhaustive quadcopter --top 10 --workers 2 --yes --out quad_exhaustive.json  # 5 min
    python benchmarks/estimates.py --system quadcopter --top-from quad_exhaustive.json \
        --set h_max=0.05 max_node_points=80000 --ddp-starts 0 --out dp
    python benchmarks/estimates.py --system quadcopter --top-from quad_exhaustive.json \
        --set h_max=0.05 max_node_points=80000 --ddp-starts 4 --ddp-seconds 4 --ddp-iter 10 --no-dp --out ddp
    python benchmarks/estimates.py --system quadcopter --top-from quad_exhaustive.json \
        --set h_max=0.05 max_node_points=80000 --ddp-starts 4 --ddp-seconds 4 --ddp-iter 10 \
        --reuse dp/quadcopter.json ddp/quadcopter.json --out joined

The quadcopter's DP runs on ``QUAD_QUICK``'s grid (:data:`decomp_gym.report.paper.QUAD_QUICK`), 7-240 s a
tree (the MCTS tree's 3-input 8-D node the longest); the DDP about 17 s a tree for 4 starts.

The trees are the paper's (tables III-V, :data:`decomp_gym.report.paper.PAPER_TREES`) and the top
list of an ``exhaustive`` result (``--top-from``; ``decomp-gym exhaustive SYSTEM --top 10``, the
certified ranking), without repeats. Per tree:

- ``err_lqr`` (:class:`~decomp_gym.estimate.Evaluator`);
- ``err_cl`` over ``--cl-starts`` seeded starts x 4 s (:func:`~decomp_gym.estimate.closed_loop_estimates`);
- ``err_ddp`` over ``--ddp-starts`` starts x ``--ddp-seconds`` (:func:`~decomp_gym.estimate.ddp_estimates`;
  skipped with ``--ddp-starts 0``);
- the DP policy (the semi-Lagrangian solver, the system's settings changed by ``--set``; each node's
  grid is written to the output), rolled out in the system's MuJoCo env
  (:func:`~decomp_gym.closedloop.rollout`) from ``--starts`` seeded starts (seed 1, so not the
  estimates' own starts) for 4 s: its mean discounted cost and success rate.

Then the Spearman rank correlation of each estimate with the mean MuJoCo cost over the trees whose
DP finished. An estimate that is infinite (no gain, a diverged run) ranks last, as ``filter`` ranks it.
``rho_tied`` ties the estimates within :data:`ZERO` of 0: on the quadcopter 12 of the 13 trees are
exact (``err_lqr`` about 1e-29, ``err_cl`` 1e-16), and ``rho`` then ranks rounding noise.

Where each estimate misleads (docs/estimates.md has the figures): all three rank only what the
linearisation and the chosen starts see, not the DP's grid. On the quadcopter every exact tree has
``err_lqr`` and ``err_cl`` zero, yet their DP policies' MuJoCo costs span 0.77-7.1 (the coarse grid,
not the decomposition, decides); on the manipulator no DP policy succeeds (the spec's rate box, which the
DP clips to), so the costs rank failures no estimate models.
Rows are written to ``--out/SYSTEM.json`` after every tree (atomically); a rerun with the same
``--out`` reuses what its rows hold for the same settings (and so do the files named by ``--reuse``),
so an interrupted run continues and runs of the DP and of the DDP made apart can be joined.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from decomp_gym.cli.filter import read_shortlist
from decomp_gym.closedloop import env_factory, rollout
from decomp_gym.estimate import Evaluator, closed_loop_estimates, ddp_estimates, draw_starts
from decomp_gym.fileformat import json_number, read_number
from decomp_gym.io import write_json_atomic
from decomp_gym.report.paper import PAPER_TREES
from decomp_gym.synthesis import InsufficientMemory, Settings, solve
from decomp_gym.systems import get_system
from decomp_gym.tree import parse_tree

ESTIMATES = ("err_lqr", "err_cl", "err_ddp")
#: The DDP estimator's version in a row's settings, so that rows of an older estimator are not reused: clamped
#: inputs keep a Newton gain, starts from which the joint DDP ends outside limits are dropped (:mod:`decomp_gym.estimate.ddp`).
DDP_RULE = "clamped-newton/joint-outside-limits-dropped"


def _value(text: str) -> object:
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def tree_list(system, labels, top_from: str | None, top: int) -> list[tuple[str, object]]:
    """``(label, tree)`` pairs: the paper's trees named in ``labels``, then the top of ``top_from``, no repeats."""
    out, seen = [], set()
    paper = PAPER_TREES.get(system.name, {})
    for label in labels if labels is not None else list(paper):
        tree = parse_tree(paper[label][0], system)
        if tree.key() not in seen:
            seen.add(tree.key())
            out.append((f"paper {label}", tree))
    if top_from:
        trees, _ = read_shortlist(system, top_from)
        for rank, tree in enumerate(trees[:top], start=1):
            if tree.key() in seen:
                i = [t.key() for _, t in out].index(tree.key())
                out[i] = (f"{out[i][0]} = top {rank}", tree)
                continue
            seen.add(tree.key())
            out.append((f"top {rank}", tree))
    return out


def mujoco_cost(system, policy, starts: np.ndarray, seconds: float) -> tuple[float, float]:
    """Mean discounted cost and success rate of ``policy`` rolled out in the system's MuJoCo env."""
    env = env_factory(system)()
    try:
        runs = [rollout(policy, env, x0, system, seconds=seconds) for x0 in starts]
    finally:
        env.close()
    return float(np.mean([r.cost for r in runs])), float(np.mean([r.success for r in runs]))


#: Estimates within this of 0 are numerical zeros (exact decompositions: ``err_lqr`` 1e-29, ``err_cl`` 1e-16 on
#: the quadcopter): ``rho_tied`` ranks them as ties.
ZERO = 1e-9


def spearman(rows: list[dict]) -> dict:
    """Spearman's rho (and p) of each estimate with the MuJoCo cost, over the rows that have one; ``rho_tied``
    with the estimates within :data:`ZERO` of 0 tied (``None`` when that leaves them all equal)."""
    from scipy.stats import spearmanr

    done = [r for r in rows if isinstance(r.get("dp_cost"), float)]
    out = {}
    for name in ESTIMATES:
        have = [r for r in done if name in r]
        if len(have) < 3:
            continue
        est = [read_number(name, r[name]) for r in have]
        cost = [r["dp_cost"] for r in have]
        res = spearmanr(est, cost)
        tied = [0.0 if abs(e) <= ZERO else e for e in est]
        res_tied = spearmanr(tied, cost) if len(set(tied)) > 1 else None
        out[name] = {
            "rho": float(res.statistic),
            "p": float(res.pvalue),
            "rho_tied": None if res_tied is None else float(res_tied.statistic),
            "p_tied": None if res_tied is None else float(res_tied.pvalue),
            "zeros": sum(e == 0.0 for e in tied),
            "trees": len(have),
        }
    return out


#: The row fields each part of the configuration decides.
PARTS = {
    "dp": ("dp_s", "dp_grids", "dp_converged", "dp_cost", "dp_success", "dp_reason"),
    "ddp": ("err_ddp", "ddp_success", "ddp_dropped", "ddp_status", "ddp_s"),
}


def reusable(result: dict, config: dict) -> dict[str, dict]:
    """Per tree, the fields of ``result``'s rows computed under the same settings as ``config``'s."""
    out = {}
    for row in result.get("rows", []):
        keep = {}
        for part, names in PARTS.items():
            if result.get("config", {}).get(part) == config[part]:
                keep.update({k: row[k] for k in names if k in row})
        out[row["tree"]] = keep
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--system", default="biped")
    parser.add_argument("--trees", nargs="*", default=None, help="the paper's tree labels to use (default: all)")
    parser.add_argument("--top-from", default=None, help="an exhaustive (or search/filter) result: its top list")
    parser.add_argument("--top", type=int, default=10)
    parser.add_argument("--starts", type=int, default=16, help="MuJoCo starts per DP policy")
    parser.add_argument("--seconds", type=float, default=4.0)
    parser.add_argument("--cl-starts", type=int, default=64)
    parser.add_argument("--ddp-starts", type=int, default=8)
    parser.add_argument("--ddp-seconds", type=float, default=4.0)
    parser.add_argument("--ddp-iter", type=int, default=50, help="iLQR iterations per node (ddp_estimates' max_iter)")
    parser.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="DP settings (Settings fields)")
    parser.add_argument("--no-dp", action="store_true", help="estimates only")
    parser.add_argument("--out", default="/tmp/decomp_gym_estimates")
    parser.add_argument(
        "--reuse",
        nargs="*",
        default=[],
        metavar="FILE",
        help="earlier outputs whose rows to reuse where settings match",
    )
    args = parser.parse_args(argv)

    system = get_system(args.system)
    changes = dict(item.split("=", 1) for item in args.set)
    settings = Settings.for_system(system, **{k: _value(v) for k, v in changes.items()})
    config = {
        "dp": {"starts": args.starts, "seconds": args.seconds, "settings": changes},
        "ddp": {"starts": args.ddp_starts, "seconds": args.ddp_seconds, "iter": args.ddp_iter, "rule": DDP_RULE},
    }
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{system.name}.json"
    cached: dict[str, dict] = {}
    for file in [path, *map(Path, args.reuse)]:
        if file.is_file():
            for notation, row in reusable(json.loads(file.read_text()), config).items():
                cached.setdefault(notation, {}).update(row)

    trees = tree_list(system, args.trees, args.top_from, args.top)
    evaluator = Evaluator(system)
    with threadpool_limits(1):
        t = time.perf_counter()
        cl = closed_loop_estimates(system, [tr for _, tr in trees], starts=args.cl_starts)
        print(f"{system.name}: {len(trees)} trees; err_cl in {time.perf_counter() - t:.1f} s", flush=True)
        starts = draw_starts(system, args.starts, 1)
        todo = [tr for _, tr in trees if "err_ddp" not in cached.get(tr.notation(system), {})]
        if args.ddp_starts and todo:  # one call: the joint DDP is solved once for all trees
            t = time.perf_counter()
            found = ddp_estimates(
                system, todo, starts=args.ddp_starts, seconds=args.ddp_seconds, max_iter=args.ddp_iter
            )
            took = (time.perf_counter() - t) / len(todo)
            print(f"  err_ddp of {len(todo)} trees in {took * len(todo):.1f} s", flush=True)
            for tree, d in zip(todo, found):
                cached.setdefault(tree.notation(system), {}).update(
                    err_ddp=json_number(d.err_ddp),
                    ddp_success=d.success_rate,
                    ddp_dropped=d.dropped_starts,
                    ddp_status=d.status,
                    ddp_s=took,
                )
        rows = []
        for (label, tree), est_cl in zip(trees, cl):
            notation = tree.notation(system)
            row = dict(cached.get(notation, {}))
            row.update(
                label=label,
                tree=notation,
                err_lqr=json_number(float(evaluator(tree).err_lqr)),
                err_cl=json_number(est_cl.err_cl),
                cl_success=est_cl.success_rate,
            )
            if not args.no_dp and "dp_cost" not in row:
                t = time.perf_counter()
                try:
                    policy = solve(system, tree, settings, seed=0)
                except InsufficientMemory as exc:
                    row.update(dp_cost=None, dp_reason=str(exc))
                else:
                    row["dp_s"] = time.perf_counter() - t
                    row["dp_grids"] = [n["grid_points"] for n in policy.summary()]
                    row["dp_converged"] = all(n["converged"] for n in policy.summary())
                    row["dp_cost"], row["dp_success"] = mujoco_cost(system, policy, starts, args.seconds)
            rows.append(row)
            print(
                f"  {label}: err_lqr {row['err_lqr']:.4g}, err_cl {row['err_cl']}, err_ddp {row.get('err_ddp')},"
                f" DP MuJoCo cost {row.get('dp_cost')} (success {row.get('dp_success')})",
                flush=True,
            )
            write_json_atomic(path, {"system": system.name, "config": config, "rows": rows})
        result = {"system": system.name, "config": config, "rows": rows, "spearman": spearman(rows)}
        write_json_atomic(path, result)
    for name, s in result["spearman"].items():
        tied = "all tied" if s["rho_tied"] is None else f"{s['rho_tied']:.2f} (p = {s['p_tied']:.2g})"
        print(
            f"  Spearman {name} vs DP MuJoCo cost: {s['rho']:.2f} (p = {s['p']:.2g}, {s['trees']} trees);"
            f" with the {s['zeros']} numerical zeros tied: {tied}"
        )
    print(f"rows in {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
