"""SB3 PPO and SAC on the control envs from the default starts, against zero input, random, the LQR and the DP.

Usage::

    python benchmarks/rl_control.py --smallest                          # every row in seconds (a smoke test)
    nice -n 10 python benchmarks/rl_control.py --robots cartpole quadcopter --algos ppo --yes
    nice -n 10 python benchmarks/rl_control.py --robots cartpole --algos ppo --leaving-charge discounted --yes
    nice -n 19 python benchmarks/rl_control.py --robots quadcopter --algos ppo --no-dp --yes  # ROBOT_CONFIG's
    nice -n 19 python benchmarks/rl_control.py --robots quadcopter --algos ppo --tolerance-bonus 0 --yes  # unshaped

Every learner trains on ``gym.make(id, normalize_actions=True, dtype="float32", leaving_charge=...)`` at the
env's default control period (20 ms cart-pole and quadcopter, 10 ms biped and manipulator), from the default
starts (uniform in ``state_bounds`` clipped to ``limits``), with SB3 on the CPU and torch on one thread:

- PPO (:data:`PPO_SETTINGS`): 8 envs in one process (``DummyVecEnv``), ``VecNormalize`` of observations and
  rewards, the RL-Zoo settings of its MuJoCo envs (2048 steps a rollout, minibatches of 64, 10 epochs,
  ``gamma = 0.99``, ``gae_lambda = 0.95``), a 64-64 tanh MLP.
- SAC (:data:`SAC_SETTINGS`): one env, ``VecNormalize`` likewise, RL-Zoo's MuJoCo settings (a 256-256 MLP,
  batches of 256, ``learning_starts = 10,000``, one gradient step per env step).
- Per robot, :data:`ROBOT_CONFIG` changes these. The quadcopter's PPO trains with ``gamma = 0.995`` and
  ``gae_lambda = 0.98`` (its slowest loop, the horizontal velocity through the tilt, takes seconds), an initial
  action std of 0.14 (``log_std_init = -2``), a 128-128 MLP, 4,096 steps a rollout (``n_steps = 512`` on each
  of the 8 envs), a learning rate decaying linearly from 3e-4 to 0 (RL Zoo's ``"lin_3e-4"``, so the late policy
  settles instead of wandering off the tolerance) and the reward shaped by :class:`decomp_gym.envs.ToleranceBonus`
  (0.5 per physics step with every state in its goal tolerance, a tenth for each). The env's
  ``discount`` is always the learner's ``gamma``, so its discounted leaving charge keeps staying above leaving.

Every ``--timesteps / --evals`` steps the deterministic policy is evaluated on ``--curve-episodes`` seeded starts;
the final table evaluates every row on the same ``--episodes`` starts (seeds ``10000 + k``): mean return (the
env's own reward with the ``"remaining"`` leaving charge, which counts physics steps and so compares across
periods, whatever charge or shaping the learner trained with), success (docs/spec.md section 6: not left the allowed region, final state within the
goal tolerance) and mean episode length. The rows:

- zero input (``u = 0``) and uniform random actions;
- the joint LQR, the spec's continuous-time gain, at the closed-loop period (``system.env_kwargs``, 1 ms, cart-pole
  5 ms: the period it is designed for) and at the env's default period; and the sampled-data LQR designed for
  the default period (:func:`decomp_gym.policies.lqr` with ``control_period``);
- the decomposed DP policy of :data:`DP_CASES` (coarse solves, seconds each; the quadcopter's Pareto tree on the
  ``reproduce --quick`` grid), at the closed-loop and the default period;
- PPO and SAC after training.

It writes ``OUT/rl_control.json`` (the rows, the curves, wall time and steps/s of each training),
``OUT/learning_<robot>.png``, and each trained model as ``OUT/<algo>_<robot>.zip`` (SB3's format) with its
observation normaliser's mean and variance in ``OUT/<algo>_<robot>.npz``, atomically, after every curve point
(the JSON and the PNG too, so a stopped run keeps its curve and its last model). Ctrl-C or SIGTERM stops
training where it is, keeps what was measured, and exits with 130 or 143. A run projected beyond 10 minutes (from
:data:`STEPS_PER_SECOND`, rates measured on a shared 2-core CPU) needs ``--yes``. Needs the ``rl`` extra.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym
import numpy as np

import decomp_gym  # noqa: F401  (registers the ids)
from decomp_gym import policies
from decomp_gym.cli.common import CliError, confirm_long, duration, sigterm_as_interrupt
from decomp_gym.closedloop import goal_tolerance
from decomp_gym.envs import SYSTEM_ENV_IDS
from decomp_gym.io import write_json_atomic
from decomp_gym.plots import plot_control_learning
from decomp_gym.report.paper import PAPER_TREES, QUAD_QUICK
from decomp_gym.systems import get_system

ROBOTS = tuple(SYSTEM_ENV_IDS)
ALGOS = ("ppo", "sac")

#: PPO: RL Zoo's settings for its MuJoCo envs (``normalize: true``, SB3's PPO defaults), 8 envs a rollout.
PPO_SETTINGS = {
    "n_steps": 256,  # x 8 envs = 2048 steps a rollout
    "batch_size": 64,
    "n_epochs": 10,
    "learning_rate": 3e-4,
    "gamma": 0.99,
    "gae_lambda": 0.95,
    "clip_range": 0.2,
    "ent_coef": 0.0,
    "policy_kwargs": {"net_arch": [64, 64]},
}
PPO_ENVS = 8

#: SAC: RL Zoo's settings for its MuJoCo envs (SB3's SAC defaults with ``learning_starts = 10000``).
SAC_SETTINGS = {
    "learning_rate": 3e-4,
    "buffer_size": 1_000_000,
    "batch_size": 256,
    "tau": 0.005,
    "gamma": 0.99,
    "train_freq": 1,
    "gradient_steps": 1,
    "learning_starts": 10_000,
    "policy_kwargs": {"net_arch": [256, 256]},
}

#: Training steps per second on the shared 2-core CPU (nice 10, load 10-14), evaluations included: the projection.
STEPS_PER_SECOND = {"ppo": 200.0, "sac": 30.0}

#: Per robot: what its learners train with beyond the settings above. On the quadcopter PPO hovers from 100k
#: steps but settles off the goal tolerance (a height, yaw or drift offset that the quadratic cost hardly pays
#: for), so it trains on :class:`decomp_gym.envs.ToleranceBonus` (0.5 per physics step for all states in their
#: tolerance, a share for each) with a lower initial action noise (``log_std_init = -2``, std 0.14 on actions in
#: [-1, 1]); a wider net, longer rollouts and a decaying learning rate hold the precision once it is reached.
#: Returns and success are always the env's own.
ROBOT_CONFIG = {
    "quadcopter": {
        "tolerance_bonus": 0.5,
        "ppo": {
            "gamma": 0.995,
            "gae_lambda": 0.98,
            "n_steps": 512,
            "learning_rate": "lin_3e-4",
            "policy_kwargs": {"net_arch": [128, 128], "log_std_init": -2.0},
        },
    },
}

#: The decomposed DP policy per robot: (label, tree, solve options). Coarse where the system grid is slow.
DP_CASES = {
    "biped": ("GA tree, system grid", PAPER_TREES["biped"]["GA"][0], {}),
    "manipulator": ("GA tree (decentralised), system grid", PAPER_TREES["manipulator"]["GA"][0], {}),
    "quadcopter": ("Pareto tree, reproduce --quick grid", PAPER_TREES["quadcopter"]["Pareto"][0], dict(QUAD_QUICK)),
    "cartpole": (
        "[pi_{F}(x, dx), pi_{tau}(theta, dtheta)], 31^2 a node",
        "[pi_{F}(x, dx), pi_{tau}(theta, dtheta)]",
        {},
    ),
}

#: The smallest configuration (``--smallest``): every row and both learners on the cart-pole in seconds.
SMALLEST = {"robots": ["cartpole"], "timesteps": 512, "evals": 1, "episodes": 2, "curve_episodes": 1}
SMALLEST_PPO = {"n_steps": 32, "batch_size": 64, "n_epochs": 1}
SMALLEST_SAC = {
    "learning_starts": 256,
    "batch_size": 32,
    "buffer_size": 10_000,
    "policy_kwargs": {"net_arch": [32, 32]},
}


# ---------------------------------------------------------------------------- evaluation


#: The leaving charge of every table row and curve point: it counts physics steps, so returns compare across
#: control periods (the ``"discounted"`` charge is sized per control step) and whatever the learner trained on.
TABLE_CHARGE = "remaining"


def learner_env(
    env_id: str,
    leaving_charge: str | None = None,
    tolerance_bonus: float = 0.0,
    all_states_bonus: float = 0.0,
    discount: float = 0.99,
) -> gym.Env:
    """The env as the learners see it: actions in [-1, 1], float32 spaces, the default control period.

    ``discount`` is the learner's ``gamma``, which the discounted leaving charge is sized for. With
    ``tolerance_bonus > 0`` the learner trains on :class:`decomp_gym.envs.ToleranceBonus`'s shaped reward
    (``bonus=tolerance_bonus, all_states=all_states_bonus``).
    """
    charge = {} if leaving_charge is None else {"leaving_charge": leaving_charge}
    env = gym.make(env_id, normalize_actions=True, dtype="float32", discount=discount, **charge)
    if tolerance_bonus:
        from decomp_gym.envs import ToleranceBonus

        env = ToleranceBonus(env, bonus=tolerance_bonus, all_states=all_states_bonus)
    return env


def table_env(env_id: str) -> gym.Env:
    """The learners' env with the table's leaving charge."""
    return learner_env(env_id, TABLE_CHARGE)


def evaluate(make_env, act, episodes: int, seed: int = 10_000) -> dict:
    """Mean return, success rate and mean length of ``act(obs) -> action`` over seeded default starts.

    Also the share of episodes that left the allowed region, and for the episodes that stayed without
    succeeding, how often each state ended outside its goal tolerance (the cause of a miss).
    """
    env = make_env()
    system = env.unwrapped.problem
    tol = goal_tolerance(system)
    returns, lengths, successes, left = [], [], [], []
    missed = np.zeros(system.n)
    try:
        for k in range(episodes):
            obs, _ = env.reset(seed=seed + k)
            total, steps, terminated, truncated = 0.0, 0, False, False
            while not (terminated or truncated):
                obs, reward, terminated, truncated, _ = env.step(act(obs))
                total += float(reward)
                steps += 1
            outside = np.abs(env.unwrapped.state() - system.goal) > tol
            successes.append((not terminated) and not outside.any())
            if not terminated:
                missed += outside
            left.append(terminated)
            returns.append(total)
            lengths.append(steps)
    finally:
        env.close()
    return {
        "mean_return": float(np.mean(returns)),
        "success": float(np.mean(successes)),
        "left": float(np.mean(left)),
        "mean_length": float(np.mean(lengths)),
        "episodes": episodes,
        "missed_by_state": {name: float(v / episodes) for name, v in zip(system.state_names, missed) if v},
    }


def reference_rows(robot: str, episodes: int, dp: bool) -> dict[str, dict]:
    """The rows that need no training: zero input, random, the joint LQR and the DP policy."""
    env_id = SYSTEM_ENV_IDS[robot]
    system = get_system(robot)

    def default():
        return table_env(env_id)

    def closed_loop():
        return gym.make(system.env_id, **system.env_kwargs, leaving_charge=TABLE_CHARGE)

    probe = default()
    period, space = probe.unwrapped.dt, probe.action_space
    probe.close()
    rng = np.random.default_rng(0)
    zero = policies.input_to_unit(np.zeros(system.m), system.lims, system.u0).astype(np.float32)
    rows = {
        "zero input": evaluate(default, lambda obs: zero, episodes),
        "random": evaluate(default, lambda obs: rng.uniform(space.low, space.high).astype(np.float32), episodes),
        "joint LQR, closed-loop period": evaluate(closed_loop, policies.lqr(system), episodes),
        "joint LQR, default period": evaluate(default, policies.lqr(system, normalized=True), episodes),
        "sampled-data LQR, default period": evaluate(
            default, policies.lqr(system, control_period=period, normalized=True), episodes
        ),
    }
    if dp:
        from decomp_gym.synthesis import solve

        label, tree, options = DP_CASES[robot]
        start = time.perf_counter()
        dp_policy = solve(system, tree, seed=0, **options)
        wall = time.perf_counter() - start
        for where, make in (("closed-loop period", closed_loop), ("default period", default)):
            callable_ = dp_policy.as_callable(normalized=where == "default period")
            row = evaluate(make, callable_, episodes)
            rows[f"DP ({label}), {where}"] = {**row, "solve_wall_s": round(wall, 1)}
    return rows


# ---------------------------------------------------------------------------- training


def train(algo: str, robot: str, timesteps: int, args, settings: dict, on_point, shaping: dict | None = None) -> dict:
    """Train ``algo`` on ``robot`` for ``timesteps`` env steps; ``on_point(point, curve)`` hears each curve point.

    ``shaping`` (``tolerance_bonus``, ``all_states_bonus``: :func:`learner_env`'s) adds
    :class:`decomp_gym.envs.ToleranceBonus` to the learner's reward; the curve and the final row are evaluated
    on the env's own reward. After each curve point the model and its normaliser are saved
    (``OUT/<algo>_<robot>.zip`` and ``.npz``), so a stopped run keeps one.
    Returns the curve, the training's wall time and steps/s, and the final row (unless interrupted).
    """
    import torch
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    from decomp_gym.agents.common import in_memory_logger

    torch.set_num_threads(1)
    env_id = SYSTEM_ENV_IDS[robot]
    n_envs = PPO_ENVS if algo == "ppo" else 1
    shaping = dict(shaping or {})
    options = {"env_id": env_id, "leaving_charge": args.leaving_charge, "discount": settings["gamma"], **shaping}
    vec = make_vec_env(learner_env, n_envs=n_envs, seed=args.seed, env_kwargs=options)
    vec = VecNormalize(vec, norm_obs=True, norm_reward=True, gamma=settings["gamma"])
    cls = PPO if algo == "ppo" else SAC
    model = cls("MlpPolicy", vec, seed=args.seed, device="cpu", verbose=0, **with_schedules(settings))
    model.set_logger(in_memory_logger())

    def act(obs):
        return model.predict(vec.normalize_obs(np.asarray(obs, dtype=np.float32)), deterministic=True)[0]

    curve: list[dict] = []
    best: dict = {}
    stem = Path(args.out) / f"{algo}_{robot}"
    every = max(1, timesteps // args.evals)
    clock = {"train": 0.0, "since": time.perf_counter()}

    class Evaluations(BaseCallback):
        """Evaluate every ``every`` env steps (training time excludes the evaluations)."""

        def __init__(self):
            super().__init__()
            self.next = every

        def _on_step(self) -> bool:
            if self.num_timesteps >= self.next:
                self.next += every
                clock["train"] += time.perf_counter() - clock["since"]
                point = evaluate(lambda: table_env(env_id), act, args.curve_episodes, seed=20_000)
                point["steps"] = int(self.num_timesteps)
                point["train_wall_s"] = round(clock["train"], 1)
                curve.append(point)
                _save(model, vec, stem)
                if not best or (point["success"], point["mean_return"]) > (best["success"], best["mean_return"]):
                    best.update(_snapshot(model, vec), **{k: point[k] for k in ("success", "mean_return", "steps")})
                on_point(point, curve)
                clock["since"] = time.perf_counter()
            return True

    interrupted = False
    try:
        model.learn(total_timesteps=timesteps, callback=Evaluations())
    except KeyboardInterrupt:
        interrupted = True
    clock["train"] += time.perf_counter() - clock["since"]
    steps = int(model.num_timesteps)
    result = {
        "steps": steps,
        "train_wall_s": round(clock["train"], 1),
        "steps_per_s": round(steps / max(clock["train"], 1e-9), 1),
        "interrupted": interrupted,
        "curve": curve,
        "settings": settings | {"n_envs": n_envs, **shaping},
    }
    if not interrupted:
        result["final"] = evaluate(lambda: table_env(env_id), act, args.episodes)
    result["model"] = str(_save(model, vec, stem))
    if not interrupted and best and best["steps"] != curve[-1]["steps"]:
        # the curve's best point, as an evaluation callback keeps it, flown from the table's (other) starts
        model.policy.load_state_dict(best["policy"])
        vec.obs_rms = best["obs_rms"]
        result["best"] = {"steps": best["steps"], **evaluate(lambda: table_env(env_id), act, args.episodes)}
    return result


def with_schedules(settings: dict) -> dict:
    """``settings`` with RL Zoo's ``"lin_X"`` values of ``learning_rate`` and ``clip_range`` as SB3 schedules
    (linear from X to 0 over the training)."""
    out = dict(settings)
    for key in ("learning_rate", "clip_range"):
        value = out.get(key)
        if isinstance(value, str):
            try:
                start = float(value.removeprefix("lin_")) if value.startswith("lin_") else math.nan
            except ValueError:
                start = math.nan
            if not (start > 0 and math.isfinite(start)):
                raise ValueError(f"{key} must be a number or 'lin_X' (linear from X > 0 to 0), got {value!r}")
            out[key] = lambda progress, start=start: progress * start
    return out


def _snapshot(model, vec) -> dict:
    """The policy's weights and the observation normaliser's running statistics now (copies)."""
    import copy

    return {"policy": copy.deepcopy(model.policy.state_dict()), "obs_rms": copy.deepcopy(vec.obs_rms)}


def _save(model, vec, stem: Path) -> Path:
    """The trained model (SB3's zip) and its observation normaliser (npz, no pickle), atomically."""
    from decomp_gym.io import atomic_path

    stem.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(stem.with_suffix(".zip"), suffix=".zip") as tmp:
        model.save(tmp)
    rms = vec.obs_rms
    with atomic_path(stem.with_suffix(".npz"), suffix=".npz") as tmp:
        np.savez(tmp, obs_mean=rms.mean, obs_var=rms.var, clip_obs=vec.clip_obs, epsilon=vec.epsilon)
    return stem.with_suffix(".zip")


# ---------------------------------------------------------------------------- report


def table(robot: str, rows: dict[str, dict]) -> str:
    """The robot's rows as a fixed-width table."""
    width = max([58, *map(len, rows)])
    lines = [f"{robot}: {'policy':<{width}s} {'success':>8s} {'left':>6s} {'mean return':>13s} {'mean length':>12s}"]
    for name, row in rows.items():
        lines.append(
            f"{'':{len(robot) + 1}s} {name:<{width}s} {100 * row['success']:7.0f}% {100 * row.get('left', 0):5.0f}% "
            f"{row['mean_return']:13.1f} {row['mean_length']:12.1f}"
        )
        if row.get("missed_by_state") and row["success"] < 1.0:
            misses = ", ".join(f"{k} {100 * v:.0f}%" for k, v in row["missed_by_state"].items())
            lines.append(f"{'':{len(robot) + 1}s}   stayed but missed the tolerance in: {misses}")
    return "\n".join(lines)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robots", nargs="+", choices=ROBOTS, default=["cartpole", "quadcopter"])
    p.add_argument("--algos", nargs="+", choices=ALGOS, default=list(ALGOS))
    p.add_argument("--timesteps", type=int, default=1_000_000, help="PPO training steps (default 1,000,000)")
    p.add_argument("--sac-timesteps", type=int, default=200_000, help="SAC training steps (default 200,000)")
    p.add_argument("--evals", type=int, default=10, help="curve points per training (default 10)")
    p.add_argument("--episodes", type=int, default=50, help="episodes of each table row (default 50)")
    p.add_argument("--curve-episodes", type=int, default=20, help="episodes of each curve point (default 20)")
    p.add_argument("--leaving-charge", choices=("remaining", "discounted"), default=None, help="the learners' charge")
    p.add_argument(
        "--tolerance-bonus",
        type=float,
        default=None,
        metavar="B",
        help="train on the reward plus B per physics step for each state in its goal tolerance (ToleranceBonus; "
        "0: the env's reward; default: ROBOT_CONFIG's, 0.5 on the quadcopter)",
    )
    p.add_argument(
        "--all-states-bonus",
        type=float,
        default=None,
        metavar="A",
        help="with --tolerance-bonus, A more per physics step with every state in its tolerance "
        "(default: ROBOT_CONFIG's)",
    )
    p.add_argument("--no-dp", action="store_true", help="skip the DP rows (no solve)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="rl_control", help="folder of the JSON and the PNGs (default rl_control)")
    p.add_argument(
        "-o",
        "--option",
        action="append",
        default=[],
        metavar="ALGO.KEY=VALUE",
        help="override a setting, e.g. ppo.learning_rate=1e-4 or ppo.policy_kwargs.log_std_init=-1 (JSON values)",
    )
    p.add_argument("--smallest", action="store_true", help="the smallest configuration: seconds, for a smoke test")
    p.add_argument("--yes", action="store_true", help="run even when projected beyond 10 minutes")
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    ppo = {**PPO_SETTINGS, "policy_kwargs": dict(PPO_SETTINGS["policy_kwargs"])}
    sac = {**SAC_SETTINGS, "policy_kwargs": dict(SAC_SETTINGS["policy_kwargs"])}
    if args.smallest:
        for key, value in SMALLEST.items():
            setattr(args, key, value)
        args.sac_timesteps = args.timesteps
        ppo.update(SMALLEST_PPO)
        sac.update(SMALLEST_SAC)
    try:
        for text in args.option:  # checked once here, applied per robot below
            checked = {"ppo": dict(ppo), "sac": dict(sac)}
            _override(checked, text)
            for values in checked.values():
                with_schedules(values)
    except ValueError as exc:
        print(f"rl_control: {exc}", file=sys.stderr)
        return 2
    for name in ("tolerance_bonus", "all_states_bonus"):
        value = getattr(args, name)
        if value is not None and not (0 <= value < float("inf")):
            print(f"rl_control: --{name.replace('_', '-')} must be a finite number >= 0, got {value}", file=sys.stderr)
            return 2
    for name in ("timesteps", "sac_timesteps", "evals", "episodes", "curve_episodes"):
        if getattr(args, name) < 1:
            print(f"rl_control: --{name.replace('_', '-')} must be a positive integer", file=sys.stderr)
            return 2
    budget = {"ppo": args.timesteps, "sac": args.sac_timesteps}
    projected = len(args.robots) * sum(budget[a] / STEPS_PER_SECOND[a] for a in args.algos)
    try:
        confirm_long(projected, "rl_control", args.yes)
    except CliError as exc:
        print(f"rl_control: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out)
    print(f"projected {duration(projected)} of training (shared 2-core CPU rates); results in {out}/", flush=True)
    results: dict = {
        "settings": {"ppo": ppo, "sac": sac, "ppo_envs": PPO_ENVS, "table_charge": TABLE_CHARGE, **vars(args)},
        "load_average_at_start": list(os.getloadavg()),
        "robots": {},
    }
    with sigterm_as_interrupt() as stopped:
        try:
            for robot in args.robots:
                entry = results["robots"].setdefault(robot, {"rows": {}, "training": {}})
                entry["rows"] = reference_rows(robot, args.episodes, dp=not args.no_dp)
                for algo in args.algos:
                    settings, shaping = robot_settings(robot, algo, ppo if algo == "ppo" else sac, args)
                    show = _progress(robot, algo)

                    def on_point(point, curve, robot=robot, algo=algo, entry=entry, show=show):
                        show(point)  # and keep the curve so far, in case the run is stopped
                        entry["training"][algo] = {"curve": list(curve), "partial": True}
                        write_json_atomic(out / "rl_control.json", results)
                        _plot(robot, entry, out)

                    run = train(algo, robot, budget[algo], args, settings, on_point, shaping)
                    entry["training"][algo] = run
                    if "final" in run:
                        entry["rows"][f"{algo.upper()} after {run['steps']:,} steps"] = run["final"]
                    if "best" in run:
                        entry["rows"][f"{algo.upper()} at its best curve point, {run['best']['steps']:,} steps"] = {
                            k: v for k, v in run["best"].items() if k != "steps"
                        }
                    if run["interrupted"]:
                        raise KeyboardInterrupt
                _report(robot, entry, out)
                write_json_atomic(out / "rl_control.json", results)
        except KeyboardInterrupt:
            print("interrupted: keeping what was measured", file=sys.stderr)
            for robot, entry in results["robots"].items():
                _report(robot, entry, out)
            write_json_atomic(out / "rl_control.json", results | {"load_average_at_end": list(os.getloadavg())})
            return 143 if stopped.signum is not None else 130
    write_json_atomic(out / "rl_control.json", results | {"load_average_at_end": list(os.getloadavg())})
    return 0


def robot_settings(robot: str, algo: str, base: dict, args) -> tuple[dict, dict]:
    """``algo``'s settings on ``robot`` and the learner's reward shaping (:func:`learner_env`'s bonuses).

    :data:`ROBOT_CONFIG`'s overrides of ``base`` first, then ``-o`` (``args.option``); ``--tolerance-bonus``
    and ``--all-states-bonus`` replace the robot's bonuses (``--tolerance-bonus 0`` trains on the env's reward).
    """
    config = ROBOT_CONFIG.get(robot, {})
    settings = {**base, "policy_kwargs": dict(base["policy_kwargs"])}
    for key, value in config.get(algo, {}).items():
        settings[key] = {**settings[key], **value} if key == "policy_kwargs" else value
    wrapped = {algo: settings}
    for text in args.option:
        if text.startswith(f"{algo}."):
            _override(wrapped, text)
    shaping = {}
    for key in ("tolerance_bonus", "all_states_bonus"):
        given = getattr(args, key)
        shaping[key] = float(config.get(key, 0.0) if given is None else given)
    return wrapped[algo], shaping


def _override(settings: dict, text: str) -> None:
    """Apply ``ALGO.KEY[.SUBKEY]=VALUE`` (VALUE in JSON, else a string) to ``settings[ALGO]``, in place."""
    path, sep, value = text.partition("=")
    keys = path.split(".")
    if not sep or len(keys) < 2 or keys[0] not in settings or not all(keys):
        raise ValueError(f"-o takes ALGO.KEY=VALUE with ALGO in {sorted(settings)}, got {text!r}")
    try:
        parsed = json.loads(value)
    except json.JSONDecodeError:
        parsed = value
    target = settings[keys[0]]
    for key in keys[1:-1]:
        target[key] = dict(target.get(key, {}))
        target = target[key]
    target[keys[-1]] = parsed


def _progress(robot: str, algo: str):
    """A printer of one learner's curve points."""

    def show(point: dict) -> None:
        print(
            f"  {robot} {algo.upper()} {point['steps']:>8,} steps: success {100 * point['success']:.0f}%, "
            f"left {100 * point['left']:.0f}%, return {point['mean_return']:.1f} ({point['train_wall_s']:.0f} s training)",
            flush=True,
        )

    return show


def _report(robot: str, entry: dict, out: Path) -> None:
    """Print the robot's table and timings, draw its curves."""
    print(table(robot, entry["rows"]), flush=True)
    for algo, run in entry["training"].items():
        if "steps" in run:
            print(
                f"  {algo.upper()}: {run['steps']:,} steps in {run['train_wall_s']:.0f} s of training "
                f"({run['steps_per_s']:.0f} steps/s, shared 2-core CPU)"
            )
    path = _plot(robot, entry, out)
    if path is not None:
        print(f"  curves: {path}")


def _plot(robot: str, entry: dict, out: Path):
    """Draw the robot's learning curves against its references; the PNG's path, or None without a curve."""
    references = {k: v for k, v in entry["rows"].items() if "LQR" in k or k.startswith("DP")}
    curves = {algo.upper(): run["curve"] for algo, run in entry["training"].items()}
    if not any(curves.values()):
        return None
    return plot_control_learning(
        curves, references, out / f"learning_{robot}.png", title=f"{robot}: from the default starts"
    )


if __name__ == "__main__":
    sys.exit(main())
