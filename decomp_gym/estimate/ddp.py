"""The DDP estimate ``err_ddp`` (docs/spec.md section 7): box-constrained iLQR, joint and child-first over the tree.

The problem
-----------
Discrete time with step ``h``, ``N = seconds / h`` steps, the classic RK4 step of ``f`` with the input
held over the step,
and the discounted cost ``sum_k h gamma^(k h / dt) c(x_k, u_k)`` with no terminal term (the same sum
as :func:`~decomp_gym.closedloop.simulate`'s, on the coarser step). Inputs stay in ``lims``.
By default ``h`` is the largest whole multiple of the system's ``dt`` that is at most :data:`STEP`
(20 ms) and resolves the joint LQR's fastest closed-loop pole, ``h |lambda_max(A - B K*)| <= 1``
(held inputs over a longer step change the closed loop the DDP is seeded with): the quadcopter
gets 7.75 ms (31 dt), the manipulator, whose fastest pole is 1990 rad/s, its own 1 ms.

The solver
----------
iLQR (Gauss-Newton DDP) whose backward pass solves, per step, the box QP
``min 1/2 du' Q_uu du + Q_u' du`` over ``lims - u_bar`` by projected Newton (Tassa, Mansard & Todorov
2014, "Control-limited differential dynamic programming"): the feedback gain acts on the free
inputs only. Levenberg-Marquardt regularisation of ``Q_uu``, a backtracking line search on the
true cost, per start. The dynamics' Jacobians are central differences of the RK4 step (so any
``ControlProblem`` works, and compiled dynamics are used where they exist); the cost's derivatives
are exact.

Joint and decomposed
--------------------
- Joint: every input over all states, seeded with the joint LQR rollout; its cost is ``J*(x0)``.
- Decomposed, child-first: node ``v`` optimises its inputs ``U_v`` over ``X^_v`` (the other states held
  at the goal, their rates zeroed; the start projected the same way), the inputs outside its subtree
  are 0, its descendants' inputs come from their local policies ``clip(u_bar_t + K_t (x - x_bar_t), lims)``
  from the same start, and its cost counts the states ``X^_v`` and the subtree's inputs. It is seeded
  with its own LQR gain (the rows ``U_v`` of ``K_delta``).
- A node's subsystem is the DP's (docs/spec.md section 4) in one more respect: every new state is clipped to
  ``limits``. The DP's policies are optimal for that model, in which ``limits`` is a wall that stops a
  rate at its bound for free; a policy that leans on the wall fails on the real system, which has
  none. Solving the nodes on the same model lets the final forward pass see that failure
  (``subsystem_limits=False`` solves them unclipped, as the joint problem always is).
- A node's local policy, as its ancestors and the final pass use it, is *stationary*, a function of
  its subsystem's states only, as a DP table is: the affine law ``u_bar_j + K_j (x - x_bar_j)`` of
  the point ``j`` of its start's trajectory nearest ``x`` in ``X^_v`` (distances in units of the width
  of ``limits``). Indexed by time instead (``stationary=False``), it would replay the subsystem's
  trajectory whatever the rest of the system does.
- Then one forward pass on the full system (never clipped), every input from its node's local policy, gives
  ``J_delta(x0)``; ``err_ddp = (mean J_delta - mean J*) / mean J*``.

Clamped inputs
--------------
Where the box QP holds an input at a bound, the solver's gain for it is zero (Tassa et al.): near the
trajectory the input stays at the bound whatever the state. As a *policy* that is open loop: on the
biped (4 starts x 2 s), the left leg's force ``F_l`` of the node ``pi_{F_l}(alpha_r, dx)`` sits at 0 at
the start of its trajectory with no feedback, the full system drifts to ``dx = -0.26`` (outside that
node's tube), the law there still says 0, and the run diverges (``l_r`` reaches 11 m; cost 2,831 against 1.44 for the joint
DDP and 1.53 for the same tree's clipped LQR gain from that start). That one start put ``err_ddp`` of
every biped tree but the heuristic at 369-375. So a node's local law keeps, for a clamped input, the
row of the unconstrained Newton gain ``-Q_uu^-1 Q_ux`` (then clips to ``lims`` as every law does): on
the trajectory it is still at the bound, and off it it pulls back where the bound stops binding, as a
DP table's policy does (``clamped_feedback=False`` gives the solver's zero gain). The solver's own
line search keeps Tassa's gain.

Defaults
--------
The defaults of docs/spec.md section 7, 16 starts x 4 s (at most 50 iLQR iterations per problem), hold where the 4 s
horizon takes at most :data:`LONG_HORIZON_STEPS` (1,000) DDP steps. The work of an iteration grows with the
steps (every forward pass is a loop over them), and a step finer than 4 ms, which a fast pole forces, makes
those defaults cost tens of minutes a tree: the manipulator (1 ms, 4,000 steps) and the biped (2 ms, 2,000
steps). There the defaults are :data:`LIGHT`: 4 starts x 2 s, at most 10 iterations (the settings the
project's rank correlations of ``err_ddp`` were measured with), a small fraction of the work.
:func:`default_settings` states which apply; ``benchmarks/ddp_defaults.py`` compares the two on a system's
trees, and :func:`projected_seconds` projects a call from :data:`DDP_TIME_MODEL`. Where the dynamics have a
compiled twin, every RK4 step of the forward passes and of the Jacobians' differences is one compiled call
(:func:`~decomp_gym.synthesis.dynamics.rk4_step_compiled`, the same numbers as the numpy step).

Starts the joint solve fails
----------------------------
A start from which the joint DDP fails (its cost is not finite or its final state is outside
``limits``) has no optimum to compare with, and one such start can dominate both means. Such starts
are left out of both means, for every tree alike, and counted (``DdpEstimate.dropped_starts``); when
the joint DDP fails from every start, no estimate is defined (ValueError). The goal tolerance would be
the wrong test: with no terminal cost, the end of the horizon is cheap, and on the quadcopter the
joint DDP (4 s, 10 iterations) reaches the goal from 4 of 4 starts and then lets the yaw drift out of
its tolerance (``dpsi`` 1 rad/s) in the last 0.4-1.2 s from 2 of them. (The success rates, here as
before, are final states within the goal tolerance, so they share that end effect.)
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np

from ..closedloop.policies import SECONDS
from ..systems.problem import ControlProblem
from ..tree import InputTree
from .closed_loop import draw_starts, json_figures
from .lqr import decomposed_gain, reference

__all__ = [
    "DDP_TIME_MODEL",
    "LIGHT",
    "LONG_HORIZON_STEPS",
    "MAX_ITER",
    "STEP",
    "DdpEstimate",
    "default_settings",
    "default_step",
    "LocalPolicy",
    "box_qp",
    "ddp_estimates",
    "projected_seconds",
    "solve_ddp",
    "STARTS",
]

#: The DDP's step in seconds (rounded to a whole multiple of the system's ``dt``).
STEP = 0.02
#: Default number of starts (DDP is far costlier per start than the closed-loop estimate).
STARTS = 16
#: Default iLQR iterations per problem.
MAX_ITER = 50
#: Above this many DDP steps in a 4 s horizon the defaults are :data:`LIGHT` (module docstring, "Defaults").
LONG_HORIZON_STEPS = 1000
#: The defaults where a 4 s horizon takes more than :data:`LONG_HORIZON_STEPS` steps.
LIGHT = {"starts": 4, "seconds": 2.0, "max_iter": 10}

DDP_TIME_MODEL = {"c_step": 3.4e-4, "c_start_step": 4.8e-4, "iterations": 20}
"""Seconds of :func:`ddp_estimates`, for :func:`projected_seconds`: every problem (the joint one, each node of
each tree) runs ``min(max_iter, iterations)`` iLQR iterations of ``N`` steps, each step of an iteration (its
backward pass, its line search's forward passes) costing ``c_step + c_start_step * S`` for ``S`` starts; each
tree's final pass counts as one more iteration. Fitted with ``benchmarks/ddp_defaults.py --compare manipulator``
(the light defaults and the spec's on the same trees): a budget, not a promise, as the iterations a problem needs
vary from 2 to the cap."""


@dataclass(frozen=True, eq=False)
class LocalPolicy:
    """A node's (or the joint problem's) local policies, one per start.

    Attributes
    ----------
    inputs : tuple of int
        The inputs the policy sets.
    x_bar : ndarray, shape (S, N+1, n)
    u_bar : ndarray, shape (S, N, len(inputs))
    K : ndarray, shape (S, N, len(inputs), n)
    cost : ndarray, shape (S,)
        Cost of the optimised trajectory on the problem it was solved on.
    iterations : int
    states : tuple of int or None
        With states, the policy is *stationary*: at any time it applies the affine law
        ``u_bar_j + K_j (x - x_bar_j)`` of the point ``j`` of its start's trajectory nearest ``x`` in
        these states (distances scaled by ``scale``), so it is a function of those states alone, as a
        DP table is. Without, it is time-indexed: step ``k`` applies the law of point ``k``.
    scale : ndarray, shape (n,), optional
        Per-state weights of the distance (one over the width of ``limits``).
    """

    inputs: tuple[int, ...]
    x_bar: np.ndarray
    u_bar: np.ndarray
    K: np.ndarray
    cost: np.ndarray
    iterations: int
    states: tuple[int, ...] | None = None
    scale: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.states is not None:
            idx = list(self.states)
            library = self.x_bar[:, :-1][:, :, idx] * self.scale[idx]
            object.__setattr__(self, "_library", np.ascontiguousarray(library))

    def index(self, k: int, x: np.ndarray) -> np.ndarray:
        """The trajectory point ``(S,)`` whose law applies at step ``k`` in states ``x (S, n)``."""
        if self.states is None:
            return np.full(len(x), k)
        here = x[:, list(self.states)] * self.scale[list(self.states)]
        gap = self._library - here[:, None, :]
        return np.argmin(np.einsum("sti,sti->st", gap, gap), axis=1)

    def __call__(self, k: int, x: np.ndarray, lims: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(u, free, K)`` at step ``k`` for states ``x (S, n)``: the clipped input, where it is not
        clipped, and the gain ``d u / d x`` that applies there (before clipping)."""
        j, rows = self.index(k, x), np.arange(len(x))
        K = self.K[rows, j]
        raw = self.u_bar[rows, j] + np.einsum("sjn,sn->sj", K, x - self.x_bar[rows, j])
        lo, hi = lims[list(self.inputs), 0], lims[list(self.inputs), 1]
        return np.clip(raw, lo, hi), (raw > lo) & (raw < hi), K


@dataclass(frozen=True)
class DdpEstimate:
    """The DDP estimate of one tree.

    Attributes
    ----------
    err_ddp : float
        ``(mean J_delta - mean J*) / mean J*``; ``inf`` when the tree has no LQR gain to seed it.
    cost, joint_cost : float
        ``mean J_delta`` and ``mean J*`` over the starts kept.
    success_rate : float
        Share of final forward passes that end within the goal tolerance.
    status : str
        ``"ok"``, ``"diverged"`` (a forward pass was not finite) or ``"no gain"``.
    reason : str or None
    dropped_starts : int
        Starts left out of both means because the joint DDP failed from them (module docstring, "Starts
        the joint solve fails"); the same for every tree of one call.
    """

    err_ddp: float
    cost: float
    joint_cost: float
    success_rate: float
    status: str = "ok"
    reason: str | None = None
    dropped_starts: int = 0

    @property
    def value(self) -> float:
        """The estimate (``err_ddp``), for the filter."""
        return self.err_ddp

    def as_dict(self) -> dict:
        """JSON-ready figures; non-finite values as the strings ``"inf"``, ``"-inf"`` and ``"nan"``."""
        return json_figures(self)


# ---- the box QP ------------------------------------------------------------------------------------


def box_qp(H, g, lo, hi, x0=None, iterations: int = 30, tol: float = 1e-12):
    """Batched ``min 1/2 x' H x + g' x`` subject to ``lo <= x <= hi``, by projected Newton.

    Parameters
    ----------
    H : array (B, k, k), symmetric positive definite
    g, lo, hi : arrays (B, k)
    x0 : array (B, k), optional
        Warm start (clipped into the box); 0 clipped by default.

    Returns
    -------
    x : ndarray (B, k)
    free : ndarray of bool (B, k)
        Coordinates not held at a bound by a gradient pointing out of the box.
    """
    H, g = np.asarray(H, dtype=float), np.asarray(g, dtype=float)
    x = np.clip(np.zeros_like(g) if x0 is None else np.asarray(x0, dtype=float), lo, hi)
    eye = np.eye(g.shape[-1])

    def value(z):
        return 0.5 * np.einsum("bi,bij,bj->b", z, H, z) + np.einsum("bi,bi->b", g, z)

    free = np.ones(g.shape, dtype=bool)
    for _ in range(iterations):
        grad = g + np.einsum("bij,bj->bi", H, x)
        free = ~(((x <= lo) & (grad > 0)) | ((x >= hi) & (grad < 0)))
        gf = np.where(free, grad, 0.0)
        if np.all(np.abs(gf) <= tol * (1 + np.abs(g))):
            break
        both = free[:, :, None] & free[:, None, :]
        Hf = np.where(both, H, eye)
        step = -np.linalg.solve(Hf, gf[..., None])[..., 0]
        f0 = value(x)
        alpha = np.ones(len(x))
        new = x
        for _ in range(30):
            new = np.clip(x + alpha[:, None] * step, lo, hi)
            ok = value(new) <= f0 + 1e-4 * alpha * np.einsum("bi,bi->b", gf, step)
            if np.all(ok):
                break
            alpha = np.where(ok, alpha, 0.5 * alpha)
        ok = value(new) <= f0
        x = np.where(ok[:, None], new, x)
    grad = g + np.einsum("bij,bj->bi", H, x)
    free = ~(((x <= lo) & (grad > 0)) | ((x >= hi) & (grad < 0)))
    return x, free


# ---- one problem: the joint one or a node's --------------------------------------------------------


@dataclass(frozen=True, eq=False)
class _Problem:
    system: ControlProblem
    h: float
    steps: int
    weights: np.ndarray  # (N,) h gamma^(k h / dt)
    free: np.ndarray  # (n,) bool: the states that move
    inputs: tuple[int, ...]  # optimised
    Q: np.ndarray  # (n, n), zero outside the moving states
    R: np.ndarray  # (m, m), zero outside the subtree's inputs
    fixed: tuple[LocalPolicy, ...]  # the descendants'
    limits: np.ndarray | None = None  # clip every new state to this box (a node's subsystem, as the DP's)

    def inputs_at(self, k: int, x: np.ndarray, own: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """All inputs ``(S, m)`` and ``D = d u / d x`` ``(S, m, n)`` (the descendants' unclipped gains)."""
        S, (m, n) = len(x), (self.system.m, self.system.n)
        u = np.zeros((S, m))
        D = np.zeros((S, m, n))
        for policy in self.fixed:
            idx = list(policy.inputs)
            u[:, idx], unclipped, gain = policy(k, x, self.system.lims)
            D[:, idx] = gain * unclipped[..., None]
        u[:, list(self.inputs)] = own
        return u, D

    def stage(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        e, du = x - self.system.goal, u - self.system.u0
        return np.einsum("si,ij,sj->s", e, self.Q, e) + np.einsum("si,ij,sj->s", du, self.R, du)

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        from ..synthesis.dynamics import rk4_step, rk4_step_compiled

        free = None if self.free.all() else self.free
        fast = rk4_step_compiled(self.system, x, u, self.h, limits=self.limits, free=free)
        return rk4_step(self.system.f, x, u, self.h, limits=self.limits, free=free) if fast is None else fast

    def forward(self, x0: np.ndarray, control) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Roll ``control(k, x) -> own inputs`` out: states, own inputs, all inputs, ``D``, costs."""
        S, N, n = len(x0), self.steps, self.system.n
        X = np.empty((S, N + 1, n))
        X[:, 0] = x0
        own = np.empty((S, N, len(self.inputs)))
        U = np.empty((S, N, self.system.m))
        D = np.empty((S, N, self.system.m, n))
        cost = np.zeros(S)
        for k in range(N):
            own[:, k] = control(k, X[:, k])
            U[:, k], D[:, k] = self.inputs_at(k, X[:, k], own[:, k])
            cost += self.weights[k] * self.stage(X[:, k], U[:, k])
            X[:, k + 1] = self.step(X[:, k], U[:, k])
        return X, own, U, D, cost

    def jacobians(self, X: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Central differences of the RK4 step at ``(X (P, n), U (P, m))``: ``F_x (P, n, n)``, ``F_u (P, n, m)``."""
        P, n, m = len(X), self.system.n, self.system.m
        ex = 1e-6 * (1 + np.abs(X))
        eu = 1e-6 * (1 + np.abs(U))
        eyes_x, eyes_u = np.eye(n), np.eye(m)
        xs = np.concatenate(
            [
                X[:, None] + ex[:, None] * eyes_x,
                X[:, None] - ex[:, None] * eyes_x,
                np.repeat(X[:, None], 2 * m, axis=1),
            ],
            axis=1,
        )
        us = np.concatenate(
            [
                np.repeat(U[:, None], 2 * n, axis=1),
                U[:, None] + eu[:, None] * eyes_u,
                U[:, None] - eu[:, None] * eyes_u,
            ],
            axis=1,
        )
        out = self.step(xs.reshape(-1, n), us.reshape(-1, m)).reshape(P, 2 * (n + m), n)
        Fx = ((out[:, :n] - out[:, n : 2 * n]) / (2 * ex[:, :, None])).transpose(0, 2, 1)
        Fu = ((out[:, 2 * n : 2 * n + m] - out[:, 2 * n + m :]) / (2 * eu[:, :, None])).transpose(0, 2, 1)
        return Fx, Fu


def _backward(prob: _Problem, X, own, U, D, mu):
    """One backward pass with box QPs; ``(k_ff, K, K_policy, expected decrease, ok per start)``.

    ``K`` is the solver's gain (Tassa et al.: zero rows for the inputs the box QP holds at a bound);
    ``K_policy`` is the local law's (:class:`LocalPolicy`): the same rows for the free inputs, and for a
    clamped input the row of the unconstrained Newton gain ``-Q_uu^-1 Q_ux``.
    """
    system = prob.system
    S, N, n = X.shape[0], prob.steps, system.n
    idx = list(prob.inputs)
    kv = len(idx)
    with np.errstate(all="ignore"):
        Fx, Fu = prob.jacobians(X[:, :N].reshape(-1, n), U.reshape(-1, system.m))
    Fx, Fu = Fx.reshape(S, N, n, n), Fu.reshape(S, N, n, system.m)
    # a start whose trajectory touches where f is not finite gets no step (as a failed backward pass)
    finite = np.isfinite(Fx).all(axis=(1, 2, 3)) & np.isfinite(Fu).all(axis=(1, 2, 3))
    if not finite.all():
        Fx, Fu = np.where(finite[:, None, None, None], Fx, 0.0), np.where(finite[:, None, None, None], Fu, 0.0)
    A = Fx + np.einsum("sknm,skmj->sknj", Fu, D)
    B = Fu[..., idx]
    E = np.zeros((system.m, kv))
    E[idx, np.arange(kv)] = 1.0
    RD = np.einsum("ij,skjn->skin", prob.R, D)
    e, du = X[:, :N] - system.goal, U - system.u0
    Rdu = du @ prob.R
    w = prob.weights[None, :, None]
    lx = 2 * w * (e @ prob.Q + np.einsum("skmn,skm->skn", D, Rdu))
    lu = 2 * w * Rdu[..., idx]
    lxx = 2 * w[..., None] * (prob.Q + np.einsum("skmn,skmj->sknj", D, RD))
    luu = 2 * prob.weights[:, None, None] * (E.T @ prob.R @ E)
    lux = 2 * w[..., None] * RD[:, :, idx]
    lo, hi = system.lims[idx, 0], system.lims[idx, 1]
    k_ff = np.zeros((S, N, kv))
    K = np.zeros((S, N, kv, n))
    K_policy = np.zeros((S, N, kv, n))
    Vx, Vxx = np.zeros((S, n)), np.zeros((S, n, n))
    decrease = np.zeros(S)
    ok = finite.copy()
    moving = prob.free.astype(float)
    for k in range(N - 1, -1, -1):
        Ak, Bk = A[:, k], B[:, k]
        Qx = lx[:, k] + np.einsum("sni,sn->si", Ak, Vx)
        Qu = lu[:, k] + np.einsum("snj,sn->sj", Bk, Vx)
        Qxx = lxx[:, k] + np.einsum("sni,snj->sij", Ak, np.einsum("snm,smj->snj", Vxx, Ak))
        VB = np.einsum("snm,smj->snj", Vxx, Bk)
        Quu = luu[k] + np.einsum("sni,snj->sij", Bk, VB) + mu[:, None, None] * np.eye(kv)
        Qux = lux[:, k] + np.einsum("sni,snj->sij", VB, Ak)
        pd = np.all(np.linalg.eigvalsh(0.5 * (Quu + Quu.transpose(0, 2, 1))) > 0, axis=-1)
        ok &= pd
        Quu = np.where(pd[:, None, None], Quu, np.eye(kv))
        ubar = own[:, k]
        step, free = box_qp(Quu, Qu, lo - ubar, hi - ubar, x0=k_ff[:, min(k + 1, N - 1)])
        both = free[:, :, None] & free[:, None, :]
        Hf = np.where(both, Quu, np.eye(kv))
        gain = -np.linalg.solve(Hf, np.where(free[..., None], Qux, 0.0))
        gain *= moving
        k_ff[:, k], K[:, k] = step, gain
        # a clamped input keeps the unconstrained Newton gain in the policy (its law is clipped to lims anyway)
        newton = -np.linalg.solve(Quu, Qux) * moving
        K_policy[:, k] = np.where(free[..., None], gain, newton)
        decrease += np.einsum("si,si->s", step, Qu) + 0.5 * np.einsum("si,sij,sj->s", step, Quu, step)
        Vx = (
            Qx
            + np.einsum("sui,suv,sv->si", gain, Quu, step)
            + np.einsum("sui,su->si", gain, Qu)
            + np.einsum("sui,su->si", Qux, step)
        )
        Vxx = (
            Qxx
            + np.einsum("sui,suv,svj->sij", gain, Quu, gain)
            + np.einsum("sui,suj->sij", gain, Qux)
            + np.einsum("sui,suj->sij", Qux, gain)
        )
        Vxx = 0.5 * (Vxx + Vxx.transpose(0, 2, 1))
    return k_ff, K, K_policy, decrease, ok


def _optimise(
    prob: _Problem, x0: np.ndarray, seed_gain: np.ndarray, max_iter: int, tol: float, policy_gain: bool = True
) -> LocalPolicy:
    """iLQR from the rollout of ``u = clip(u0 - seed_gain (x - x_d))`` on the problem's inputs.

    The returned policy's gains are the backward pass's ``K_policy`` (``policy_gain``) or the solver's own
    ``K`` (clamped inputs without feedback).
    """
    system = prob.system
    idx = list(prob.inputs)
    lo, hi = system.lims[idx, 0], system.lims[idx, 1]
    u0 = system.u0[idx]
    X, own, U, D, cost = prob.forward(x0, lambda k, x: np.clip(u0 - (x - system.goal) @ seed_gain.T, lo, hi))
    S = len(x0)
    # the seed's own feedback until an iteration replaces it (u = u_bar - G (x - x_bar) around the seed)
    K_policy = np.broadcast_to(-seed_gain * prob.free, (S, prob.steps) + seed_gain.shape).copy()
    mu = np.full(S, 1e-6 * max(1.0, float(np.max(np.abs(prob.R)))) * prob.h)
    done = ~np.isfinite(cost)
    iteration = 0
    for iteration in range(1, max_iter + 1):  # noqa: B007 - the count is returned
        k_ff, K_new, K_policy_new, decrease, ok = _backward(prob, X, own, U, D, mu)
        mu = np.where(ok, mu, mu * 10)
        best = cost.copy()
        accepted = np.zeros(S, dtype=bool)
        trial = (X, own, U, D, cost)
        for alpha in (1.0, 0.5, 0.25, 0.1, 0.03, 0.01):
            todo = ~accepted & ~done & ok
            if not todo.any():
                break

            def control(k, x, alpha=alpha, own=own, k_ff=k_ff, K_new=K_new, X=X):
                return np.clip(
                    own[:, k] + alpha * k_ff[:, k] + np.einsum("sjn,sn->sj", K_new[:, k], x - X[:, k]), lo, hi
                )

            Xt, ot, Ut, Dt, ct = prob.forward(x0, control)
            better = todo & np.isfinite(ct) & (ct < best)
            if better.any():
                trial = tuple(
                    np.where(better.reshape((-1,) + (1,) * (a.ndim - 1)), b, a)
                    for a, b in zip(trial, (Xt, ot, Ut, Dt, ct))
                )
                K_policy = np.where(better[:, None, None, None], K_policy_new if policy_gain else K_new, K_policy)
                gain = best - ct
                accepted |= better
                best = np.where(better, ct, best)
                done |= better & (gain <= tol * np.abs(cost))
        X, own, U, D, cost = trial
        mu = np.where(accepted, np.maximum(mu / 3, 1e-12), mu * 10)
        done |= ~accepted & ok & (np.abs(decrease) <= tol * np.abs(cost) + 1e-300)
        done |= mu > 1e8
        if done.all():
            break
    return LocalPolicy(tuple(idx), X, own, K_policy, cost, iteration)


# ---- public ----------------------------------------------------------------------------------------


def default_step(system: ControlProblem) -> float:
    """The default DDP step (module docstring)."""
    ref = reference(system)
    fastest = float(np.max(np.abs(np.linalg.eigvals(ref.A - ref.B @ ref.K))))
    return min(STEP, 1.0 / fastest) if fastest > 0 else STEP


def default_settings(system: ControlProblem, step: float | None = None) -> dict:
    """The defaults of :func:`ddp_estimates` for ``system``: ``starts``, ``seconds``, ``max_iter``, the step ``h``
    and ``light`` (whether :data:`LIGHT` applies; module docstring, "Defaults")."""
    h, steps, _ = _steps(system, SECONDS, step)
    light = steps > LONG_HORIZON_STEPS
    chosen = dict(LIGHT) if light else {"starts": STARTS, "seconds": SECONDS, "max_iter": MAX_ITER}
    return {**chosen, "step": h, "light": light}


def projected_seconds(
    system: ControlProblem,
    trees: Sequence[InputTree],
    *,
    starts: int | np.ndarray | None = None,
    seconds: float | None = None,
    step: float | None = None,
    max_iter: int | None = None,
) -> float:
    """Projected seconds of ``ddp_estimates(system, trees, ...)`` with the same arguments, by :data:`DDP_TIME_MODEL`."""
    defaults = default_settings(system, step)
    S = defaults["starts"] if starts is None else (int(starts) if np.ndim(starts) == 0 else len(np.atleast_2d(starts)))
    seconds = defaults["seconds"] if seconds is None else seconds
    iterations = min(defaults["max_iter"] if max_iter is None else max_iter, DDP_TIME_MODEL["iterations"])
    _, N, _ = _steps(system, seconds, step)
    per_pass = N * (DDP_TIME_MODEL["c_step"] + DDP_TIME_MODEL["c_start_step"] * S)
    problems = 1 + sum(len(tree.nodes) for tree in trees)
    return per_pass * (problems * iterations + len(trees))


def _steps(system: ControlProblem, seconds: float, step: float | None) -> tuple[float, int, np.ndarray]:
    step = default_step(system) if step is None else float(step)
    if not step > 0:
        raise ValueError(f"the DDP step must be positive, got {step}")
    mult = max(1, int(math.floor(step / system.dt + 1e-9)))
    h = mult * system.dt
    N = int(round(seconds / h))
    if N < 1:
        raise ValueError(f"the horizon {seconds} s is shorter than one DDP step of {h} s")
    return h, N, h * system.gamma ** (mult * np.arange(N))


def solve_ddp(
    system: ControlProblem,
    x0,
    *,
    seconds: float = SECONDS,
    step: float | None = None,
    max_iter: int = MAX_ITER,
    tol: float = 1e-9,
) -> LocalPolicy:
    """The joint box-constrained DDP from every start in ``x0 (S, n)``, seeded with the joint LQR rollout."""
    h, N, weights = _steps(system, seconds, step)
    x0 = np.atleast_2d(np.asarray(x0, dtype=float))
    prob = _Problem(
        system,
        h,
        N,
        weights,
        np.ones(system.n, dtype=bool),
        tuple(range(system.m)),
        np.array(system.Q),
        np.array(system.R),
        (),
    )
    return _optimise(prob, x0, reference(system).K, max_iter, tol)


def _decomposed(
    system, tree, K_delta, x0, h, N, weights, max_iter, tol, clip, stationary=True, clamped_feedback=True, tick=None
) -> tuple[LocalPolicy, ...]:
    solved: dict[int, LocalPolicy] = {}
    below: dict[int, tuple[LocalPolicy, ...]] = {}
    scale = 1.0 / np.diff(np.asarray(system.limits, dtype=float), axis=1)[:, 0]
    for node in tree.solve_order:
        fixed = tuple(p for c in node.children for p in (solved[id(c)],) + below[id(c)])
        states = np.zeros(system.n, dtype=bool)
        states[list(node.subtree_states)] = True
        sub_inputs = list(node.subtree_inputs)
        Q = np.where(states[:, None] & states[None, :], system.Q, 0.0)
        keep = np.zeros(system.m, dtype=bool)
        keep[sub_inputs] = True
        R = np.where(keep[:, None] & keep[None, :], system.R, 0.0)
        start = np.where(states, x0, system.goal)
        limits = np.asarray(system.limits, dtype=float) if clip else None
        prob = _Problem(system, h, N, weights, states, tuple(node.inputs), Q, R, fixed, limits)
        seed = K_delta[list(node.inputs)] * states
        policy = _optimise(prob, start, seed, max_iter, tol, clamped_feedback)
        if stationary:
            policy = replace(policy, states=tuple(node.subtree_states), scale=scale)
        solved[id(node)] = policy
        below[id(node)] = fixed
        if tick is not None:
            tick()
    return tuple(solved.values())


def ddp_estimates(
    system: ControlProblem,
    trees: Sequence[InputTree],
    *,
    starts: int | np.ndarray | None = None,
    seconds: float | None = None,
    seed: int = 0,
    step: float | None = None,
    max_iter: int | None = None,
    tol: float = 1e-9,
    tolerance=None,
    subsystem_limits: bool = True,
    stationary: bool = True,
    clamped_feedback: bool = True,
    progress: Callable[[int, int], None] | None = None,
) -> list[DdpEstimate]:
    """``err_ddp`` of every tree (module docstring); the joint DDP is solved once for all of them.

    Parameters
    ----------
    system : ControlProblem
    trees : sequence of InputTree
    starts : int or array (S, n), optional
        How many seeded starts (:func:`~decomp_gym.estimate.closed_loop.draw_starts`), or the starts; by default
        :func:`default_settings`' (16, or 4 where the step is fine: module docstring, "Defaults").
    seconds, step : float, optional
        Horizon (by default :func:`default_settings`': 4 s, or 2 s) and DDP step (rounded down to a multiple of
        ``dt``; by default :func:`default_step`).
    max_iter, tol
        iLQR iterations (by default :func:`default_settings`': 50, or 10) and relative cost decrease at which a
        start has converged.
    tolerance : dict or array, optional
        Goal tolerance overrides for the success rate.
    subsystem_limits : bool
        Clip each node's subsystem state to ``limits`` after every step, as the DP's subsystem does
        (docs/spec.md section 4; module docstring). The joint problem and the final forward pass never clip.
    stationary : bool
        Each node's local policy is a function of its subsystem's states only (the law of its
        trajectory's nearest point, :class:`LocalPolicy`), as a DP table is; with False it is indexed
        by time.
    clamped_feedback : bool
        Where the box QP holds a node's input at a bound, its local law keeps the unconstrained Newton
        gain (clipped to ``lims`` as always), so that it corrects a state that moves to where the bound
        is no longer active, as a DP table does; with False it has the solver's zero gain there
        (module docstring, "Clamped inputs").
    progress : callable, optional
        ``progress(done, total)`` after every problem solved: the joint one, each node of each tree, and each
        tree's final pass (``total = 1 + sum over trees of (nodes + 1)``).
    """
    from ..closedloop.policies import goal_tolerance

    defaults = default_settings(system, step)
    starts = defaults["starts"] if starts is None else starts
    seconds = defaults["seconds"] if seconds is None else seconds
    max_iter = defaults["max_iter"] if max_iter is None else max_iter
    trees = list(trees)
    total = 1 + sum(len(tree.nodes) + 1 for tree in trees)
    done = [0]

    def tick(count: int = 1) -> None:
        done[0] += count
        if progress is not None:
            progress(done[0], total)

    x0 = draw_starts(system, starts, seed) if np.ndim(starts) == 0 else np.atleast_2d(np.asarray(starts, dtype=float))
    h, N, weights = _steps(system, seconds, step)
    joint = solve_ddp(system, x0, seconds=seconds, step=step, max_iter=max_iter, tol=tol)
    tick()
    tol_goal = goal_tolerance(system, tolerance)
    lo, hi = system.limits[:, 0], system.limits[:, 1]
    end = joint.x_bar[:, -1]
    reached = np.isfinite(joint.cost) & np.all((end >= lo) & (end <= hi), axis=-1)
    if not reached.any():
        raise ValueError(
            f"the joint DDP ends outside limits (or diverges) from all {len(x0)} starts in {seconds} s, so no "
            "value error is defined; use a longer horizon (seconds) or more iterations (max_iter)"
        )
    dropped = int(np.sum(~reached))
    x0 = x0[reached]
    J_star = float(np.mean(joint.cost[reached]))
    full = _Problem(
        system, h, N, weights, np.ones(system.n, dtype=bool), (), np.array(system.Q), np.array(system.R), ()
    )
    out = []
    for tree in trees:
        K_delta = decomposed_gain(system, tree)
        if K_delta is None:
            tick(len(tree.nodes) + 1)
            out.append(
                DdpEstimate(
                    math.inf,
                    math.inf,
                    J_star,
                    0.0,
                    "no gain",
                    "a sub-problem's Riccati equation has no stabilising solution",
                    dropped,
                )
            )
            continue
        policies = _decomposed(
            system,
            tree,
            K_delta,
            x0,
            h,
            N,
            weights,
            max_iter,
            tol,
            subsystem_limits,
            stationary,
            clamped_feedback,
            tick,
        )
        final = _Problem(system, h, N, weights, full.free, (), full.Q, full.R, policies)
        with np.errstate(all="ignore"):
            X, _, _, _, cost = final.forward(x0, lambda k, x: np.zeros((len(x), 0)))
        tick()
        finite = np.isfinite(cost)
        if not finite.all():
            out.append(
                DdpEstimate(
                    math.inf,
                    math.inf,
                    J_star,
                    0.0,
                    "diverged",
                    f"{int(np.sum(~finite))} of {len(x0)} forward passes diverged",
                    dropped,
                )
            )
            continue
        mean = float(np.mean(cost))
        success = float(np.mean(np.all(np.abs(X[:, -1] - system.goal) <= tol_goal, axis=-1)))
        out.append(DdpEstimate((mean - J_star) / J_star, mean, J_star, success, dropped_starts=dropped))
    return out
