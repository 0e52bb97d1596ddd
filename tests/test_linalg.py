"""Batched Lyapunov and Riccati solvers against scipy, including the defective cases decompositions produce."""

import numpy as np
import pytest
import scipy.linalg

from decomp_gym.linalg import care_batch, lyapunov_batch


def _stable(rng, count, n):
    A = rng.standard_normal((count, n, n))
    shift = np.abs(np.linalg.eigvals(A).real).max(axis=1) + 0.5
    return A - shift[:, None, None] * np.eye(n)


@pytest.mark.parametrize("n", [1, 3, 6, 10])
def test_lyapunov_matches_scipy(n):
    rng = np.random.default_rng(n)
    A = _stable(rng, 60, n)
    W = rng.standard_normal((60, n, n))
    W = W @ np.swapaxes(W, 1, 2)
    X, ok = lyapunov_batch(A, W)
    assert ok.all()
    for a, w, x in zip(A, W, X):
        want = scipy.linalg.solve_continuous_lyapunov(a.T, -w)
        assert np.allclose(x, want, rtol=1e-9, atol=1e-11 * np.abs(want).max())


def test_lyapunov_defective_jordan_blocks():
    """Repeated, defective eigenvalues (uncontrolled integrator chains under the discount) are solved exactly."""
    n = 6
    J = -0.5 * np.eye(n) + np.diag(np.ones(n - 1), 1)
    A = np.stack([J, J.T, np.kron(np.eye(2), -0.5 * np.eye(3) + np.diag([1.0, 1.0], 1))])
    W = np.stack([np.eye(n)] * 3)
    X, ok = lyapunov_batch(A, W)
    assert ok.all()
    for a, w, x in zip(A, W, X):
        assert np.abs(a.T @ x + x @ a + w).max() < 1e-10
        assert np.allclose(x, scipy.linalg.solve_continuous_lyapunov(a.T, -w), rtol=1e-9)


def test_lyapunov_singular_operator_is_flagged():
    A = np.array([[[1.0, 0.0], [0.0, -1.0]]])  # eigenvalues sum to zero: no unique solution
    _, ok = lyapunov_batch(A, np.ones((1, 2, 2)))  # and the equation for X_12 is 0 = -1
    assert not ok[0]


@pytest.mark.parametrize("n, p", [(2, 1), (5, 2), (8, 3), (10, 4)])
def test_care_matches_scipy(n, p):
    rng = np.random.default_rng(10 * n + p)
    count = 40
    A = rng.standard_normal((count, n, n))
    B = rng.standard_normal((count, n, p))
    Q = np.stack([np.diag(rng.uniform(0.01, 5, n)) for _ in range(count)])
    R = np.stack([np.diag(rng.uniform(0.001, 1, p)) for _ in range(count)])
    P, ok = care_batch(A, B, Q, R)
    assert ok.all()
    for a, b, q, r, x in zip(A, B, Q, R, P):
        want = scipy.linalg.solve_continuous_are(a, b, q, r)
        assert np.allclose(x, want, rtol=1e-7, atol=1e-9 * np.abs(want).max())
        assert np.linalg.eigvals(a - b @ np.linalg.solve(r, b.T @ x)).real.max() < 0


def test_care_uncontrollable_stable_mode_is_solved():
    """A leaf owning a position but not its velocity: B = 0, the discounted mode -lambda/2 is stable."""
    A = np.array([[[-0.5]]])
    P, ok = care_batch(A, np.zeros((1, 1, 1)), np.array([[[2.0]]]), np.array([[[1.0]]]))
    assert ok[0] and P[0, 0, 0] == pytest.approx(2.0)


def test_care_unstabilisable_is_flagged():
    A = np.array([[[0.3, 0.0], [0.0, -1.0]]])
    B = np.array([[[0.0], [1.0]]])  # the unstable mode 0.3 is not reachable
    P, ok = care_batch(A, B, np.eye(2)[None], np.eye(1)[None])
    assert not ok[0] and np.isnan(P[0]).all()
