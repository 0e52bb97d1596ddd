"""The semi-Lagrangian solver's lazy search: the nodes it searches, and that it changes the work, not the answer.

Truth here is the full search (every node, every improvement) and a brute-force neighbourhood on the grid."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from test_semi_lagrangian import lq_problem

from decomp_gym.synthesis import DecomposedPolicy, Settings, solve
from decomp_gym.synthesis.semi_lagrangian import SemiLagrangianRun
from decomp_gym.synthesis.sl_backup import BLOCK
from decomp_gym.systems import get_system
from decomp_gym.tree import InputTree, parse_tree


def _lq_run(points: int, **options) -> SemiLagrangianRun:
    system = lq_problem(points)
    settings = Settings.for_system(system, h_max=0.05, refinements=8, **options)
    node = InputTree.undecomposed(2, 1).solve_order[0]
    return SemiLagrangianRun(system, node, [], settings, np.random.default_rng(0))


def _run_to_the_end(run: SemiLagrangianRun) -> SemiLagrangianRun:
    while not run.iterate():
        pass
    return run


def test_a_lazy_solve_ends_only_on_a_full_improvement_that_moves_nothing():
    # the manipulator's first joint: a node where the lazy search does skip nodes (the LQ problem's do not)
    system = get_system("manipulator")
    node = parse_tree(
        "[pi_{tau_1}(theta_1, dtheta_1), pi_{tau_2}(theta_2, dtheta_2), pi_{tau_3}(theta_3, dtheta_3), pi_{tau_4}(theta_4, dtheta_4)]",
        system,
    ).solve_order[0]
    run = SemiLagrangianRun(system, node, [], Settings.for_system(system), np.random.default_rng(0))
    run = _run_to_the_end(run)
    assert run.searched < run.iteration * run.grid.size  # some improvement was a partial one
    assert run.stable == 1 and run.search_all is False
    policy = run.policy.copy()
    # an independent full improvement of the final policy moves no input by more than policy_tol
    change = max(run.improve(rows) for rows in run.chunks())
    assert change <= run.sl.policy_tol
    assert np.max(np.abs(run.policy - policy)) <= run.sl.policy_tol * run.span.max()


def test_the_searched_nodes_are_those_within_reach_of_a_change():
    run = _lq_run(41, courant=1.0)  # reach: ceil(courant) = 1 cell along each state
    run.moved[:] = False
    before = run.value.copy()
    shape = tuple(run.grid.shape)
    changed_value, moved_action = (5, 30), (40, 0)  # the second at the box's corner: its box is cut
    run.value[np.ravel_multi_index(changed_value, shape)] += 1.0
    run.moved[np.ravel_multi_index(moved_action, shape)] = True
    nodes = run._near_changes(before)
    expected = {
        (i, j)
        for i, j in itertools.product(range(shape[0]), range(shape[1]))
        for ci, cj in (changed_value, moved_action)
        if abs(i - ci) <= 1 and abs(j - cj) <= 1
    }
    assert {tuple(int(v) for v in np.unravel_index(k, shape)) for k in nodes} == expected
    assert list(nodes) == sorted(nodes)
    # a change below the improvement margin is not a change
    run.moved[:] = False
    run.value[:] = before + 0.5 * run.sl.value_tol * np.max(np.abs(before))
    assert len(run._near_changes(before)) == 0
    # near more than half the grid, every node is searched
    run.value[:] = before + 1.0
    assert run._near_changes(before) is None


def test_lazy_search_reaches_the_full_searchs_values_with_fewer_searches(tmp_path):
    tree = (
        "[pi_{F_r, F_l}(l_r, alpha_r, dx, dz), pi_{tau_r, tau_l}(l_r, alpha_r, dx, dz, theta, dtheta, pi_{F_r, F_l})]"
    )
    options = dict(num_points=[5, 5, 6, 7, 5, 5])
    lazy, full = solve("biped", tree, **options), solve("biped", tree, lazy_search=False, **options)
    for a, b in zip(lazy.solutions, full.solutions):
        assert a.converged and b.converged
        assert b.improvements == b.iterations and 0 < a.improvements <= a.iterations
        # both policies meet the same rule on a full improvement: their values agree to the tolerances' order
        assert np.max(np.abs(a.value - b.value)) < 1e-4 * np.max(np.abs(b.value))
    parent_lazy, parent_full = lazy.solutions[-1], full.solutions[-1]
    assert parent_lazy.improvements < parent_full.improvements, (parent_lazy, parent_full)
    loaded = DecomposedPolicy.load(lazy.save(tmp_path / "p.npz"))
    assert [s.improvements for s in loaded.solutions] == [s.improvements for s in lazy.solutions]


def test_lazy_search_setting_is_checked_and_old_files_read_as_the_full_search():
    biped = get_system("biped")
    assert Settings.for_system(biped).solver.lazy_search is True
    old = Settings.for_system(biped).to_dict()
    del old["solver"]["lazy_search"]
    assert Settings.from_dict(old).solver.lazy_search is False
    with pytest.raises(ValueError, match="lazy_search must be True or False, got 'yes'"):
        Settings.for_system(biped, lazy_search="yes")


def test_solve_takes_the_search_flags_and_refuses_a_bad_margin(tmp_path, capsys):
    from decomp_gym import cli

    out = tmp_path / "p.npz"
    argv = ["solve", "cartpole", "joint", "--num-points", "5", "--max-iter", "2", "--quiet", "--out", str(out)]
    assert (
        cli.main(argv + ["--search-margin", "1e-4", "--full-search", "--threads", "2", "--evaluation-blocks", "3"]) == 0
    )
    settings = DecomposedPolicy.read_header(out)["settings"]["solver"]
    assert settings["search_margin"] == 1e-4 and settings["lazy_search"] is False
    assert settings["threads"] == 2 and settings["evaluation_blocks"] == 3
    assert cli.main(argv) == 0
    settings = DecomposedPolicy.read_header(out)["settings"]["solver"]
    assert settings["search_margin"] == 1e-5 and settings["lazy_search"] is True
    assert settings["threads"] == 1 and settings["evaluation_blocks"] is None
    capsys.readouterr()
    assert cli.main(argv + ["--search-margin", "-1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "-1" in err[0]
    assert cli.main(argv + ["--evaluation-blocks", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "0" in err[0]


def test_threads_give_the_single_threads_policy_bit_for_bit():
    tree = (
        "[pi_{F_r, F_l}(l_r, alpha_r, dx, dz), pi_{tau_r, tau_l}(l_r, alpha_r, dx, dz, theta, dtheta, pi_{F_r, F_l})]"
    )
    # small chunks, so that the 6-D node's improvement has many chunks to share out
    options = dict(num_points=[5, 5, 5, 6, 5, 5], chunk_bytes=2**16, max_iter=4)
    # one evaluation block: the threads share only the improvement, whose chunks are independent
    one, two = solve("biped", tree, **options), solve("biped", tree, threads=2, evaluation_blocks=1, **options)
    for a, b in zip(one.solutions, two.solutions):
        assert np.array_equal(a.policy, b.policy) and np.array_equal(a.value, b.value)
        assert (a.iterations, a.sweeps, a.improvements) == (b.iterations, b.sweeps, b.improvements)
    with pytest.raises(ValueError, match="threads"):
        Settings.for_system(get_system("biped"), threads=0)


def test_threads_get_enough_chunks_to_stay_busy_and_the_chunks_cover_every_row_once():
    system = get_system("biped")
    node = parse_tree(  # its first node: 4 states on the system grid, 44,954 points
        "[pi_{F_r, F_l}(l_r, alpha_r, dx, dz), pi_{tau_r, tau_l}(l_r, alpha_r, dx, dz, theta, dtheta, pi_{F_r, F_l})]",
        system,
    ).solve_order[0]

    def run(threads: int) -> SemiLagrangianRun:
        settings = Settings.for_system(system, threads=threads)
        return SemiLagrangianRun(system, node, [], settings, np.random.default_rng(0))

    one, three = run(1), run(3)
    G = one.grid.size
    assert G >= 12 * BLOCK and one.rows_per_chunk >= G  # one chunk_bytes chunk would hold the whole grid
    assert one.chunks() == [slice(0, G)]
    slices = three.chunks()
    assert len(slices) == 12 and [(c.start, c.stop) for c in slices] == [
        (s, min(G, s + -(-G // 12))) for s in range(0, G, -(-G // 12))
    ]
    nodes = np.arange(0, G, 7)
    pieces = three.chunks(nodes)
    assert len(pieces) == 12 and np.array_equal(np.concatenate(pieces), nodes)
    few = nodes[:100]  # fewer than 12 blocks: chunks of one block each
    assert [len(c) for c in three.chunks(few)] == [BLOCK, 100 - BLOCK]


def test_progress_reports_each_iterations_change_and_searched_share():
    tree = "[pi_{tau_1}(theta_1, dtheta_1), pi_{tau_2}(theta_2, dtheta_2), pi_{tau_3}(theta_3, dtheta_3), pi_{tau_4}(theta_4, dtheta_4)]"
    seen: dict = {}
    policy = solve("manipulator", tree, progress=lambda p: seen.setdefault(p.index, []).append(p))
    lazy_nodes = 0
    for index, sol in enumerate(policy.solutions):
        steps = [p for p in seen[index] if not p.finished]
        assert [p.iteration for p in steps] == list(range(1, sol.iterations + 1))
        assert steps[0].searched == 1.0 and all(0 <= p.searched <= 1 for p in steps)
        # the shares add up to the node's searches in whole grids, and the last change is the node's
        assert sum(p.searched for p in steps) == pytest.approx(sol.improvements, rel=1e-12)
        assert steps[-1].policy_change == sol.policy_change
        lazy_nodes += any(p.searched < 1 for p in steps)
        done = seen[index][-1]
        assert done.finished and np.isnan(done.searched)
    assert lazy_nodes > 0
    paper = []
    solve("manipulator", tree, method="paper", max_iter=2, progress=paper.append)
    assert all(np.isnan(p.searched) for p in paper) and np.isfinite(paper[0].policy_change)
