"""Planar biped: a torso on two massless telescopic legs (docs/spec.md section 3)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .problem import ControlProblem

__all__ = ["INPUT_NAMES", "PARAMETERS", "STATE_NAMES", "biped", "biped_dynamics", "left_leg", "BipedDynamics"]

#: Physical parameters: torso mass and inertia, hip-to-COM distance, foot spacing, rest leg length, gravity.
PARAMETERS = {"m": 72.0, "I": 3.0, "d": 0.2, "df": 0.5, "l0": 1.15, "g": 9.81}

STATE_NAMES = ("l_r", "alpha_r", "dx", "dz", "theta", "dtheta")
INPUT_NAMES = ("F_r", "F_l", "tau_r", "tau_l")


def left_leg(l_r, alpha_r, df: float = PARAMETERS["df"]):
    """Length and angle of leg ``l`` (foot at ``(-df, 0)``) from leg ``r``'s polar coordinates.

    Parameters
    ----------
    l_r, alpha_r : array_like
        Length of leg ``r`` and its angle from the +x ground axis (foot at the origin).
    df : float
        Foot spacing.

    Returns
    -------
    l_l, cos_l, sin_l : ndarray
        Length of leg ``l`` and the cosine and sine of ``alpha_l = acos((df + l_r cos a) / l_l)``.
        Computed without ``acos`` so that complex inputs (complex step) keep their derivatives.
    """
    hx = l_r * np.cos(alpha_r) + df
    hz = l_r * np.sin(alpha_r)
    l_l = np.sqrt(hx * hx + hz * hz)
    # acos returns an angle in [0, pi], so sin(alpha_l) = |hz| / l_l.
    sign = np.where(np.real(hz) >= 0, 1.0, -1.0)
    return l_l, hx / l_l, sign * hz / l_l


def biped_dynamics(x, u, m: float, I: float, d: float, df: float, l0: float, g: float) -> np.ndarray:  # noqa: E741
    """State derivative of the biped for batches ``x (..., 6)``, ``u (..., 4)``.

    A leg pushes only while its length is at most ``l0`` (compared on real parts); otherwise its
    axial force and hip torque are multiplied by 0.
    """
    x = np.asarray(x)
    u = np.asarray(u)
    l_r, a, dx, dz, th, dth = (x[..., i] for i in range(6))
    F_r, F_l, tau_r, tau_l = (u[..., i] for i in range(4))
    l_l, ca_l, sa_l = left_leg(l_r, a, df)
    on_r = np.where(np.real(l_r) <= l0, 1.0, 0.0)
    on_l = np.where(np.real(l_l) <= l0, 1.0, 0.0)
    F_r, tau_r = F_r * on_r, tau_r * on_r
    F_l, tau_l = F_l * on_l, tau_l * on_l
    ca, sa = np.cos(a), np.sin(a)
    cth, sth = np.cos(th), np.sin(th)
    Fo_r = tau_r / l_r
    Fo_l = tau_l / l_l
    hx = dx + d * cth * dth
    hz = dz + d * sth * dth
    dl_r = hx * ca + hz * sa
    da = (-hx * sa + hz * ca) / l_r
    ddx = (F_r * ca + Fo_r * sa + F_l * ca_l + Fo_l * sa_l) / m
    ddz = (F_r * sa - Fo_r * ca + F_l * sa_l - Fo_l * ca_l) / m - g
    # cos/sin(alpha - theta) expanded, so no angle alpha_l is needed.
    cos_r, sin_r = ca * cth + sa * sth, sa * cth - ca * sth
    cos_l, sin_l = ca_l * cth + sa_l * sth, sa_l * cth - ca_l * sth
    ddth = (Fo_r * (l_r + d * sin_r) + Fo_l * (l_l + d * sin_l) + d * F_r * cos_r + d * F_l * cos_l) / I
    return np.stack(np.broadcast_arrays(dl_r, da, ddx, ddz, dth, ddth), axis=-1)


@dataclass(frozen=True, eq=False)
class BipedDynamics:
    """``f(x, u)`` of the biped: :func:`biped_dynamics` (numpy, complex-safe) everywhere, and a compiled twin
    (:func:`~decomp_gym.systems.biped_kernel.biped_rates`) that the fused closed-loop runner uses.

    Parameters
    ----------
    m, I, d, df, l0, g
        As in :data:`PARAMETERS`.
    """

    m: float
    I: float  # noqa: E741
    d: float
    df: float
    l0: float
    g: float

    def __call__(self, x, u) -> np.ndarray:
        """State derivatives for batches ``x (..., 6)`` and ``u (..., 4)``."""
        return biped_dynamics(x, u, self.m, self.I, self.d, self.df, self.l0, self.g)

    def compiled(self) -> tuple[str, np.ndarray]:
        """``("biped", params)``: the compiled kernel's name and ``[m, I, d, df, l0, g]``, for
        :mod:`decomp_gym.closedloop.linear`."""
        return "biped", np.array([self.m, self.I, self.d, self.df, self.l0, self.g])


def biped() -> ControlProblem:
    """The biped of the paper, with docs/spec.md section 3's costs, boxes and grids.

    Returns
    -------
    ControlProblem
        States ``l_r, alpha_r, dx, dz, theta, dtheta``; inputs ``F_r, F_l, tau_r, tau_l``.
        The goal stands symmetrically on both legs of length 0.96; ``u0`` is the equal leg force
        that holds the torso's weight. ``parameters`` holds ``m, I, d, df, l0, g``.
    """
    p = PARAMETERS
    half_pi = np.pi / 2
    alpha_goal = half_pi + np.arcsin(p["df"] / (2 * 0.96))
    return ControlProblem(
        name="biped",
        state_names=STATE_NAMES,
        input_names=INPUT_NAMES,
        dynamics=BipedDynamics(**p),
        goal=[0.96, alpha_goal, 0, 0, 0, 0],
        u0=[365.7807799922, 365.7807799922, 0, 0],
        Q=np.diag([350, 700, 1.5, 1.5, 500, 5]),
        R=np.diag([1e-6, 1e-6, 1e-5, 1e-5]),
        gamma=0.999,
        dt=1e-3,
        limits=[[0.85, 1.25], [half_pi, half_pi + 0.6], [-0.3, 0.5], [-0.5, 1], [-np.pi / 8, np.pi / 8], [-2, 2]],
        state_bounds=[[0.95, 1], [half_pi + 0.3, half_pi + 0.4], [-0.1, 0.1], [-0.3, 0.3], [-0.2, 0.2], [-0.2, 0.2]],
        # 3 m g and 0.25 m g, as the spec lists them.
        lims=[[0, 2118.96], [0, 2118.96], [-176.58, 176.58], [-176.58, 176.58]],
        num_points=[13, 13, 14, 19, 14, 21],
        num_action_samples=[5, 5, 5, 5],
        max_iter=1000,
        max_policy_iter=100,
        gtol=2e-6,
        parameters=dict(p),
        # The biped's task is balance: a decomposed policy may come to rest in a stance a few centimetres
        # off the goal (its sub-policies balance each other there), so leg length and angle get 0.05 m, 0.1 rad.
        goal_tolerances={"l_r": 0.05, "alpha_r": 0.1, "dx": 0.1, "dz": 0.1, "theta": 0.1, "dtheta": 0.2},
        env_id="PolicyDecomp-Biped-v0",
        env_kwargs={"control_period": 1e-3},  # the closed loop at the spec's dt (the env's RL default is coarser)
        heuristic="[pi_{F_r, F_l}(l_r, alpha_r, dx, dz), pi_{tau_r, tau_l}(l_r, alpha_r, dx, dz, theta, dtheta, pi_{F_r, F_l})]",
    )
