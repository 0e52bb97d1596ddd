"""The candidates' table of ``design.json``: every stage's figures per candidate in one row, the chosen row, and the
rank correlation (Spearman) of each estimate with the cost measured in this run."""

from __future__ import annotations

import math

import numpy as np

from ..fileformat import read_number
from ..systems.problem import ControlProblem

__all__ = ["ESTIMATES", "rank_correlation", "summarise"]

#: The estimates correlated with the measured cost: the LQR value error, the closed-loop LQR estimate, the fitness.
ESTIMATES = ("err_lqr", "err_cl", "fitness")


def rank_correlation(estimate, measured) -> float | None:
    """Spearman's rank correlation of two sequences (ties share their mean rank); ``None`` with fewer than three
    pairs or when either is constant."""
    from scipy.stats import spearmanr

    x, y = np.asarray(estimate, dtype=float), np.asarray(measured, dtype=float)
    if len(x) < 3 or np.all(x == x[0]) or np.all(y == y[0]):
        return None
    rho = float(spearmanr(x, y).statistic)
    return rho if math.isfinite(rho) else None


def summarise(system: ControlProblem, stages: dict) -> dict:
    """``{"candidates": rows, "chosen": row or None, "rank_correlation": {...}}`` from the stages recorded so far
    (their JSON forms, so that a partial run summarises too)."""
    cands = (stages.get("candidates") or {}).get("candidates", [])
    fits = {f["index"]: f for f in (stages.get("budget") or {}).get("fits", [])}
    screened = {s["index"]: s for s in (stages.get("screen") or {}).get("screened", [])}
    solve = stages.get("solve") or {}
    jobs = {j["label"]: j for j in solve.get("jobs", [])}
    solved = {s["label"]: s for s in solve.get("solved", [])}
    flown = (stages.get("verify") or {}).get("flown", {})
    chosen_label = (stages.get("choose") or {}).get("label")
    rows = []
    for c in cands:
        label = f"candidate {c['index']}"
        fit, scr, job, done, loop = (
            fits.get(c["index"]),
            screened.get(c["index"]),
            jobs.get(label),
            solved.get(label),
            flown.get(label),
        )
        rows.append(
            {
                "index": c["index"],
                "tree": c["tree"],
                "tree_json": c["tree_json"],
                "sources": c["sources"],
                "pareto": c["pareto"],
                "params": c["params"],
                "err_lqr": c["err_lqr"],
                "f_comp": c["f_comp"],
                "fitness": c["fitness"],
                "err_cl": None if scr is None else scr["err_cl"],
                "screen_status": None if scr is None else scr["status"],
                "kept": None if fit is None else fit["kept"],
                "dropped_because": None if fit is None else fit["reason"],
                "projected_dp_seconds": None if fit is None else fit["projected_seconds"],
                "memory_bytes": None if fit is None else fit["memory_bytes"],
                "solved": done is not None,
                "measured_dp_seconds": None if done is None else done["seconds"],
                "policy": None if job is None else job["file"],
                "closed_loop": loop,
                "chosen": label == chosen_label,
            }
        )
    chosen = next((r for r in rows if r["chosen"]), None)
    measured = [r for r in rows if r["closed_loop"] is not None]
    correlation = {
        name: rank_correlation(
            [read_number(name, r[name]) for r in measured], [r["closed_loop"]["mean_cost"] for r in measured]
        )
        for name in ESTIMATES
    }
    timed = [r for r in measured if r["measured_dp_seconds"] is not None]
    correlation["projected_dp_seconds"] = rank_correlation(
        [r["projected_dp_seconds"] for r in timed], [r["measured_dp_seconds"] for r in timed]
    )
    return {
        "candidates": rows,
        "chosen": chosen,
        "rank_correlation": {"flown": len(measured), **correlation},
        "references": {k: v for k, v in flown.items() if not k.startswith("candidate ")},
    }
