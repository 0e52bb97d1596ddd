"""Stage 5, verify: every solved policy and the references flown from the same seeded starts, in the system's
MuJoCo env (one env per start, side by side) or, when it names none or the user asks, on the analytic model."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..closedloop import env_factory, rollouts, sample_states, simulate
from ..systems.problem import ControlProblem
from .records import Record

__all__ = [
    "ENV_STEP_SECONDS",
    "ANALYTIC_STEP_SECONDS",
    "Verification",
    "simulator_of",
    "verification_seconds",
    "verification_starts",
    "verify_policy",
]

#: Seconds per run and control step in a MuJoCo env stepped in lockstep (Python's step overhead dominates), and
#: per run and RK4 step of the batched analytic model; for the stage's projection.
ENV_STEP_SECONDS = 5e-5
ANALYTIC_STEP_SECONDS = 4e-6


@dataclass(frozen=True)
class Verification(Record):
    """One policy flown from the verification's starts.

    Attributes
    ----------
    label : str
        ``"candidate 3"``, ``"joint LQR"`` or ``"heuristic"``.
    simulator : str
        ``"mujoco"`` (the env id is in ``env_id``) or ``"analytic"``.
    starts : int
        Runs.
    success_rate : float
        Share of runs that stayed inside ``limits`` and ended within the goal tolerances.
    mean_cost : float
        Mean discounted cost over the runs (a run that left is charged for the steps it did not run).
    left_limits : float
        Share of runs that left ``limits``.
    seconds : float
        Wall seconds of the runs.
    env_id : str or None
    """

    label: str
    simulator: str
    starts: int
    success_rate: float
    mean_cost: float
    left_limits: float
    seconds: float
    env_id: str | None = None

    def ranking(self) -> tuple[float, float]:
        """The sort key of the choice: more success first, then less cost."""
        return (-self.success_rate, self.mean_cost)


def simulator_of(system: ControlProblem, choice: str) -> str:
    """``"mujoco"`` when ``choice`` is ``"auto"`` and the system names an env, else ``"analytic"``.

    Raises
    ------
    ValueError
        When the system's env cannot be made (MuJoCo missing or broken), naming the extra to install and the
        way to fly the analytic model instead.
    """
    if choice == "analytic" or system.env_id is None:
        return "analytic"
    env_factory(system, instead="verify on the analytic model (--analytic)")
    return "mujoco"


def verification_starts(system: ControlProblem, count: int, seed: int) -> np.ndarray:
    """The verification's ``count`` starts: uniform in ``state_bounds`` clipped to ``limits``, from the stream
    ``(seed, 2)`` (the screen draws from ``(seed, 1)``, so the two never share starts)."""
    return sample_states(system, count, np.random.default_rng([seed, 2]), "state_bounds")


def verification_seconds(system: ControlProblem, simulator: str, starts: int, seconds: float) -> float:
    """Projected seconds to fly one policy from ``starts`` starts for ``seconds``."""
    if simulator == "mujoco":
        period = _env_period(system)
        return starts * (seconds / period) * ENV_STEP_SECONDS
    return starts * (seconds / system.dt) * ANALYTIC_STEP_SECONDS


def _env_period(system: ControlProblem) -> float:
    """The control period of the system's env (its ``dt``), read from one env; the system's ``dt`` if unknown."""
    try:
        env = env_factory(system)()
    except Exception:  # noqa: BLE001 - only a projection: fall back to the system's dt
        return system.dt
    try:
        return float(env.unwrapped.dt)
    finally:
        env.close()


def verify_policy(
    policy, label: str, system: ControlProblem, simulator: str, starts: np.ndarray, seconds: float
) -> Verification:
    """Fly ``policy`` (batched: ``policy(X (B, n))``) from every start; see :class:`Verification`."""
    t0 = time.perf_counter()
    if simulator == "mujoco":
        runs = rollouts(policy, env_factory(system), starts, system, seconds=seconds)
    else:
        runs = simulate(policy, starts, system, seconds=seconds, record=False)
    left = runs.terminated if runs.left_limits is None else runs.left_limits
    return Verification(
        label,
        simulator,
        len(starts),
        float(np.mean(runs.success)),
        float(np.mean(runs.costs)),
        float(np.mean(left)),
        time.perf_counter() - t0,
        system.env_id if simulator == "mujoco" else None,
    )
