"""Closed-loop evaluation of policies: rollouts, costs, success and basins of attraction.

Two simulators, one interface:

- :func:`rollout` runs a policy in a Gymnasium env handed in (an env or an env factory). It knows only
  Gymnasium's API: ``reset(options={"state": x})`` starts at a state, observations are the system's
  state vector, actions are inputs in physical units, ``env.unwrapped.dt`` is the control period and
  ``terminated`` means the state left the allowed region.
- :func:`rollouts` runs many starts in such envs side by side, one env per start, calling the policy once per
  step on all of them (the same runs as :func:`rollout`, a batched table look-up).
- :func:`env_factory` makes the env a system's closed loop runs in (its registered control env at the DP's
  control period), or says to run the analytic model.
- :func:`simulate` runs the analytic model ``ControlProblem.f`` with RK4 on a batch of initial
  states at once (the same step as the DP, without its clipping), which makes basins cheap and
  shows the DP against the model it was solved on.

Cost
----
Both recompute the discounted cost from the recorded states and actions: with control period ``h``
and ``t_k = k h``, ``cost = sum_k gamma^(t_k / dt) c(x_k, u_k) h``, where ``dt`` and ``gamma`` are the
system's. With ``h = dt`` this is the DP's own objective, and the discounted sum of the control envs'
``info["cost"]`` when they run one physics step a control step (``system.env_kwargs``).

Success
-------
A run succeeds when it is not terminated (it stayed inside ``limits``) and its final state is within
the goal tolerance, ``|x_T - x_d| <= tol`` for every state. Each system carries its
tolerances (``ControlProblem.goal_tolerances``); :func:`goal_tolerance` resolves them and takes overrides.
"""

from ..plots import plot_basin, plot_trajectories
from .analytic import BatchRollout, Trajectory, simulate, simulate_one
from .basins import Basin, BasinInterrupted, basin, basin_slice, sample_states
from .compare import ValueComparison, compare_values
from .env_batch import rollouts
from .env_rollout import describe_env, rollout
from .policies import DEFAULT_TOLERANCE, SECONDS, LinearPolicy, Policy, goal_tolerance, lqr_policy
from .system_env import env_factory

__all__ = [
    "DEFAULT_TOLERANCE",
    "SECONDS",
    "Basin",
    "BasinInterrupted",
    "BatchRollout",
    "LinearPolicy",
    "Policy",
    "Trajectory",
    "ValueComparison",
    "basin",
    "basin_slice",
    "compare_values",
    "describe_env",
    "env_factory",
    "goal_tolerance",
    "lqr_policy",
    "plot_basin",
    "plot_trajectories",
    "rollout",
    "rollouts",
    "sample_states",
    "simulate",
    "simulate_one",
]
