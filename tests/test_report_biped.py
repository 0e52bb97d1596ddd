"""The report's Fig. 3: the biped's optimal policy beside the paper's trees, with their true value errors."""

from __future__ import annotations

import re

import numpy as np
import pytest
from conftest import check_drawn_png

from decomp_gym import report as rep
from decomp_gym.report import biped
from decomp_gym.synthesis import solve
from decomp_gym.systems import get_system
from decomp_gym.tree import InputTree


@pytest.mark.slow
def test_fig3_draws_every_policy_and_scores_the_trees_against_a_given_optimal_policy(tmp_path, monkeypatch):
    monkeypatch.setitem(biped.BIPED_RUNS, "quick", {"starts": 4, "basin_points": 3, "seconds": 0.3})
    monkeypatch.setattr(biped, "BIPED_STARTS", biped.BIPED_STARTS[:1])
    system = get_system("biped")
    joint = tmp_path / "joint.npz"
    solve(system, InputTree.undecomposed(6, 4), seed=0, num_points=4).save(joint)  # a tiny joint grid
    config = rep.Config.make(tmp_path / "out", quick=True, systems=["biped"], progress=False, biped_optimal=joint)
    config.out.mkdir(parents=True)
    body = biped.section_biped_loop(rep.Context(config, lambda message: None))
    assert "**coarse** joint grid (4 x 4 x 4 x 4 x 4 x 4 = 4,096 points" in body
    rows = [line.split(" | ") for line in body.splitlines() if line.startswith("| ") and "---" not in line][1:]
    assert [r[0].strip("| ") for r in rows] == ["optimal", "Heuristic", "GA", "MCTS", "Random"]
    assert "from 4 seeded starts" in body and "3x3 grid" in body
    # evaluated on the optimal policy's grid, no tree's policy is better than it
    assert all(float(r[3]) >= 0 and float(r[4]) >= 0 for r in rows[1:])
    for name in re.findall(r"!\[[^\]]*\]\(([^)]+)\)", body):
        check_drawn_png(config.out / name)
    with pytest.raises(ValueError, match="not a complete joint biped policy"):
        tree = solve(system, rep.PAPER_TREES["biped"]["GA"][0], num_points=4)
        tree.save(tmp_path / "tree.npz")
        bad = rep.Config.make(tmp_path / "bad", quick=True, systems=["biped"], biped_optimal=tmp_path / "tree.npz")
        biped.biped_policies(rep.Context(bad, lambda message: None))
    assert np.isfinite(float(rows[1][5].rstrip("%")))
