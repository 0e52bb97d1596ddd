"""The DP time models (``decomp_gym.synthesis.time_model``): the fit recovers known coefficients, the committed
coefficients are the fit of the committed measurements and project every measured solve within 1.5x, and the
projection follows the solver's settings (grid cap, threads, step cap, method)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from decomp_gym.synthesis import Settings
from decomp_gym.synthesis.time_model import (
    PAPER_SCHEME_MODEL,
    SEMI_LAGRANGIAN_MODEL,
    PaperSchemeModel,
    SemiLagrangianModel,
    fit_time_model,
    node_features,
    projected_dp_bytes,
    projected_dp_seconds,
)
from decomp_gym.systems import get_system
from decomp_gym.tree import InputTree, parse_tree

COMMITTED = Path(__file__).resolve().parents[1] / "benchmarks" / "dp_time_model.json"
PARETO = (
    "[pi_{F_psi}(psi, dpsi), pi_{T}(z, dz), pi_{F_phi}(z, dz, phi, dphi, dy, pi_{T}), "
    "pi_{F_theta}(z, dz, phi, dphi, dy, theta, dtheta, dx, pi_{F_phi})]"
)


def _synthetic_runs(sl: SemiLagrangianModel, paper: PaperSchemeModel) -> list[dict]:
    """Solves whose CPU seconds are exactly the models' projections (cart-pole trees on several grids)."""
    cart = get_system("cartpole")
    trees = ["joint", '[{"inputs":["F"],"states":["x","dx"]},{"inputs":["tau"],"states":["theta","dtheta"]}]']
    runs = []
    for text in trees:
        tree = InputTree.undecomposed(4, 2) if text == "joint" else parse_tree(text, cart)
        for points, iterations in ((5, 40), (9, 60), (13, 50)):
            for options in ({"num_points": points}, {"num_points": points, "method": "paper", "max_iter": iterations}):
                model = paper if "method" in options else sl
                cpu = projected_dp_seconds(cart, tree, Settings.for_system(cart, **options), model=model)
                runs.append({"system": "cartpole", "tree": text, "options": options, "cpu": cpu, "wall": 2 * cpu})
    return runs


def _one_thread(settings):
    """``settings`` on one thread (the paper scheme has no threads setting)."""
    return settings.replace(threads=1) if settings.method == "semi_lagrangian" else settings


def test_the_fit_recovers_known_coefficients():
    truth_sl = SemiLagrangianModel(c_solve=0.8, c_node=0.05, c_sweep=3e-8, c_search=2e-4)
    truth_paper = PaperSchemeModel(c_node=0.3, c_sweep=2e-5, c_evaluation=2e-9, c_improvement=9e-9)
    fitted = fit_time_model(_synthetic_runs(truth_sl, truth_paper))
    for got, truth in ((fitted["semi_lagrangian"], truth_sl), (fitted["paper"], truth_paper)):
        assert np.array(list(vars(got).values())) == pytest.approx(np.array(list(vars(truth).values())), rel=1e-5)
    with pytest.raises(ValueError, match="at least 4 solves"):
        fit_time_model(_synthetic_runs(truth_sl, truth_paper)[1:4:2])


def test_the_committed_models_are_the_fit_of_the_committed_solves_and_within_one_and_a_half_times():
    data = json.loads(COMMITTED.read_text())
    assert data["format"] == "decomp_gym.dp_time_model" and len(data["cases"]) >= 12
    fitted = fit_time_model(list(data["cases"].values()))
    for got, committed in ((fitted["semi_lagrangian"], SEMI_LAGRANGIAN_MODEL), (fitted["paper"], PAPER_SCHEME_MODEL)):
        for name, value in vars(committed).items():
            assert getattr(got, name) == pytest.approx(value, rel=0.01, abs=1e-6), name
    methods = set()
    for name, run in data["cases"].items():
        system = get_system(run["system"])
        settings = Settings.for_system(system, **run["options"])
        methods.add(settings.method)
        tree = InputTree.undecomposed(system.n, system.m) if run["tree"] == "joint" else parse_tree(run["tree"], system)
        ratio = projected_dp_seconds(system, tree, _one_thread(settings)) / run["cpu"]
        assert 1 / 1.5 <= ratio <= 1.5, (name, ratio)
    assert methods == {"semi_lagrangian", "paper"}


def test_node_features_follow_the_settings():
    quad = get_system("quadcopter")
    tree = parse_tree(PARETO, quad)
    big = max(tree.nodes, key=lambda v: len(v.subtree_states))
    G, C, E, k = node_features(quad, Settings.for_system(quad), big)
    assert (G, C, k) == (7**6 * 11**2, 9, 1)  # the 8-D node: simplex interpolation, d + 1 corners
    coarse = node_features(quad, Settings.for_system(quad, max_node_points=80_000), big)
    assert coarse[0] == np.prod(Settings.for_system(quad, max_node_points=80_000).node_points(big.subtree_states))
    # the discounted horizon lies between a step of dt and a step of h_max
    for h_max in (0.01, 0.05):
        E = node_features(quad, Settings.for_system(quad, h_max=h_max), big)[2]
        assert 1 / (1 - quad.gamma ** (h_max / quad.dt)) <= E <= 1 / (1 - quad.gamma)
    assert (
        node_features(quad, Settings.for_system(quad), big)[2]
        == node_features(quad, Settings.for_system(quad, h_max=0.05), big)[2]
    )


def test_threads_share_the_search_only():
    arm = get_system("manipulator")
    tree = parse_tree(
        "[pi_{tau_1, tau_2}(theta_1, theta_2, dtheta_1, dtheta_2), pi_{tau_3, tau_4}(theta_3, theta_4, dtheta_3, dtheta_4)]",
        arm,
    )
    one = projected_dp_seconds(arm, tree, threads=1)
    two = projected_dp_seconds(arm, tree, threads=2)
    m = SEMI_LAGRANGIAN_MODEL
    search = sum(node_features(arm, Settings.for_system(arm), v)[0] * m.c_search * 2**1.5 for v in tree.nodes)
    import os

    if (os.cpu_count() or 1) >= 2:
        assert one - two == pytest.approx(search / 2)
    assert projected_dp_bytes(arm, tree) > 48_841 * 16  # a 4-D node of 48,841 points, 16 corners each


def test_the_quadcopters_paper_grid_solve_is_projected_beyond_ten_minutes():
    quad = get_system("quadcopter")
    assert projected_dp_seconds(quad, parse_tree(PARETO, quad)) > 600
