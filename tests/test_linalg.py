"""Batched Lyapunov and Riccati solvers against scipy, including the defective cases decompositions produce."""

import numpy as np
import pytest
import scipy.linalg

from decomp_gym._kernels.lyapunov import lyapunov_structured, value_errors
from decomp_gym.linalg import (
    _care_gain_reduced,
    care_batch,
    care_gain_batch,
    lyapunov_batch,
    reachable_from_inputs,
    sylvester_batch,
)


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


# ---- the structured solvers: reachable-part CARE gains and the block-triangular Lyapunov kernel ----


def _sparse_system(rng, n, p, density):
    """A random sparse system whose unreached part is stable (as the discount shift makes it)."""
    A = rng.standard_normal((n, n)) * (rng.random((n, n)) < density) - 1.5 * np.eye(n)
    B = rng.standard_normal((n, p)) * (rng.random((n, p)) < 0.4)
    return A, B


def _scipy_gain(a, b, q, r):
    if not np.any(b):
        return np.zeros((b.shape[1], a.shape[0])) if np.linalg.eigvals(a).real.max() < 0 else None
    try:
        P = scipy.linalg.solve_continuous_are(a, b, q, r, balanced=False)
    except (np.linalg.LinAlgError, ValueError):
        return None
    K = np.linalg.solve(r, b.T @ P)
    return K if np.linalg.eigvals(a - b @ K).real.max() < 0 else None


def test_reachable_from_inputs_hand_example():
    # u -> x0 -> x2; x1 feeds x0 but nothing feeds x1; x3 is isolated.
    A = np.zeros((1, 4, 4))
    A[0, 0, 1] = A[0, 2, 0] = 1.0
    A[0] -= np.eye(4)
    B = np.array([[[1.0], [0.0], [0.0], [0.0]]])
    assert reachable_from_inputs(A, B)[0].tolist() == [True, False, True, False]


@pytest.mark.parametrize(
    "n, p, density, partial",
    [(3, 1, 0.3, True), (6, 2, 0.2, True), (10, 1, 0.15, True), (10, 4, 0.1, True), (8, 3, 0.5, False)],
)
def test_care_gain_batch_matches_scipy_on_partly_reachable_systems(n, p, density, partial):
    rng = np.random.default_rng(100 * n + 10 * p)
    count = 120
    systems = [_sparse_system(rng, n, p, density) for _ in range(count)]
    A = np.stack([s[0] for s in systems])
    B = np.stack([s[1] for s in systems])
    L = rng.standard_normal((count, n, n))
    Q = L @ np.swapaxes(L, 1, 2) + 0.1 * np.eye(n)  # dense, as Q + K'RK is inside the estimator
    R = np.stack([np.diag(rng.uniform(0.01, 1, p)) for _ in range(count)])
    reach = reachable_from_inputs(A, B).sum(axis=1)
    reduced = ((reach > 0) & (reach < n)).sum()
    assert reduced > count // 4 if partial else reduced < count // 4, "the draw must exercise the intended path"
    for solver in (care_gain_batch, _care_gain_reduced):  # the kernel, and the numpy path it falls back to
        K, ok = solver(A, B, Q, R)
        for a, b, q, r, k, good in zip(A, B, Q, R, K, ok):
            want = _scipy_gain(a, b, q, r)
            assert good == (want is not None)
            if good:
                assert np.allclose(k, want, rtol=1e-7, atol=1e-9 * max(1.0, np.abs(want).max()))


def test_care_gain_batch_unstable_unreached_part_is_flagged():
    # x1 is unstable (0.3) and no input reaches it: no stabilising solution, although x0 is controllable.
    A = np.array([[[-1.0, 1.0], [0.0, 0.3]]])
    B = np.array([[[1.0], [0.0]]])
    K, ok = care_gain_batch(A, B, np.eye(2)[None], np.eye(1)[None])
    assert not ok[0] and not K.any()
    # The same with x1 stable: the gain uses x1 through the Sylvester block.
    A[0, 1, 1] = -0.3
    K, ok = care_gain_batch(A, B, np.eye(2)[None], np.eye(1)[None])
    assert ok[0] and np.allclose(K[0], _scipy_gain(A[0], B[0], np.eye(2), np.eye(1)), rtol=1e-9)
    assert K[0, 0, 1] != 0.0


def test_sylvester_batch_matches_scipy():
    rng = np.random.default_rng(7)
    F = _stable(rng, 20, 3)
    G = _stable(rng, 20, 5)
    C = rng.standard_normal((20, 3, 5))
    X, ok = sylvester_batch(F, G, C)
    assert ok.all()
    for f, g, c, x in zip(F, G, C, X):
        assert np.allclose(x, scipy.linalg.solve_sylvester(f, g, c), rtol=1e-9)


def _block_triangular(rng, count, n):
    """Random stable matrices that are block triangular under a random permutation, with Jordan-like chains."""
    out = []
    for _ in range(count):
        sizes = rng.integers(1, 4, size=n)
        sizes = sizes[np.cumsum(sizes) <= n]
        sizes = np.append(sizes, n - sizes.sum()) if sizes.sum() < n else sizes
        M = np.zeros((n, n))
        start = 0
        for size in sizes:
            block = rng.standard_normal((size, size))
            M[start : start + size, start : start + size] = block - (
                np.abs(np.linalg.eigvals(block).real).max() + 0.5
            ) * np.eye(size)
            M[start : start + size, start + size :] = rng.standard_normal((size, n - start - size)) * (
                rng.random((size, n - start - size)) < 0.4
            )
            start += size
        if rng.random() < 0.3:
            M[np.arange(n - 1), np.arange(1, n)] = 1.0  # a chain over equal diagonal entries: defective
            M[np.arange(n), np.arange(n)] = -0.5
            M = np.triu(M)
        perm = rng.permutation(n)
        out.append(M[np.ix_(perm, perm)])
    return np.stack(out)


@pytest.mark.parametrize("n", [1, 2, 4, 7, 10])
def test_lyapunov_kernel_matches_scipy(n):
    rng = np.random.default_rng(n + 50)
    A = np.concatenate([_block_triangular(rng, 80, n), _stable(rng, 20, n)])
    W = rng.standard_normal((100, n, n))
    W = W @ np.swapaxes(W, 1, 2)
    X, ok = lyapunov_structured(A, W)
    assert ok.all()
    for a, w, x in zip(A, W, X):
        want = scipy.linalg.solve_continuous_lyapunov(a.T, -w)
        assert np.allclose(x, want, rtol=1e-8, atol=1e-10 * np.abs(want).max())


def test_lyapunov_kernel_flags_singular_and_value_errors_flags_unstable():
    A = np.array([[[1.0, 0.0], [0.0, -1.0]]])
    _, ok = lyapunov_structured(A, np.ones((1, 2, 2)))
    assert not ok[0]
    # value_errors: a solvable but unstable closed loop (eigenvalue +0.2) gives status 0; a stable one 1.
    A = np.array([[[0.2, 1.0], [0.0, -1.0]], [[-0.2, 1.0], [0.0, -1.0]]])
    W = np.stack([np.eye(2), np.eye(2)])
    P = np.eye(2)
    M = np.array([[1.0, 0.5], [0.5, 2.0]])
    err = np.zeros(2)
    status = np.full(2, -1, dtype=np.int64)
    value_errors(A, W, P, M, err, status, 1e-9)
    assert status.tolist() == [0, 1]
    E = scipy.linalg.solve_continuous_lyapunov(A[1].T, -W[1])
    assert err[1] == pytest.approx(np.sum(E * M), rel=1e-12)
