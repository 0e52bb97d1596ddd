"""Linear-quadratic problems with an exact value, for the benchmarks that measure the DP against it.

Each problem's value is ``x' P x``, ``P`` from the discounted CARE (``A - lambda/2 I``, ``lambda = -ln(gamma) /
dt``; docs/spec.md section 2), with the input limits inactive inside ``state_bounds``; :func:`block_values` gives
``P`` for any block of states and inputs. ``tests/test_semi_lagrangian.py`` keeps its own copy of ``lq2`` as the
test's independent truth.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import solve_continuous_are

from decomp_gym.systems.linear_kernel import LinearDynamics
from decomp_gym.systems.problem import ControlProblem
from decomp_gym.tree import InputTree, parse_tree

__all__ = ["PROBLEMS", "block_values", "lq2", "lq4"]


def lq2(points: int) -> tuple[ControlProblem, InputTree]:
    """The test's problem: ``A = [[0, 1], [0.5, -0.2]]``, ``B = [0, 1]'``, solved jointly."""
    system = ControlProblem(
        name="lq2",
        state_names=("p", "v"),
        input_names=("u",),
        dynamics=LinearDynamics([[0.0, 1.0], [0.5, -0.2]], [[0.0], [1.0]]),
        goal=np.zeros(2),
        u0=np.zeros(1),
        Q=np.diag([1.0, 0.5]),
        R=np.array([[0.1]]),
        gamma=0.99,
        dt=0.01,
        limits=[[-1, 1], [-2, 2]],
        state_bounds=[[-0.5, 0.5], [-1, 1]],
        lims=[[-40, 40]],
        num_points=[points, points],
        num_action_samples=[10],
        max_iter=100,
        max_policy_iter=100,
        gtol=1e-8,
    )
    return system, InputTree.undecomposed(2, 1)


def lq4(points: int) -> tuple[ControlProblem, InputTree]:
    """Two decoupled damped double integrators, ``p_i'' = u_i - c_i p_i'``, by the decomposition of the blocks."""
    A = np.zeros((4, 4))
    A[0, 1] = A[2, 3] = 1.0
    A[1, 1], A[3, 3] = -0.4, -1.0
    B = np.zeros((4, 2))
    B[1, 0] = B[3, 1] = 1.0
    system = ControlProblem(
        name="lq4",
        state_names=("p1", "v1", "p2", "v2"),
        input_names=("u1", "u2"),
        dynamics=LinearDynamics(A, B),
        goal=np.zeros(4),
        u0=np.zeros(2),
        Q=np.diag([2.0, 0.2, 1.0, 0.4]),
        R=np.diag([0.05, 0.1]),
        gamma=0.995,
        dt=0.005,
        limits=[[-1, 1], [-2, 2], [-1, 1], [-2, 2]],
        state_bounds=[[-0.5, 0.5], [-1, 1], [-0.5, 0.5], [-1, 1]],
        lims=[[-50, 50], [-50, 50]],
        num_points=[points] * 4,
        num_action_samples=[10, 10],
        max_iter=100,
        max_policy_iter=100,
        gtol=1e-8,
    )
    tree = parse_tree("[pi_{u1}(p1, v1), pi_{u2}(p2, v2)]", system)
    return system, tree


PROBLEMS = {"lq2": lq2, "lq4": lq4}
"""Name -> ``problem(points) -> (system, tree)``: the system on ``points`` per state and the tree to solve."""


def block_values(system: ControlProblem, dims: tuple[int, ...], inputs: tuple[int, ...]) -> np.ndarray:
    """``P`` of the discounted CARE of the block over states ``dims`` and inputs ``inputs``."""
    A, B = system.jacobians()
    d, k = list(dims), list(inputs)
    lam = -np.log(system.gamma) / system.dt
    return solve_continuous_are(
        A[np.ix_(d, d)] - lam / 2 * np.eye(len(d)), B[np.ix_(d, k)], system.Q[np.ix_(d, d)], system.R[np.ix_(k, k)]
    )
