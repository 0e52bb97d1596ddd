"""Closed-loop evaluation of policies: rollouts, costs, success, basins of attraction and plots.

Two simulators, one interface:

- :func:`rollout` runs a policy in a Gymnasium env handed in (an env or an env factory). It knows only
  Gymnasium's API: ``reset(options={"state": x})`` starts at a state, observations are the system's
  state vector, actions are inputs in physical units, ``env.unwrapped.dt`` is the control period and
  ``terminated`` means the state left the allowed region.
- :func:`simulate` runs the analytic model ``ControlProblem.f`` with RK4 on a batch of initial
  states at once (the same step as the DP, without its clipping), which makes basins cheap and
  shows the DP against the model it was solved on.

Cost
----
Both recompute the discounted cost from the recorded states and actions: with control period ``h``
and ``t_k = k h``, ``cost = sum_k gamma^(t_k / dt) c(x_k, u_k) h``, where ``dt`` and ``gamma`` are the
system's. With ``h = dt`` this is the DP's own objective; an env's reward is ``-c(x_k, u_k) h``, so this
is also the discounted sum of its rewards.

Success
-------
A run succeeds when it is not terminated (it stayed inside ``limits``) and its final state is within
the goal tolerance, ``|x_T - x_d| <= tol`` for every state. :data:`GOAL_TOLERANCES` holds the per-robot
tolerances; :func:`goal_tolerance` resolves them and takes overrides.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

import numpy as np

from .systems.problem import ControlProblem

Policy = Callable[[np.ndarray], np.ndarray]

#: Default episode length in seconds (SPEC section 6).
SECONDS = 4.0

#: Per-robot goal tolerances by state name; a state missing here uses ``DEFAULT_TOLERANCE``.
#: Angles and positions within about 0.1 (rad or m), rates within 0.2-0.3: a run inside them has
#: settled near the goal after 4 s. The biped's task is balance: a decomposed policy may come to
#: rest in a stance a few centimetres off the goal (its sub-policies balance each other there), so
#: its leg length and angle get 0.05 m and 0.1 rad.
GOAL_TOLERANCES: dict[str, dict[str, float]] = {
    "cartpole": {"x": 0.15, "dx": 0.3, "theta": 0.1, "dtheta": 0.3},
    "biped": {"l_r": 0.05, "alpha_r": 0.1, "dx": 0.1, "dz": 0.1, "theta": 0.1, "dtheta": 0.2},
    "manipulator": {"theta_1": 0.1, "theta_2": 0.1, "theta_3": 0.1, "theta_4": 0.1, "dtheta_1": 0.3, "dtheta_2": 0.3, "dtheta_3": 0.3, "dtheta_4": 0.3},
    "manipulator2": {"theta_1": 0.1, "theta_2": 0.1, "dtheta_1": 0.3, "dtheta_2": 0.3},
    "manipulator3": {"theta_1": 0.1, "theta_2": 0.1, "theta_3": 0.1, "dtheta_1": 0.3, "dtheta_2": 0.3, "dtheta_3": 0.3},
    "quadcopter": {"z": 0.1, "phi": 0.1, "theta": 0.1, "psi": 0.1, "dx": 0.2, "dy": 0.2, "dz": 0.2, "dphi": 0.3, "dtheta": 0.3, "dpsi": 0.3},
}
GOAL_TOLERANCES["manipulator4"] = GOAL_TOLERANCES["manipulator"]

#: Tolerance fraction of the ``limits`` width for systems not in :data:`GOAL_TOLERANCES`.
DEFAULT_TOLERANCE = 0.05


def goal_tolerance(system: ControlProblem, overrides: Mapping[str, float] | np.ndarray | None = None) -> np.ndarray:
    """Per-state goal tolerance of ``system``, shape ``(n,)``.

    Parameters
    ----------
    system : ControlProblem
    overrides : dict or array, optional
        By state name (changing only those), or a full array of ``n`` tolerances.

    Raises
    ------
    ValueError
        On an unknown state name, a wrong length, or a tolerance that is not positive.
    """
    width = system.limits[:, 1] - system.limits[:, 0]
    known = GOAL_TOLERANCES.get(system.name, {})
    tol = np.array([known.get(name, DEFAULT_TOLERANCE * w) for name, w in zip(system.state_names, width)], dtype=float)
    if overrides is not None:
        if isinstance(overrides, Mapping):
            for name, value in overrides.items():
                tol[system.state_index(name)] = float(value)
        else:
            arr = np.asarray(overrides, dtype=float).reshape(-1)
            if arr.size == 1:
                arr = np.full(system.n, arr[0])
            if arr.shape != (system.n,):
                raise ValueError(f"tolerance must have {system.n} entries (one per state of {system.name}), got {arr.size}")
            tol = arr
    if np.any(~(tol > 0)):
        raise ValueError(f"goal tolerances must be positive, got {tol.tolist()}")
    return tol


# ---- policies --------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class LinearPolicy:
    """``u = u0 - K (x - x_d)``, clipped to ``lims``.

    Attributes
    ----------
    K : ndarray, shape (m, n)
    goal : ndarray, shape (n,)
    u0 : ndarray, shape (m,)
    lims : ndarray, shape (m, 2)
    """

    K: np.ndarray
    goal: np.ndarray
    u0: np.ndarray
    lims: np.ndarray

    def __call__(self, x) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        u = self.u0 - (x - self.goal) @ self.K.T
        return np.clip(u, self.lims[:, 0], self.lims[:, 1])


def lqr_policy(system: ControlProblem) -> LinearPolicy:
    """The joint discounted LQR policy at the goal.

    ``K = R^-1 B' P`` with ``P`` from the CARE of ``(A - lambda/2 I, B, Q, R)``, where ``A, B`` are the
    Jacobians at ``(x_d, u0)`` and ``lambda = (1 - gamma) / dt``.
    """
    from scipy.linalg import solve_continuous_are

    A, B = system.jacobians()
    P = solve_continuous_are(A - 0.5 * system.lam * np.eye(system.n), B, system.Q, system.R)
    K = np.linalg.solve(system.R, B.T @ P)
    return LinearPolicy(K, system.goal.copy(), system.u0.copy(), system.lims.copy())


# ---- results ---------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Trajectory:
    """One closed-loop run.

    Attributes
    ----------
    times : ndarray, shape (T+1,)
    states : ndarray, shape (T+1, n)
    actions : ndarray, shape (T, m)
        The (clipped) inputs applied over each step.
    cost : float
        Discounted cost (see the module docstring).
    success : bool
    terminated : bool
        The run left ``limits`` (the env said so, or the analytic state did) and stopped early.
    """

    times: np.ndarray
    states: np.ndarray
    actions: np.ndarray
    cost: float
    success: bool
    terminated: bool

    @property
    def final_state(self) -> np.ndarray:
        """The last state."""
        return self.states[-1]

    @property
    def seconds_simulated(self) -> float:
        """Simulated time."""
        return float(self.times[-1] - self.times[0])

    def to_dict(self) -> dict:
        """``success``, ``cost``, ``final_state``, ``seconds_simulated``, ``terminated`` (JSON-ready)."""
        return {
            "success": bool(self.success),
            "cost": float(self.cost),
            "final_state": [float(v) for v in self.final_state],
            "seconds_simulated": self.seconds_simulated,
            "terminated": bool(self.terminated),
        }


@dataclass(frozen=True, eq=False)
class BatchRollout:
    """Analytic runs from many initial states (:func:`simulate`).

    Attributes
    ----------
    times : ndarray, shape (T+1,)
    states : ndarray, shape (B, T+1, n), or ``(B, 1, n)`` (the final states) when not recorded
    actions : ndarray, shape (B, T, m), or ``(B, 0, m)`` when not recorded
    costs : ndarray, shape (B,)
    success : ndarray of bool, shape (B,)
    terminated : ndarray of bool, shape (B,)
    final_states : ndarray, shape (B, n)
        The state when each run ended (its last state inside the limits, for a terminated run).
    """

    times: np.ndarray
    states: np.ndarray
    actions: np.ndarray
    costs: np.ndarray
    success: np.ndarray
    terminated: np.ndarray
    final_states: np.ndarray

    def trajectory(self, i: int) -> Trajectory:
        """Run ``i`` as a :class:`Trajectory` (needs recorded states)."""
        if self.states.shape[1] != len(self.times):
            raise ValueError("this batch did not record trajectories; simulate with record=True")
        return Trajectory(self.times, self.states[i], self.actions[i], float(self.costs[i]), bool(self.success[i]), bool(self.terminated[i]))


# ---- simulators ------------------------------------------------------------------------------------


def _system_of(policy: Policy, system: ControlProblem | None) -> ControlProblem:
    if system is not None:
        return system
    found = getattr(policy, "system", None)
    if isinstance(found, ControlProblem):
        return found
    raise ValueError("pass system=...: the policy does not carry its ControlProblem")


def simulate(
    policy: Policy,
    x0,
    system: ControlProblem | None = None,
    *,
    seconds: float = SECONDS,
    dt: float | None = None,
    tolerance=None,
    stop_outside_limits: bool = True,
    record: bool = True,
) -> BatchRollout:
    """Analytic closed loop: RK4 on ``system.f``, the input held over each control period.

    Parameters
    ----------
    policy : callable
        ``policy(x (B, n)) -> u (B, m)``; inputs are clipped to ``lims`` here as well.
    x0 : array, shape (n,) or (B, n)
        Initial states.
    system : ControlProblem, optional
        Defaults to ``policy.system`` (a :class:`~decomp_gym.synthesis.DecomposedPolicy` has one).
    seconds : float
        Simulated time.
    dt : float, optional
        Control period and RK4 step; the system's ``dt`` by default.
    tolerance : dict or array, optional
        Goal tolerance overrides (:func:`goal_tolerance`).
    stop_outside_limits : bool
        Freeze a run (terminated, not a success) once it leaves ``limits``, as the envs do. With
        False the runs continue outside (useful for costs of diverging policies).
    record : bool
        Keep whole trajectories; with False only final states (less memory for basins).
    """
    system = _system_of(policy, system)
    x = np.array(x0, dtype=float)
    x = np.atleast_2d(x)
    if x.shape[-1] != system.n:
        raise ValueError(f"initial states must have {system.n} entries (states of {system.name}), got shape {np.shape(x0)}")
    h = system.dt if dt is None else float(dt)
    if not h > 0:
        raise ValueError(f"dt must be positive, got {dt}")
    if not seconds > 0:
        raise ValueError(f"seconds must be positive, got {seconds}")
    steps = int(round(seconds / h))
    tol = goal_tolerance(system, tolerance)
    lo, hi = system.limits[:, 0], system.limits[:, 1]
    lims = system.lims
    B = len(x)
    alive = np.ones(B, dtype=bool)
    terminated = np.zeros(B, dtype=bool)
    costs = np.zeros(B)
    states = np.empty((B, steps + 1 if record else 1, system.n))
    actions = np.zeros((B, steps if record else 0, system.m))
    states[:, 0] = x
    final = x.copy()
    decay = system.gamma ** (h / system.dt)
    weight = h
    from .synthesis.dynamics import rk4_step

    for k in range(steps):
        idx = np.flatnonzero(alive)
        if idx.size == 0:
            if record:
                states[:, k + 1 :] = states[:, k : k + 1]
            break
        xs = x[idx]
        u = np.clip(np.asarray(policy(xs), dtype=float).reshape(len(idx), system.m), lims[:, 0], lims[:, 1])
        costs[idx] += weight * system.stage_cost(xs, u)
        weight *= decay
        nxt = rk4_step(system.f, xs, u, h)
        x[idx] = nxt
        if record:
            actions[idx, k] = u
            states[:, k + 1] = states[:, k]
            states[idx, k + 1] = nxt
        bad = ~np.all(np.isfinite(nxt), axis=-1)
        if stop_outside_limits:
            bad |= ~np.all((nxt >= lo) & (nxt <= hi), axis=-1)
        if np.any(bad):
            terminated[idx[bad]] = True
            alive[idx[bad]] = False
            final[idx[bad]] = xs[bad]
    final[alive] = x[alive]
    success = ~terminated & np.all(np.abs(final - system.goal) <= tol, axis=-1)
    times = np.arange(steps + 1) * h
    result = BatchRollout(times, states if record else final[:, None, :], actions, costs, success, terminated, final)
    return result


def simulate_one(policy: Policy, x0, system: ControlProblem | None = None, **kwargs) -> Trajectory:
    """:func:`simulate` from one initial state, as a :class:`Trajectory`."""
    x0 = np.asarray(x0, dtype=float)
    if x0.ndim != 1:
        raise ValueError(f"simulate_one takes one initial state of shape (n,), got shape {x0.shape}")
    return simulate(policy, x0[None], system, record=True, **kwargs).trajectory(0)


def rollout(
    policy: Policy,
    env,
    x0,
    system: ControlProblem | None = None,
    *,
    seconds: float = SECONDS,
    tolerance=None,
) -> Trajectory:
    """Run ``policy`` in a Gymnasium env from the state ``x0``.

    Parameters
    ----------
    policy : callable
        ``policy(x (n,)) -> u (m,)`` in physical units.
    env : gymnasium.Env or callable
        The env, or a factory returning one (the env is then closed afterwards). It must accept
        ``reset(options={"state": x0})`` and expose its control period as ``env.unwrapped.dt``.
    x0 : array, shape (n,)
    system : ControlProblem, optional
        For costs and tolerances; defaults to ``policy.system``.
    seconds : float
        Stop after this much simulated time, or earlier on ``terminated``/``truncated``.
    tolerance : dict or array, optional
        Goal tolerance overrides.
    """
    system = _system_of(policy, system)
    made = not hasattr(env, "step")
    if made:
        env = env()
    try:
        h = float(getattr(env.unwrapped, "dt"))
        steps = int(round(seconds / h))
        obs, _ = env.reset(options={"state": np.asarray(x0, dtype=float)})
        states = [np.asarray(obs, dtype=float)]
        actions = []
        terminated = False
        lims = system.lims
        for _ in range(steps):
            u = np.clip(np.asarray(policy(states[-1]), dtype=float).reshape(system.m), lims[:, 0], lims[:, 1])
            obs, _, term, trunc, _ = env.step(u)
            actions.append(u)
            states.append(np.asarray(obs, dtype=float))
            if term:
                terminated = True
                break
            if trunc:
                break
    finally:
        if made:
            env.close()
    X = np.array(states)
    U = np.array(actions).reshape(-1, system.m)
    times = np.arange(len(X)) * h
    discount = system.gamma ** (times[:-1] / system.dt)
    cost = float(np.sum(discount * system.stage_cost(X[:-1], U)) * h) if len(U) else 0.0
    tol = goal_tolerance(system, tolerance)
    success = (not terminated) and bool(np.all(np.abs(X[-1] - system.goal) <= tol))
    return Trajectory(times, X, U, cost, success, terminated)


# ---- basins ----------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Basin:
    """Success over a set of initial states.

    Attributes
    ----------
    states : ndarray, shape (N, n)
    success : ndarray of bool, shape (N,)
    seconds : float
        Wall time of the evaluation.
    axes : tuple, optional
        For a 2-D slice: ``(i, j, values_i, values_j)``; ``success.reshape(len(values_i), len(values_j))``
        is the map.
    """

    states: np.ndarray
    success: np.ndarray
    seconds: float
    axes: tuple | None = None

    @property
    def success_rate(self) -> float:
        """Share of initial states that succeed."""
        return float(np.mean(self.success)) if self.success.size else 0.0

    def to_dict(self) -> dict:
        """``samples``, ``success_rate``, ``seconds`` (JSON-ready)."""
        return {"samples": int(self.success.size), "success_rate": self.success_rate, "seconds": float(self.seconds)}


def sample_states(system: ControlProblem, samples: int, rng: np.random.Generator | int | None = None, bounds: str | np.ndarray = "limits") -> np.ndarray:
    """``samples`` initial states uniform in ``limits`` (default), ``state_bounds``, or an explicit (n, 2) box."""
    if isinstance(bounds, str):
        if bounds not in ("limits", "state_bounds"):
            raise ValueError(f"bounds must be 'limits', 'state_bounds' or an (n, 2) box, got {bounds!r}")
        box = getattr(system, bounds)
    else:
        box = np.asarray(bounds, dtype=float)
        if box.shape != (system.n, 2):
            raise ValueError(f"bounds box must have shape ({system.n}, 2), got {box.shape}")
    if int(samples) != samples or samples < 1:
        raise ValueError(f"samples must be a positive integer, got {samples}")
    rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    return rng.uniform(box[:, 0], box[:, 1], size=(int(samples), system.n))


def basin(
    policy: Policy,
    system: ControlProblem | None = None,
    *,
    samples: int = 200,
    seed: int | None = 0,
    states: np.ndarray | None = None,
    bounds: str | np.ndarray = "limits",
    env=None,
    seconds: float = SECONDS,
    tolerance=None,
    stop_outside_limits: bool = True,
    batch: int = 1024,
) -> Basin:
    """Basin of attraction: the share of initial states whose run succeeds.

    Parameters
    ----------
    policy : callable
    system : ControlProblem, optional
    samples, seed, bounds
        Initial states uniform in ``bounds`` (:func:`sample_states`) unless ``states`` is given.
    states : array, shape (N, n), optional
        Explicit initial states (a grid, say).
    env : gymnasium.Env or callable, optional
        Run each state in this env (a loop); without it the analytic model runs all states at once,
        in batches of ``batch``.
    seconds, tolerance, stop_outside_limits
        As in :func:`simulate`. The envs always stop at the limits; with the analytic model
        ``stop_outside_limits=False`` counts a run that leaves ``limits`` on the way and still ends
        at the goal as a success.
    """
    system = _system_of(policy, system)
    start = time.perf_counter()
    X = sample_states(system, samples, seed, bounds) if states is None else np.atleast_2d(np.asarray(states, dtype=float))
    if env is None:
        ok = np.concatenate(
            [
                simulate(policy, X[i : i + batch], system, seconds=seconds, tolerance=tolerance, stop_outside_limits=stop_outside_limits, record=False).success
                for i in range(0, len(X), batch)
            ]
        )
    else:
        if not stop_outside_limits:
            raise ValueError("stop_outside_limits=False needs the analytic model; the envs stop at the limits")
        factory = env if not hasattr(env, "step") else None
        live = env() if factory is not None else env
        try:
            ok = np.array([rollout(policy, live, x, system, seconds=seconds, tolerance=tolerance).success for x in X], dtype=bool)
        finally:
            if factory is not None:
                live.close()
    return Basin(X, ok, time.perf_counter() - start)


def basin_slice(
    policy: Policy,
    system: ControlProblem | None = None,
    *,
    states: tuple = (0, 1),
    points: int | tuple[int, int] = 21,
    box: np.ndarray | None = None,
    center=None,
    **kwargs,
) -> Basin:
    """Success over a 2-D grid of two states, the others at the goal (the paper's basin panels).

    Parameters
    ----------
    states : pair of int or str
        The two states (indices or names).
    points : int or pair
        Grid points per state.
    box : array (2, 2), optional
        Ranges of the two states; ``limits`` by default.
    center : array (n,), optional
        Values of the other states; the goal by default.
    **kwargs
        Passed to :func:`basin` (``env``, ``seconds``, ``tolerance``, ``stop_outside_limits``).
    """
    system = _system_of(policy, system)
    i, j = (system.state_index(s) if isinstance(s, str) else int(s) for s in states)
    if i == j:
        raise ValueError(f"basin_slice needs two different states, got {states}")
    pi, pj = (points, points) if np.ndim(points) == 0 else points
    rng_box = system.limits[[i, j]] if box is None else np.asarray(box, dtype=float)
    vi = np.linspace(rng_box[0, 0], rng_box[0, 1], int(pi))
    vj = np.linspace(rng_box[1, 0], rng_box[1, 1], int(pj))
    base = system.goal if center is None else np.asarray(center, dtype=float)
    X = np.tile(base, (len(vi) * len(vj), 1))
    gi, gj = np.meshgrid(vi, vj, indexing="ij")
    X[:, i], X[:, j] = gi.ravel(), gj.ravel()
    result = basin(policy, system, states=X, **kwargs)
    return Basin(result.states, result.success, result.seconds, (i, j, vi, vj))


# ---- costs -----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ValueComparison:
    """Closed-loop discounted costs of several policies from the same initial states.

    Attributes
    ----------
    mean_cost : dict
        Label -> mean discounted cost over the initial states.
    success_rate : dict
        Label -> share of successful runs.
    value_error : dict
        Label -> mean cost minus the reference's mean cost (``reference`` itself has 0).
    reference : str
        The label the errors are measured against: the joint policy where one exists, otherwise the
        policy with the lowest mean cost.
    samples : int
    """

    mean_cost: dict
    success_rate: dict
    value_error: dict
    reference: str
    samples: int = 0
    costs: dict = field(default_factory=dict, repr=False)


def compare_values(
    policies: Mapping[str, Policy],
    system: ControlProblem,
    *,
    reference: str | None = None,
    samples: int = 100,
    seed: int | None = 0,
    seconds: float = SECONDS,
) -> ValueComparison:
    """Closed-loop value error: mean discounted cost over initial states uniform in ``state_bounds``.

    Runs continue outside ``limits`` (``stop_outside_limits=False``) so a diverging policy is charged
    for its divergence rather than for a truncated run.

    Parameters
    ----------
    policies : dict
        Label -> policy.
    system : ControlProblem
    reference : str, optional
        The label of the joint policy; without it, the cheapest policy is the reference
        (comparison across decompositions).
    """
    if not policies:
        raise ValueError("compare_values needs at least one policy")
    if reference is not None and reference not in policies:
        raise ValueError(f"reference {reference!r} is not among the policies {list(policies)}")
    X = sample_states(system, samples, seed, "state_bounds")
    costs, rates = {}, {}
    for label, policy in policies.items():
        run = simulate(policy, X, system, seconds=seconds, stop_outside_limits=False, record=False)
        costs[label] = run.costs
        rates[label] = float(np.mean(run.success))
    means = {label: float(np.mean(c)) for label, c in costs.items()}
    ref = reference if reference is not None else min(means, key=means.get)
    errors = {label: means[label] - means[ref] for label in means}
    return ValueComparison(means, rates, errors, ref, int(samples), costs)


# ---- plots -----------------------------------------------------------------------------------------


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_trajectories(trajectories: Mapping[str, Trajectory] | list, system: ControlProblem, path=None, *, states=None, title: str | None = None):
    """State trajectories against time, one panel per state, one line per run (panel (b) of the paper's figures).

    Parameters
    ----------
    trajectories : dict or list
        Label -> :class:`Trajectory` (or a list, labelled by position).
    system : ControlProblem
    path : path-like, optional
        Write a PNG there.
    states : list of int or str, optional
        The states to draw; all by default.

    Returns
    -------
    matplotlib.figure.Figure
    """
    plt = _pyplot()
    if not isinstance(trajectories, Mapping):
        trajectories = {f"run {i}": t for i, t in enumerate(trajectories)}
    chosen = list(range(system.n)) if states is None else [system.state_index(s) if isinstance(s, str) else int(s) for s in states]
    cols = min(4, len(chosen))
    rows = int(np.ceil(len(chosen) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.4 * rows), squeeze=False)
    for ax, i in zip(axes.ravel(), chosen):
        for label, traj in trajectories.items():
            style = "-" if traj.success else "--"
            ax.plot(traj.times, traj.states[:, i], style, label=label, lw=1.2)
        ax.axhline(system.goal[i], color="k", lw=0.6, ls=":")
        ax.set_title(system.state_names[i], fontsize=9)
        ax.set_xlabel("t [s]", fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in axes.ravel()[len(chosen) :]:
        ax.axis("off")
    axes.ravel()[0].legend(fontsize=6, loc="best")
    fig.suptitle(title or f"{system.name}: closed loop (dashed: not settled at the goal)", fontsize=10)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
        plt.close(fig)
    return fig


def plot_basin(result: Basin | Mapping[str, Basin], system: ControlProblem, path=None, *, title: str | None = None):
    """Basin maps over 2-D slices (panel (c)): success (filled) or failure over two states, the others at the goal.

    Parameters
    ----------
    result : Basin or dict of Basin
        From :func:`basin_slice`; a dict draws one panel per label.
    path : path-like, optional
        Write a PNG there.

    Returns
    -------
    matplotlib.figure.Figure
    """
    plt = _pyplot()
    results = result if isinstance(result, Mapping) else {"": result}
    fig, axes = plt.subplots(1, len(results), figsize=(3.4 * len(results), 3.2), squeeze=False)
    for ax, (label, res) in zip(axes.ravel(), results.items()):
        if res.axes is None:
            raise ValueError("plot_basin needs a 2-D slice from basin_slice")
        i, j, vi, vj = res.axes
        grid = res.success.reshape(len(vi), len(vj)).astype(float)
        ax.imshow(grid.T, origin="lower", extent=(vi[0], vi[-1], vj[0], vj[-1]), aspect="auto", cmap="Greens", vmin=0, vmax=1.3)
        ax.plot(system.goal[i], system.goal[j], "r+", ms=10)
        ax.set_xlabel(system.state_names[i])
        ax.set_ylabel(system.state_names[j])
        ax.set_title(f"{label} ({100 * res.success_rate:.0f}% succeed)".strip(), fontsize=9)
    fig.suptitle(title or f"{system.name}: basin of attraction", fontsize=10)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
        plt.close(fig)
    return fig


def describe_env(env: Any) -> str:
    """A short description of an env for messages: its id and control period."""
    spec = getattr(env, "spec", None)
    name = getattr(spec, "id", None) or type(getattr(env, "unwrapped", env)).__name__
    return f"{name} (dt={getattr(env.unwrapped, 'dt', '?')})"
