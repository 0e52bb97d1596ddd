"""Cart-pole with a force on the cart and a torque at the pivot (docs/spec.md section 3)."""

from __future__ import annotations

from functools import partial

import numpy as np

from .problem import ControlProblem

__all__ = ["INPUT_NAMES", "PARAMETERS", "STATE_NAMES", "cartpole", "cartpole_dynamics"]

#: Cart mass, pole mass, pole length, gravity.
PARAMETERS = {"mc": 5.0, "mp": 1.0, "l": 0.9, "g": 9.81}

STATE_NAMES = ("x", "dx", "theta", "dtheta")
INPUT_NAMES = ("F", "tau")


def cartpole_dynamics(x, u, mc: float, mp: float, l: float, g: float) -> np.ndarray:  # noqa: E741
    """State derivative of the cart-pole for batches ``x (..., 4)``, ``u (..., 2)``; theta = 0 hangs down."""
    x = np.asarray(x)
    u = np.asarray(u)
    dx, th, dth = x[..., 1], x[..., 2], x[..., 3]
    F, tau = u[..., 0], u[..., 1]
    s, c = np.sin(th), np.cos(th)
    D = mc + mp * s * s
    ddx = (mp * l * dth**2 * s + mp * g * s * c + F - tau * c / l) / D
    ddth = (-mp * l * dth**2 * s * c - (mc + mp) * g * s + tau * (mc / mp + 1) / l - F * c) / (l * D)
    return np.stack(np.broadcast_arrays(dx, ddx, dth, ddth), axis=-1)


def cartpole() -> ControlProblem:
    """The small test system: a cart-pole swung up by a cart force ``F`` and a pivot torque ``tau``.

    Returns
    -------
    ControlProblem
        States ``x, dx, theta, dtheta``; inputs ``F, tau``; goal upright ``theta = pi``.
        ``parameters`` holds ``mc, mp, l, g``.
    """
    p = PARAMETERS
    third = np.pi / 3
    return ControlProblem(
        name="cartpole",
        state_names=STATE_NAMES,
        input_names=INPUT_NAMES,
        dynamics=partial(cartpole_dynamics, **p),
        goal=[0, 0, np.pi, 0],
        u0=[0, 0],
        Q=np.diag([25, 0.02, 25, 0.02]),
        R=np.diag([1e-3, 1e-3]),
        gamma=0.997,
        dt=1e-3,
        limits=[[-1.5, 1.5], [-3, 3], [0, 2 * np.pi], [-3, 3]],
        state_bounds=[[-0.5, 0.5], [-0.5, 0.5], [np.pi - third, np.pi + third], [-0.5, 0.5]],
        lims=[[-9, 9], [-9, 9]],
        num_points=[31, 31, 31, 31],
        num_action_samples=[12, 12],
        max_iter=1000,
        max_policy_iter=100,
        gtol=2e-6,
        parameters=dict(p),
        goal_tolerances={"x": 0.15, "dx": 0.3, "theta": 0.1, "dtheta": 0.3},
        env_id="PolicyDecomp-Cartpole-v0",
        env_kwargs={"control_period": 5e-3},  # one 5 ms RK4 step a control step (the env's RL default is coarser)
    )
