"""Tests of closed-loop evaluation: rollouts (analytic and MuJoCo), LQR, basins, costs, plots and the CLI."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest
from conftest import check_drawn_png

from decomp_gym.closedloop import (
    LinearPolicy,
    basin,
    basin_slice,
    compare_values,
    env_factory,
    goal_tolerance,
    lqr_policy,
    plot_basin,
    plot_trajectories,
    rollout,
    sample_states,
    simulate,
    simulate_one,
)
from decomp_gym.synthesis import solve
from decomp_gym.systems import get_system
from decomp_gym.tree import InputTree

#: A coarse joint DP of the cart-pole that still swings up: 13^4 grid, 4x4 samples, 40 iterations.
CARTPOLE_DP = {"num_points": 13, "num_action_samples": 4, "max_iter": 40}

SWING_UP = np.array([[0.0, 0.0, 0.3, 0.0], [0.0, 0.0, 1.0, 0.0], [-0.5, 0.0, 2.0, 1.0]])
STABILISE = np.array([[0.0, 0.0, np.pi - 0.3, 0.0], [0.3, 0.0, np.pi + 0.3, 0.0], [0.5, 0.5, np.pi + 0.5, -0.5]])


@pytest.fixture(scope="module")
def cartpole():
    return get_system("cartpole")


@pytest.fixture(scope="module")
def cartpole_dp(cartpole):
    return solve(cartpole, InputTree.undecomposed(cartpole.n, cartpole.m), seed=0, **CARTPOLE_DP)


def _gym_factory(name: str, **kwargs):
    gym = pytest.importorskip("gymnasium")
    pytest.importorskip("mujoco")
    try:
        import decomp_gym.envs as envs
    except ImportError:
        pytest.skip("the MuJoCo envs are not installed")
    envs.register_envs()
    if name not in gym.registry:
        pytest.skip(f"{name} is not registered")
    return lambda: gym.make(name, **kwargs)


# ---- the joint DP of the cart-pole -----------------------------------------------------------------


@pytest.mark.slow
def test_cartpole_joint_dp_swings_up_and_stabilises_in_the_model(cartpole, cartpole_dp):
    runs = simulate(cartpole_dp, np.vstack([SWING_UP, STABILISE]), cartpole)
    assert runs.success.all(), runs.final_states
    assert not runs.terminated.any()
    assert np.all(np.abs(runs.final_states[:, 2] - np.pi) < 0.1)
    # swinging up costs more than stabilising
    assert runs.costs[: len(SWING_UP)].min() > runs.costs[len(SWING_UP) :].max()


@pytest.mark.slow
def test_cartpole_joint_dp_swings_up_in_mujoco(cartpole, cartpole_dp):
    factory = env_factory(cartpole)  # the closed loop's env, at its period of 5 ms
    for x0 in (SWING_UP[0], STABILISE[0]):
        traj = rollout(cartpole_dp, factory, x0, cartpole)
        assert traj.success and not traj.terminated
        assert traj.seconds_simulated == pytest.approx(4.0)
        model = simulate_one(cartpole_dp, x0, cartpole)
        # the env holds each input for 5 ms rather than 1 ms; the costs agree to a few percent
        assert traj.cost == pytest.approx(model.cost, rel=0.05)


@pytest.mark.slow
def test_lqr_fails_where_the_dp_swings_up(cartpole, cartpole_dp):
    lqr = lqr_policy(cartpole)
    assert not simulate(lqr, SWING_UP[:1], cartpole).success[0]
    assert simulate(cartpole_dp, SWING_UP[:1], cartpole).success[0]


# ---- LQR and the rollout machinery -----------------------------------------------------------------


def test_lqr_policy_is_the_discounted_care_gain_and_clips(cartpole):
    from scipy.linalg import solve_continuous_are

    lqr = lqr_policy(cartpole)
    A, B = cartpole.jacobians()
    P = solve_continuous_are(A - 0.5 * cartpole.lam * np.eye(4), B, cartpole.Q, cartpole.R)
    assert np.allclose(lqr.K, np.linalg.solve(cartpole.R, B.T @ P))
    x = cartpole.goal + np.array([0.01, 0, 0.02, 0])
    assert np.allclose(lqr(x), -lqr.K @ (x - cartpole.goal))
    far = lqr(cartpole.goal + np.array([1.0, 2.0, 1.0, 2.0]))
    assert np.all(np.abs(far) <= 9)


def test_simulate_matches_mujoco_for_lqr(cartpole):
    factory = _gym_factory("PolicyDecomp-Cartpole-v0", timestep=1e-3, frame_skip=1, max_episode_steps=1000)
    x0 = np.array([0.2, 0.0, np.pi + 0.2, 0.0])
    lqr = lqr_policy(cartpole)
    env_run = rollout(lqr, factory, x0, cartpole, seconds=1.0)
    model_run = simulate_one(lqr, x0, cartpole, seconds=1.0)
    assert env_run.states.shape == model_run.states.shape == (1001, 4)
    assert np.allclose(env_run.states, model_run.states, atol=1e-6)
    assert env_run.cost == pytest.approx(model_run.cost, rel=1e-6)


def test_cost_is_discounted_sum_of_stage_costs(cartpole):
    policy = LinearPolicy(np.zeros((2, 4)), cartpole.goal, cartpole.u0, cartpole.lims)
    x0 = cartpole.goal + np.array([0.1, 0.0, 0.0, 0.0])
    run = simulate_one(policy, x0, cartpole, seconds=0.5)
    t = run.times[:-1]
    expected = (
        np.sum(cartpole.gamma ** (t / cartpole.dt) * cartpole.stage_cost(run.states[:-1], run.actions)) * cartpole.dt
    )
    assert run.cost == pytest.approx(expected)
    assert run.cost == pytest.approx(
        25 * 0.01 * (1 - cartpole.gamma**500) / (1 - cartpole.gamma) * cartpole.dt, rel=1e-9
    )


def test_leaving_the_limits_terminates_and_fails(cartpole):
    push = LinearPolicy(np.zeros((2, 4)), cartpole.goal, np.array([9.0, 0.0]), cartpole.lims)
    run = simulate(push, cartpole.goal[None], cartpole, seconds=4.0)
    assert run.terminated[0] and not run.success[0]
    free = simulate(push, cartpole.goal[None], cartpole, seconds=2.0, stop_outside_limits=False)
    assert not free.terminated[0] and free.final_states[0, 0] > 1.5


def test_goal_tolerances_by_robot_and_overrides(cartpole):
    tol = goal_tolerance(cartpole)
    assert tol.tolist() == [0.15, 0.3, 0.1, 0.3]
    assert goal_tolerance(cartpole, {"theta": 0.5})[2] == 0.5
    assert np.all(goal_tolerance(cartpole, 0.2) == 0.2)
    for name in ("biped", "manipulator", "manipulator2", "manipulator3", "quadcopter"):
        system = get_system(name)
        assert set(system.goal_tolerances) == set(system.state_names)
    with pytest.raises(ValueError, match="unknown state"):
        goal_tolerance(cartpole, {"phi": 0.1})
    with pytest.raises(ValueError, match="positive"):
        goal_tolerance(cartpole, {"x": -1})


# ---- basins, costs, plots --------------------------------------------------------------------------


@pytest.mark.slow
def test_basin_of_lqr_and_dp(cartpole, cartpole_dp):
    near = basin(lqr_policy(cartpole), cartpole, samples=40, seed=1, bounds="state_bounds", seconds=3.0)
    assert near.success.shape == (40,) and 0.0 <= near.success_rate <= 1.0
    assert near.to_dict()["samples"] == 40
    wide = basin(cartpole_dp, samples=40, seed=1, seconds=3.0)
    assert wide.success_rate > 0.3
    assert basin(cartpole_dp, samples=40, seed=1, seconds=3.0).success.tolist() == wide.success.tolist()


@pytest.mark.slow
def test_basin_slice_and_plots(cartpole, cartpole_dp, tmp_path):
    sl = basin_slice(cartpole_dp, states=("theta", "dtheta"), points=(5, 4), seconds=2.0)
    i, j, vi, vj = sl.axes
    assert (i, j) == (2, 3) and len(vi) == 5 and len(vj) == 4 and sl.success.shape == (20,)
    assert np.all(sl.states[:, [0, 1]] == 0)
    plot_basin({"joint": sl}, cartpole, tmp_path / "basin.png")
    runs = {
        "dp": simulate_one(cartpole_dp, SWING_UP[0], seconds=2.0),
        "lqr": simulate_one(lqr_policy(cartpole), STABILISE[0], cartpole, seconds=2.0),
    }
    plot_trajectories(runs, cartpole, tmp_path / "traj.png")
    check_drawn_png(tmp_path / "basin.png")
    check_drawn_png(tmp_path / "traj.png")


@pytest.mark.slow
def test_compare_values_against_the_joint_policy(cartpole, cartpole_dp):
    result = compare_values(
        {"joint": cartpole_dp, "lqr": lqr_policy(cartpole)},
        cartpole,
        reference="joint",
        samples=16,
        seed=0,
        seconds=2.0,
    )
    assert result.reference == "joint" and result.value_error["joint"] == 0
    assert set(result.mean_cost) == {"joint", "lqr"}
    auto = compare_values(
        {"joint": cartpole_dp, "lqr": lqr_policy(cartpole)}, cartpole, samples=16, seed=0, seconds=2.0
    )
    assert auto.value_error[auto.reference] == 0 and min(auto.value_error.values()) == 0
    with pytest.raises(ValueError, match="reference"):
        compare_values({"a": cartpole_dp}, cartpole, reference="b")


# ---- the CLI ---------------------------------------------------------------------------------------


def _cli(argv: list[str]) -> int:
    """Run the sub-commands through the main CLI's parser and error handling."""
    from decomp_gym import cli
    from decomp_gym.cli.synthesis import add_basin_parser, add_rollout_parser, add_solve_parser

    parser = cli.build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    if "solve" not in sub.choices:
        for add in (add_solve_parser, add_rollout_parser, add_basin_parser):
            add(sub)
    original = cli.build_parser
    cli.build_parser = lambda: parser
    try:
        return cli.main(argv)
    finally:
        cli.build_parser = original


@pytest.mark.slow
def test_cli_solve_rollout_basin(tmp_path, capsys):
    out = tmp_path / "cp.npz"
    tree = "[pi_{F}(x, dx), pi_{tau}(theta, dtheta)]"
    assert (
        _cli(
            [
                "solve",
                "cartpole",
                tree,
                "--out",
                str(out),
                "--num-points",
                "7",
                "--max-iter",
                "3",
                "--samples",
                "2",
                "--quiet",
                "--json",
            ]
        )
        == 0
    )
    summary = json.loads(capsys.readouterr().out)
    assert summary["policy"] == str(out) and len(summary["nodes"]) == 2
    assert (
        _cli(
            [
                "rollout",
                "cartpole",
                "--policy",
                str(out),
                "--state",
                "0",
                "0",
                "3.0",
                "0",
                "--seconds",
                "0.5",
                "--analytic",
                "--json",
            ]
        )
        == 0
    )
    run = json.loads(capsys.readouterr().out)
    assert set(run) >= {"success", "cost", "final_state", "seconds_simulated"} and run[
        "seconds_simulated"
    ] == pytest.approx(0.5)
    assert _cli(["basin", "cartpole", "--policy", "lqr", "--samples", "16", "--seconds", "4", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    # Recompute: the same 16 states (seed 0, drawn from limits), each run alone, success judged here from
    # the final state and the goal tolerance. Two of them reach the goal, so a rate of 0 or 1 would fail.
    system = get_system("cartpole")
    tol = goal_tolerance(system)
    runs = [simulate_one(lqr_policy(system), x, system, seconds=4.0) for x in sample_states(system, 16, 0, "limits")]
    expected = [not r.terminated and bool(np.all(np.abs(r.final_state - system.goal) <= tol)) for r in runs]
    assert res["samples"] == 16 and res["seconds"] >= 0
    assert res["success_rate"] == pytest.approx(np.mean(expected)) and 0 < np.mean(expected) < 1
    plot = tmp_path / "b.png"
    assert (
        _cli(
            [
                "basin",
                "cartpole",
                "--policy",
                "lqr",
                "--slice",
                "theta",
                "dtheta",
                "--points",
                "3",
                "--seconds",
                "0.2",
                "--plot",
                str(plot),
            ]
        )
        == 0
    )
    check_drawn_png(plot)


def test_cli_rollout_in_mujoco_with_a_plot(tmp_path, capsys):
    _gym_factory("PolicyDecomp-Cartpole-v0")
    plot = tmp_path / "run.png"
    assert (
        _cli(
            [
                "rollout",
                "cartpole",
                "--policy",
                "lqr",
                "--state",
                "0",
                "0",
                "3.0",
                "0",
                "--seconds",
                "1",
                "--plot",
                str(plot),
                "--json",
            ]
        )
        == 0
    )
    run = json.loads(capsys.readouterr().out)
    assert run["simulator"] == "mujoco" and run["seconds_simulated"] == pytest.approx(1.0)
    check_drawn_png(plot)


def test_cli_errors_are_one_line(tmp_path, capsys):
    assert _cli(["solve", "cartpole", "[pi_{F}(x)]", "--out", str(tmp_path / "x.npz"), "--quiet"]) == 2
    assert _cli(["rollout", "cartpole", "--policy", "lqr", "--state", "0", "0"]) == 2
    assert _cli(["rollout", "cartpole", "--policy", str(tmp_path / "missing.npz")]) == 2
    assert _cli(["solve", "cartpole", "joint", "--num-points", "1", "2", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 4 and all(line.startswith("decomp-gym: error:") for line in err)


def test_cli_interrupt_saves_finished_nodes(tmp_path, capsys, monkeypatch):
    import decomp_gym.synthesis as synthesis

    real = synthesis.solve

    def interrupted(*args, progress=None, **kwargs):
        def stop(event):
            progress(event)
            if event.finished:
                raise KeyboardInterrupt

        return real(*args, progress=stop, **kwargs)

    monkeypatch.setattr(synthesis, "solve", interrupted)
    out = tmp_path / "partial.npz"
    tree = "[pi_{F}(x, dx), pi_{tau}(theta, dtheta)]"
    assert (
        _cli(["solve", "cartpole", tree, "--out", str(out), "--num-points", "5", "--max-iter", "2", "--samples", "2"])
        == 130
    )
    assert "incomplete" in capsys.readouterr().err
    from decomp_gym.synthesis import DecomposedPolicy

    header = DecomposedPolicy.read_header(out)
    assert header["complete"] is False and len(header["finished_nodes"]) == 1
    assert _cli(["rollout", "cartpole", "--policy", str(out), "--analytic"]) == 2


# ---- starts: one rule, uniform in the box where state_bounds and limits overlap -------------------------


@pytest.mark.parametrize("name", ["quadcopter", "biped", "manipulator", "cartpole"])
def test_starts_are_uniform_in_state_bounds_clipped_to_limits(name):
    """Kolmogorov-Smirnov and chi-square per state against the uniform law on the intersection box. The
    quadcopter's state_bounds exceed its limits on phi and theta: clipping uniform samples instead would
    put about 11 % of them exactly on +-0.7, which both tests reject."""
    import scipy.stats

    from decomp_gym.estimate import draw_starts

    system = get_system(name)
    lo = np.maximum(system.state_bounds[:, 0], system.limits[:, 0])  # the box, from the spec's two boxes directly
    hi = np.minimum(system.state_bounds[:, 1], system.limits[:, 1])
    X = sample_states(system, 4000, np.random.default_rng(7), "state_bounds")
    assert np.array_equal(draw_starts(system, 4000, np.random.default_rng(7)), X)  # draw_starts is this rule
    assert np.all((X >= lo) & (X <= hi))
    U = (X - lo) / (hi - lo)
    for i in range(system.n):
        assert scipy.stats.kstest(U[:, i], "uniform").pvalue > 1e-4, system.state_names[i]
        counts = np.histogram(U[:, i], bins=20, range=(0, 1))[0]
        assert scipy.stats.chisquare(counts).pvalue > 1e-4, system.state_names[i]
        assert not np.any((X[:, i] == lo[i]) | (X[:, i] == hi[i]))  # no mass on the edges


def test_start_box_refuses_boxes_that_do_not_overlap():
    import dataclasses

    from decomp_gym.costs import start_box

    system = get_system("cartpole")
    bounds = system.state_bounds.copy()  # moved off limits (the goal must stay inside limits)
    bounds[2] = [system.limits[2, 1] + 1.0, system.limits[2, 1] + 2.0]
    with pytest.raises(ValueError, match=r"do not overlap in states \[2\]"):
        start_box(dataclasses.replace(system, state_bounds=bounds))


# ---- an interrupted basin keeps its runs (issue 25) --------------------------------------------------


class _StopAfter:
    """A policy (the joint LQR) that interrupts the run once it has been called ``calls`` times."""

    def __init__(self, system, calls: int, signal_number: int | None = None) -> None:
        self.policy, self.system, self.left, self.signal_number = lqr_policy(system), system, calls, signal_number

    def __call__(self, x):
        self.left -= 1
        if self.left == 0:
            if self.signal_number is None:
                raise KeyboardInterrupt
            import os

            os.kill(os.getpid(), self.signal_number)  # a real signal: the CLI's handler turns it into the interrupt
        return self.policy(x)


def test_an_interrupted_basin_keeps_the_runs_it_finished(cartpole):
    from decomp_gym.closedloop import BasinInterrupted

    states = sample_states(cartpole, 6, 3, "state_bounds")
    whole = basin(lqr_policy(cartpole), cartpole, states=states, seconds=0.5, batch=2)
    assert whole.complete and whole.planned == 6 and whole.to_dict()["complete"] is True
    stopper = _StopAfter(cartpole, calls=2 * 500 + 10)  # two batches of 500 steps, then 10 steps into the third
    with pytest.raises(BasinInterrupted) as caught:
        basin(stopper, cartpole, states=states, seconds=0.5, batch=2)
    kept = caught.value.basin
    assert kept.planned == 6 and kept.success.size == 4 and not kept.complete
    assert np.array_equal(kept.states, states[:4]) and np.array_equal(kept.success, whole.success[:4])
    assert kept.to_dict() == {**kept.to_dict(), "samples": 4, "planned": 6, "complete": False}


@pytest.mark.parametrize("signal_name, code", [("SIGINT", 130), ("SIGTERM", 143)])
def test_basin_env_stopped_by_a_signal_writes_the_runs_done_and_exits_130_or_143(
    cartpole, tmp_path, capsys, monkeypatch, signal_name, code
):
    import signal

    from decomp_gym.cli import synthesis

    factory = env_factory(cartpole)
    runs_before_signal = 3
    probe = factory()
    steps = int(round(0.2 / probe.unwrapped.dt))
    probe.close()
    stopper = _StopAfter(cartpole, calls=runs_before_signal * steps + 5, signal_number=getattr(signal, signal_name))
    monkeypatch.setattr(synthesis, "_policy", lambda system, text: stopper)
    out = tmp_path / "basin.json"
    argv = ["basin", "cartpole", "--policy", "lqr", "--env", "--samples", "8", "--seconds", "0.2", "--seed", "4"]
    assert _cli([*argv, "--out", str(out), "--no-progress"]) == code
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err and "interrupted after 3 of 8 runs" in captured.err
    saved = json.loads(out.read_text())
    assert saved["complete"] is False and saved["samples"] == 3 and saved["planned"] == 8
    assert len(saved["states"]) == len(saved["success"]) == 3
    expected = sample_states(cartpole, 8, 4, "limits")[:3]
    assert np.allclose(saved["states"], expected)
    # the runs kept are the ones a whole run makes from the same starts
    whole = basin(lqr_policy(cartpole), cartpole, states=expected, env=factory, seconds=0.2)
    assert saved["success"] == whole.success.tolist()
