"""Reference policies for RL users: the joint LQR and any state-feedback policy as an env's callable.

A policy of the project maps the spec's state to the spec's input in physical units (``closedloop.Policy``). An RL
user's env may instead take actions normalised to ``[-1, 1]`` and give ``float32`` observations (the control
envs' ``normalize_actions`` and ``dtype`` options). :class:`EnvPolicy` adapts one to the other, and has SB3's
``predict`` method, so ``stable_baselines3.common.evaluation.evaluate_policy(policy, env)`` runs it:

>>> import gymnasium as gym, decomp_gym
>>> from decomp_gym import policies
>>> env = gym.make("PolicyDecomp-Cartpole-v0", normalize_actions=True)
>>> act = policies.lqr(env)  # the spec's joint LQR gain, actions in [-1, 1] like the env's
>>> obs, _ = env.reset(seed=0)
>>> obs, reward, terminated, truncated, info = env.step(act(obs))

:func:`lqr` gives the spec's continuous-time gain (designed for the system's ``dt``), or with ``control_period=h``
the LQR of the same linearisation and cost for a zero-order hold of ``h`` (exact discretisation), which stays
stable at the coarse periods RL trains at, where the continuous gain of the biped and the manipulator does not.
``DecomposedPolicy.as_callable`` wraps a DP policy the same way. This module never imports the envs: an env
is read through ``env.unwrapped`` (``problem``, ``normalize_actions``) and ``env.action_space.dtype``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .closedloop.policies import LinearPolicy, lqr_policy
from .systems.problem import ControlProblem
from .systems.registry import available_systems, get_system

__all__ = ["EnvPolicy", "for_env", "input_to_unit", "lqr", "sampled_lqr_gain", "unit_to_input"]


# ---- the normalised action map ------------------------------------------------------------------------


def unit_to_input(a, lims, u0) -> np.ndarray:
    """The spec's input for a normalised action ``a`` in ``[-1, 1]``: ``0`` is ``u0``, ``-1`` and ``1`` the bounds.

    Piecewise linear per input, ``u = u0 + a (hi - u0)`` for ``a >= 0`` and ``u0 + a (u0 - lo)`` below, so
    the middle of the action box is the equilibrium input on every robot (on the biped the middle of
    ``lims`` is not ``u0``: an affine rescaling would push it off the ground at action 0). Where ``u0`` is
    the middle of ``lims`` (the manipulator, the quadcopter, the cart-pole) it is the affine map.

    Parameters
    ----------
    a : array, shape (..., m)
        Normalised actions; values outside ``[-1, 1]`` extrapolate (the envs clip first).
    lims : array, shape (m, 2)
        Input bounds.
    u0 : array, shape (m,)
        Equilibrium input, inside ``lims``.
    """
    a = np.asarray(a, dtype=np.float64)
    lims = np.asarray(lims, dtype=np.float64)
    u0 = np.asarray(u0, dtype=np.float64)
    return u0 + np.where(a >= 0.0, a * (lims[:, 1] - u0), a * (u0 - lims[:, 0]))


def input_to_unit(u, lims, u0) -> np.ndarray:
    """The inverse of :func:`unit_to_input` on ``lims``: a normalised action in ``[-1, 1]`` for the input ``u``.

    ``u`` is clipped to ``lims`` first. An input whose ``u0`` sits on a bound maps that side to 0.
    """
    lims = np.asarray(lims, dtype=np.float64)
    u0 = np.asarray(u0, dtype=np.float64)
    u = np.clip(np.asarray(u, dtype=np.float64), lims[:, 0], lims[:, 1])
    up, down = lims[:, 1] - u0, u0 - lims[:, 0]
    d = u - u0
    with np.errstate(divide="ignore", invalid="ignore"):
        a = np.where(d >= 0.0, d / np.where(up > 0, up, 1.0), d / np.where(down > 0, down, 1.0))
    return np.clip(a, -1.0, 1.0)


# ---- a policy as an env's callable --------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class EnvPolicy:
    """A state-feedback policy as an env's callable: observation -> action of the env's action space.

    Attributes
    ----------
    policy : callable
        ``policy(x (..., n)) -> u (..., m)``: the spec's state to the spec's input in physical units.
    system : ControlProblem
        Names, ``lims`` and ``u0`` of the inputs.
    normalized : bool
        Return actions normalised to ``[-1, 1]`` (:func:`input_to_unit`), as an env made with
        ``normalize_actions=True`` takes them; else inputs in physical units, clipped to ``lims``.
    dtype : numpy dtype
        dtype of the returned actions (``float32`` for an env made with ``dtype="float32"``).
    """

    policy: Callable[[np.ndarray], np.ndarray]
    system: ControlProblem
    normalized: bool = False
    dtype: np.dtype = np.dtype(np.float64)

    def __post_init__(self) -> None:
        if not callable(self.policy):
            raise TypeError(f"policy must be callable, got {type(self.policy).__name__}")
        if not isinstance(self.system, ControlProblem):
            raise TypeError(f"system must be a ControlProblem, got {type(self.system).__name__}")
        if not isinstance(self.normalized, (bool, np.bool_)):
            raise TypeError(f"normalized must be a bool, got {self.normalized!r}")
        dtype = np.dtype(self.dtype)
        if dtype not in (np.dtype(np.float64), np.dtype(np.float32)):
            raise ValueError(f"dtype must be float64 or float32, got {self.dtype!r}")
        object.__setattr__(self, "dtype", dtype)

    def __call__(self, observation) -> np.ndarray:
        """The action for one observation ``(n,)`` or a batch ``(k, n)`` (SB3's vectorised envs).

        Raises
        ------
        ValueError
            If the observation's last dimension is not the system's ``n``.
        """
        x = np.asarray(observation, dtype=np.float64)
        if x.shape[-1:] != (self.system.n,):
            raise ValueError(f"observations must have last dimension n={self.system.n}, got shape {x.shape}")
        lims = self.system.lims
        u = np.clip(np.asarray(self.policy(x), dtype=np.float64), lims[:, 0], lims[:, 1])
        if self.normalized:
            u = input_to_unit(u, lims, self.system.u0)
        return u.astype(self.dtype)

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        """SB3's policy interface: ``(actions, state)``, so ``evaluate_policy(self, env)`` works.

        The policy is deterministic and has no recurrent state; ``state``, ``episode_start`` and
        ``deterministic`` are accepted and ignored.
        """
        return self(observation), state


def for_env(policy: Callable[[np.ndarray], np.ndarray], env=None, *, system=None, normalized=None, dtype=None):
    """Wrap ``policy`` (the spec's state -> physical input) as an :class:`EnvPolicy` for ``env``'s spaces.

    Parameters
    ----------
    policy : callable
        ``policy(x (..., n)) -> u (..., m)``, e.g. a :class:`~decomp_gym.closedloop.LinearPolicy` or a
        :class:`~decomp_gym.synthesis.DecomposedPolicy`.
    env : gymnasium.Env, optional
        A control env: its ``unwrapped.problem`` is the system, its ``unwrapped.normalize_actions`` and its
        action space's dtype give the defaults of ``normalized`` and ``dtype``.
    system : ControlProblem, optional
        The system, when no env is given (else ``policy.system``).
    normalized, dtype : optional
        Override the env's choices (defaults without an env: False, ``float64``).

    Raises
    ------
    TypeError
        If no system can be found, or ``env`` is not a control env.
    ValueError
        If the env's system is not the policy's (different state or input names).
    """
    if env is not None:
        base = getattr(env, "unwrapped", env)
        env_system = getattr(base, "problem", None)
        if not isinstance(env_system, ControlProblem):
            raise TypeError(f"env must be a control env with a ControlProblem as .unwrapped.problem, got {env!r}")
        system = env_system if system is None else system
        if normalized is None:
            normalized = bool(getattr(base, "normalize_actions", False))
        if dtype is None:
            dtype = getattr(getattr(env, "action_space", None), "dtype", np.float64)
    if system is None:
        system = getattr(policy, "system", None)
    if not isinstance(system, ControlProblem):
        raise TypeError("no system: pass env= or system=, or a policy with a .system")
    own = getattr(policy, "system", None)
    if isinstance(own, ControlProblem) and (own.state_names, own.input_names) != (
        system.state_names,
        system.input_names,
    ):
        raise ValueError(
            f"the policy is for {own.name} (states {list(own.state_names)}), the env for {system.name} "
            f"(states {list(system.state_names)})"
        )
    return EnvPolicy(policy, system, bool(normalized) if normalized is not None else False, dtype or np.float64)


# ---- the joint LQR --------------------------------------------------------------------------------------


def _system_for(target) -> ControlProblem:
    """The ControlProblem of a system, a system name, an env id or a control env."""
    if isinstance(target, ControlProblem):
        return target
    if isinstance(target, str):
        if target in available_systems():
            return get_system(target)
        bare = target.split(":")[-1]  # "decomp_gym:PolicyDecomp-Cartpole-v0" names the same env
        for name in available_systems():
            try:
                system = get_system(name)
            except Exception:  # noqa: BLE001 - a user system that cannot be built names no env here
                continue
            if system.env_id is not None and bare == system.env_id.split(":")[-1]:
                return system
        raise ValueError(f"{target!r} is neither a system ({available_systems()}) nor the env id of one")
    system = getattr(getattr(target, "unwrapped", target), "problem", None)
    if isinstance(system, ControlProblem):
        return system
    raise TypeError(
        f"expected a ControlProblem, a system name, an env id or a control env, got {type(target).__name__}"
    )


def sampled_lqr_gain(system: ControlProblem, control_period: float) -> np.ndarray:
    """The LQR gain ``K (m, n)`` for a zero-order hold of ``control_period`` on the linearised system.

    The exact discretisation of docs/spec.md section 2's problem (Jacobians ``A, B`` at ``(x_d, u0)``, cost
    ``integral e^(-lambda t) c dt`` with ``lambda = (1 - gamma) / dt``): over one hold ``h`` the state moves
    by ``expm`` of ``[[A, B], [0, 0]] h`` and the discounted cost of the hold is the quadratic form of
    Van Loan's integral in ``(x, u)``, cross terms included; the discrete Riccati equation with discount
    ``e^(-lambda h)`` gives ``K``. As ``h -> 0`` it tends to the spec's continuous gain.

    Raises
    ------
    ValueError
        If ``control_period`` is not a positive finite number of seconds, or the Riccati equation has no
        stabilising solution.
    """
    from scipy.linalg import expm, solve_discrete_are

    if isinstance(control_period, bool) or not isinstance(control_period, (int, float, np.integer, np.floating)):
        raise ValueError(f"control_period must be a positive number of seconds, got {control_period!r}")
    h = float(control_period)
    if not (np.isfinite(h) and h > 0):
        raise ValueError(f"control_period must be a positive finite number of seconds, got {control_period!r}")
    A, B = system.jacobians()
    n, m = system.n, system.m
    F = np.zeros((n + m, n + m))
    F[:n, :n], F[:n, n:] = A, B
    W = np.zeros((n + m, n + m))
    W[:n, :n], W[n:, n:] = system.Q, system.R
    shifted = F - 0.5 * system.lam * np.eye(n + m)
    # Van Loan: expm([[-F~', W], [0, F~]] h) = [[., G12], [0, G22]]; int_0^h e^(F~'t) W e^(F~ t) dt = G22' G12
    block = np.zeros((2 * (n + m), 2 * (n + m)))
    block[: n + m, : n + m], block[: n + m, n + m :], block[n + m :, n + m :] = -shifted.T, W, shifted
    G = expm(block * h)
    M = G[n + m :, n + m :].T @ G[: n + m, n + m :]
    M = 0.5 * (M + M.T)
    Phi = expm(F * h)
    root = np.sqrt(np.exp(-system.lam * h))  # the discount per hold, split over the two factors of x'Px
    Ad, Bd = root * Phi[:n, :n], root * Phi[:n, n:]
    try:
        P = solve_discrete_are(Ad, Bd, M[:n, :n], M[n:, n:], s=M[:n, n:])
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ValueError(f"no stabilising sampled-data LQR for {system.name} at a hold of {h:g} s: {exc}") from exc
    return np.linalg.solve(M[n:, n:] + Bd.T @ P @ Bd, Bd.T @ P @ Ad + M[:n, n:].T)


def lqr(target, *, control_period: float | None = None, normalized: bool | None = None, dtype=None) -> EnvPolicy:
    """The joint LQR policy ``u = clip(u0 - K (x - x_d), lims)`` as an env's callable.

    Parameters
    ----------
    target : ControlProblem, str or gymnasium.Env
        A system, a system name (``"quadcopter"``), an env id (``"PolicyDecomp-Quadcopter-v0"``) or a control
        env; an env also sets the defaults of ``normalized`` and ``dtype`` (see :func:`for_env`).
    control_period : float, optional
        None: the spec's continuous-time gain (:func:`decomp_gym.closedloop.lqr_policy`, the project's joint LQR,
        designed for the system's ``dt``). A period ``h`` in seconds: the LQR for a zero-order hold of ``h``
        (:func:`sampled_lqr_gain`); pass the env's ``env.unwrapped.dt`` when it holds each action longer
        than the system's ``dt``.
    normalized : bool, optional
        Actions in ``[-1, 1]`` (:func:`input_to_unit`) rather than physical units.
    dtype : optional
        dtype of the actions.

    Returns
    -------
    EnvPolicy
        Its ``policy`` is the :class:`~decomp_gym.closedloop.LinearPolicy` (gain ``policy.K``).
    """
    system = _system_for(target)
    env = None if isinstance(target, (ControlProblem, str)) else target
    if control_period is None:
        linear = lqr_policy(system)
    else:
        K = sampled_lqr_gain(system, control_period)
        linear = LinearPolicy(K, system.goal.copy(), system.u0.copy(), system.lims.copy())
    return for_env(linear, env, system=system, normalized=normalized, dtype=dtype)
