"""Long work is gated (issue 17): the CLI refuses work projected beyond ``LONG_WORK_SECONDS`` unless given
``--yes``, and the API's ``exhaustive`` refuses more than ``max_trees`` trees unless told.

The gates are tested at their real thresholds where the refusal is cheap (the quadcopter's exhaustive
search, ``count 100000000 2``, the paper-grid quadcopter DP), and with the threshold lowered (monkeypatched)
to show that ``--yes`` runs the work and gives the right answer.
"""

from __future__ import annotations

import json
import math
import os
import signal
import sys
import time

import pytest

from decomp_gym import cli, combinatorics
from decomp_gym.cli import common
from decomp_gym.systems import get_system

CARTPOLE = get_system("cartpole")
PARETO = (
    "[pi_{T}(z, dz), pi_{F_phi}(z, phi, dy, dz, dphi, pi_{T}), "
    "pi_{F_theta}(z, phi, theta, dx, dy, dz, dphi, dtheta, pi_{F_phi}), pi_{F_psi}(psi, dpsi)]"
)


def _run(args, capsys) -> tuple[int, str, str]:
    code = cli.main(args)
    out, err = capsys.readouterr()
    return code, out, err


def _refused(code: int, err: str, *words: str) -> None:
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and lines[0].startswith("decomp-gym: error:"), err
    assert "projected" in lines[0] and "--yes" in lines[0], lines[0]
    for word in words:
        assert word in lines[0], lines[0]


@pytest.fixture
def low_threshold(monkeypatch):
    """Every projection is over the threshold: ``--yes`` is needed for anything."""
    monkeypatch.setattr(common, "LONG_WORK_SECONDS", 1e-9)


# ---- count ----------------------------------------------------------------------------------------


def paper_state_assignments(n: int, r: int, k: int) -> int:
    """The paper's sum over the states given to inner groups (appendix A), the formula the code used to have."""
    return sum(math.comb(n, i) * combinatorics.surjections(n - i, k) * (r - k) ** i for i in range(n - k + 1))


def test_state_assignments_equal_the_papers_sum():
    for n in range(1, 13):
        for r in range(2, 7):
            for k in range(1, r + 1):
                assert combinatorics.state_assignments(n, r, k) == paper_state_assignments(n, r, k), (n, r, k)


def test_count_of_two_inputs_is_three_times_two_to_the_n_minus_four():
    # N(n, 2): the chains u1 -> u2 and u2 -> u1 (2 (2^n - 1)) and the two leaves (2^n - 2).
    for n in (1, 2, 10, 257, 14_000):  # 14,000 states: minutes with the paper's sum, instant now
        assert combinatorics.count(n, 2) == 3 * 2**n - 4


def test_count_beyond_the_threshold_is_refused_without_yes(capsys):
    code, _, err = _run(["count", "100000000", "2"], capsys)
    _refused(code, err, "30,103,000 digits")
    code, out, _ = _run(["count", "14000", "2"], capsys)  # 4,215 digits, under a second
    assert code == 0 and int(out) == 3 * 2**14000 - 4


def test_count_with_yes_runs_and_prints_past_pythons_digit_limit(capsys, low_threshold):
    before = sys.get_int_max_str_digits()
    code, _, err = _run(["count", "10", "4"], capsys)
    _refused(code, err, "N(10, 4)")
    code, out, _ = _run(["count", "14500", "2", "--yes"], capsys)  # 4,366 digits: more than int_max_str_digits
    limit = sys.get_int_max_str_digits()
    sys.set_int_max_str_digits(0)
    try:
        assert code == 0 and int(out) == 3 * 2**14500 - 4
    finally:
        sys.set_int_max_str_digits(limit)
    assert limit == before  # the command left Python's limit as it was
    assert _run(["count", "10", "4", "--yes"], capsys)[1].strip() == "121645676"


# ---- exhaustive -------------------------------------------------------------------------------------


def test_quadcopter_exhaustive_needs_yes_on_few_cores(capsys, tmp_path):
    out = tmp_path / "quad.json"
    code, _, err = _run(["exhaustive", "quadcopter", "--workers", "2", "--out", str(out)], capsys)
    _refused(code, err, "121,645,676 trees", "--shard")
    assert not out.exists()  # refused before any work


def test_exhaustive_with_yes_runs(capsys, low_threshold):
    code, _, err = _run(["exhaustive", "cartpole", "--quiet", "--workers", "1"], capsys)
    _refused(code, err, "cartpole")
    code, out, _ = _run(["exhaustive", "cartpole", "--quiet", "--workers", "1", "--yes", "--json"], capsys)
    assert code == 0 and json.loads(out)["count"] == combinatorics.count(4, 2)


def test_api_exhaustive_refuses_beyond_max_trees(linear_problem):
    from decomp_gym.exhaustive_search import LARGE_SEARCH, exhaustive

    big = linear_problem(8, 6)  # N(8, 6) = 1.8e10 trees, 0.2 GB a worker: memory is not what stops it
    assert combinatorics.count(8, 6) > LARGE_SEARCH
    with pytest.raises(ValueError, match=r"1\.81e\+10 .*max_trees=1e\+10.*max_trees=None"):
        exhaustive(big, workers=1)
    with pytest.raises(ValueError, match="more than max_trees=10"):
        exhaustive(CARTPOLE, workers=1, max_trees=10)  # N(4, 2) = 44
    for bad in (0, -1, 2.5, True, "1e9"):
        with pytest.raises(ValueError, match="max_trees must be a positive integer or None"):
            exhaustive(CARTPOLE, workers=1, max_trees=bad)
    assert exhaustive(CARTPOLE, workers=1, max_trees=44).count == 44
    assert exhaustive(CARTPOLE, workers=1, max_trees=None).count == 44


# ---- solve, experiment, reproduce -------------------------------------------------------------------


def test_paper_grid_quadcopter_dp_needs_yes(capsys, tmp_path):
    code, _, err = _run(["solve", "quadcopter", PARETO, "--out", str(tmp_path / "p.npz"), "--quiet"], capsys)
    _refused(code, err, "quadcopter", "--num-points")


def test_dp_projection_uses_each_solvers_time_model():
    import numpy as np

    from decomp_gym.estimate import node_flops
    from decomp_gym.synthesis import Settings
    from decomp_gym.synthesis.time_model import (
        PAPER_SCHEME_MODEL,
        SEMI_LAGRANGIAN_MODEL,
        node_features,
        projected_dp_seconds,
    )
    from decomp_gym.tree import InputTree

    joint = InputTree.undecomposed(4, 2)
    m = SEMI_LAGRANGIAN_MODEL
    for options, points in (({"num_points": 9}, 9**4), ({"num_points": 9, "max_node_points": 5**4}, 5**4)):
        settings = Settings.for_system(CARTPOLE, **options)
        G, C, E, k = node_features(CARTPOLE, settings, joint.nodes[0])
        assert (G, C, k) == (points, 16, 2)  # the capped node is coarsened; 4-D: multilinear, 16 corners
        expected = m.c_solve + m.c_node + G * (m.c_sweep * C * E + m.c_search * k**1.5)
        assert projected_dp_seconds(CARTPOLE, joint, settings) == pytest.approx(expected)
        assert projected_dp_seconds(CARTPOLE, joint, **options) == pytest.approx(expected)
    # the spec's flop count of the joint 4-D node at the system's own grid, samples and limits, term by term
    p, c = PAPER_SCHEME_MODEL, CARTPOLE
    G, NA = float(np.prod(c.num_points)), float(np.prod(c.num_action_samples))
    evaluation = c.max_iter * G * (c.max_policy_iter * 2.0**4 + 16)
    improvement = c.max_iter * G * NA * (1 + 16 + 16 + 2)
    assert evaluation + improvement == pytest.approx(node_flops(c, (0, 1, 2, 3), (0, 1)))
    paper = p.c_node + p.c_sweep * c.max_iter * c.max_policy_iter + p.c_evaluation * evaluation
    paper += p.c_improvement * improvement
    assert projected_dp_seconds(CARTPOLE, joint, method="paper") == pytest.approx(paper)


def test_solve_with_yes_runs(capsys, low_threshold, tmp_path):
    args = ["solve", "cartpole", "joint", "--num-points", "5", "--max-iter", "2", "--quiet"]
    code, _, err = _run([*args, "--out", str(tmp_path / "a.npz")], capsys)
    _refused(code, err, "cartpole")
    assert _run([*args, "--out", str(tmp_path / "a.npz"), "--yes"], capsys)[0] == 0
    assert (tmp_path / "a.npz").is_file()


def test_experiment_and_reproduce_at_the_papers_budgets_need_yes(capsys, tmp_path):
    code, _, err = _run(["experiment", "--workers", "2", "--out", str(tmp_path / "e")], capsys)
    _refused(code, err, "60 runs", "--scale")
    code, _, err = _run(["reproduce", "--workers", "2", "--out", str(tmp_path / "r")], capsys)
    _refused(code, err, "reproduce", "--quick")
    assert not (tmp_path / "e").exists() and not (tmp_path / "r").exists()


def test_a_basin_of_a_hundred_million_starts_needs_yes(capsys, low_threshold):
    common.LONG_WORK_SECONDS = 600.0  # the real threshold for the refusal, then a low one for --yes
    code, _, err = _run(["basin", "cartpole", "--policy", "lqr", "--samples", "100000000"], capsys)
    _refused(code, err, "100,000,000 closed-loop runs", "--samples")
    common.LONG_WORK_SECONDS = 1e-9
    args = ["basin", "cartpole", "--policy", "lqr", "--samples", "4", "--seconds", "0.1", "--json"]
    code, _, err = _run(args, capsys)
    _refused(code, err, "4 closed-loop runs")
    code, out, _ = _run([*args, "--yes"], capsys)
    assert code == 0 and json.loads(out)["samples"] == 4


def test_a_long_search_or_rollout_needs_yes(capsys, low_threshold):
    # issue 25, item 7: a search's time budget and a rollout's horizon are its projection
    common.LONG_WORK_SECONDS = 600.0
    code, _, err = _run(["search", "cartpole", "--method", "random", "--seconds", "3600"], capsys)
    _refused(code, err, "random search of cartpole for 3600 s", "60 min")
    code, _, err = _run(["rollout", "cartpole", "--policy", "lqr", "--analytic", "--seconds", "100000"], capsys)
    _refused(code, err, "rollout of 100000 s (100,000,000 steps)", "--seconds")
    common.LONG_WORK_SECONDS = 1e-9
    args = ["search", "cartpole", "--method", "random", "--seconds", "0.5", "--evals", "3", "--no-progress", "--json"]
    code, _, err = _run(args, capsys)
    _refused(code, err, "for 0.5 s")
    code, out, _ = _run([*args, "--yes"], capsys)
    assert code == 0 and json.loads(out)["unique"] == 3
    args = ["rollout", "cartpole", "--policy", "lqr", "--analytic", "--seconds", "0.05", "--json"]
    _refused(*_run(args, capsys)[::2], "rollout of 0.05 s")
    code, out, _ = _run([*args, "--yes"], capsys)
    assert code == 0 and json.loads(out)["seconds_simulated"] == pytest.approx(0.05)


def test_progress_goes_to_a_log_as_steady_lines(monkeypatch):
    """On a stderr that is not a terminal a shown bar prints a whole line every LINE_SECONDS, advancing or not,
    and a last one when it closes (issue 25: 24 minutes of DDP left no trace in a log)."""
    import io

    from decomp_gym import progress

    log = io.StringIO()
    monkeypatch.setattr(sys, "stderr", log)
    monkeypatch.setattr(progress, "LINE_SECONDS", 0.05)
    bar = progress.new_bar(4, "work", "step", enabled=True, unit_scale=False)
    assert isinstance(bar, progress.LineBar)
    bar.update(1)
    time.sleep(0.5)  # a long step with no update: the lines keep coming
    bar.write("a node finished")
    bar.update_to(4)
    bar.close()
    lines = log.getvalue().splitlines()
    assert "a node finished" in lines and "\r" not in log.getvalue()
    meters = [line for line in lines if line.startswith("work:")]
    assert sum(" 1/4 " in line for line in meters) >= 3 and " 4/4 " in meters[-1]
    assert progress.new_bar(4, "work", enabled=None).disable  # None still hides it off a terminal


def test_an_evaluation_budget_is_not_gated(capsys, low_threshold, tmp_path):
    args = "experiment --systems cartpole --methods random --runs 1 --evals 3 --workers 1 --no-progress --out"
    assert _run([*args.split(), str(tmp_path / "e")], capsys)[0] == 0


# ---- signals inside numba's own Python code ----------------------------------------------------------


def test_a_signal_inside_numba_code_is_delivered_again_outside_it():
    """A KeyboardInterrupt raised inside numba's callbacks comes out of a compiled call as SystemError;
    the CLI's handler delivers such a signal again once the process is back in its own code."""
    inside = compile(
        "import os, signal, time\n"
        "os.kill(os.getpid(), signal.SIGTERM)\n"
        "start = time.monotonic()\n"
        "while time.monotonic() - start < 0.3:\n"
        "    pass\n"
        "finished = True\n",
        os.path.join(os.sep, "site-packages", "numba", "core", "serialize.py"),
        "exec",
    )
    scope = {"finished": False}
    with common.sigterm_as_interrupt() as seen:
        # One block: the signal delivered again may land at any line after the "numba" code returns.
        with pytest.raises(KeyboardInterrupt):
            exec(inside, scope)
            time.sleep(5)
    assert scope["finished"], "the KeyboardInterrupt was raised inside the numba-named code"
    assert seen.signum == signal.SIGTERM
