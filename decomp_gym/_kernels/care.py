"""Compiled (numba) per-matrix kernels for the estimator's sub-problem Riccati equations.

:func:`care_gains` solves the discounted CARE of each item on its input-reachable part by the
structure-preserving doubling algorithm (SDA) after a Cayley transform, checks the residual and the
closed loop, and writes the gain; items it is unsure of get a status that sends them to the numpy
and scipy fallbacks in :mod:`decomp_gym.linalg`.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .lyapunov import RESIDUAL_TOL, _block_order, _lyapunov_one, _off_block, _pivot_row, _positive_definite

__all__ = ["care_gains"]


@njit(cache=True)
def _mm(A, B):
    out = np.empty((A.shape[0], B.shape[1]))
    _mm_into(A, B, out)
    return out


@njit(cache=True)
def _hurwitz(A):
    """1 when ``A`` is Hurwitz, 0 when not, -1 when unsure; per strongly connected block of ``A``."""
    perm, starts = _block_order(A)
    for I in range(starts.shape[0] - 1):  # noqa: E741 - block index, as in the math
        lo, hi = starts[I], starts[I + 1]
        if hi - lo == 1:
            if not A[perm[lo], perm[lo]] < 0.0:
                return 0
        elif hi - lo == 2:
            a, b = A[perm[lo], perm[lo]], A[perm[lo], perm[lo + 1]]
            c, d = A[perm[lo + 1], perm[lo]], A[perm[lo + 1], perm[lo + 1]]
            if not (a + d < 0.0 and a * d - b * c > 0.0):
                return 0
        else:
            size = hi - lo
            block = np.empty((size, size))
            for i in range(size):
                for j in range(size):
                    block[i, j] = A[perm[lo + i], perm[lo + j]]
            # Lyapunov's theorem: Hurwitz iff A'Y + YA + I = 0 has a positive definite solution.
            Y = np.empty((size, size))
            if not _lyapunov_one(block, np.eye(size), Y, RESIDUAL_TOL):
                return -1
            if not _positive_definite(Y):
                return 0
    return 1


@njit(cache=True)
def _mm_into(A, B, out):
    for i in range(A.shape[0]):
        for j in range(B.shape[1]):
            out[i, j] = 0.0
    for i in range(A.shape[0]):
        for k in range(A.shape[1]):
            a = A[i, k]
            if a != 0.0:
                for j in range(B.shape[1]):
                    out[i, j] += a * B[k, j]


@njit(cache=True)
def _inverse_into(A, out, work):
    """Gauss-Jordan inverse of ``A`` into ``out`` (``work``: an n x n scratch); False when singular."""
    n = A.shape[0]
    for i in range(n):
        for j in range(n):
            work[i, j] = A[i, j]
            out[i, j] = 1.0 if i == j else 0.0
    for k in range(n):
        p = _pivot_row(work, k)
        if p < 0:
            return False
        if p != k:
            for j in range(n):
                work[k, j], work[p, j] = work[p, j], work[k, j]
                out[k, j], out[p, j] = out[p, j], out[k, j]
        f = 1.0 / work[k, k]
        for j in range(n):
            work[k, j] *= f
            out[k, j] *= f
        for i in range(n):
            if i != k:
                g = work[i, k]
                if g != 0.0:
                    for j in range(n):
                        work[i, j] -= g * work[k, j]
                        out[i, j] -= g * out[k, j]
    return True


@njit(cache=True)
def _sda(A, G, H, slow_pole):
    """Doubling for ``A'X + XA - XGX + H = 0`` (as ``linalg._care_sda``, one matrix); ``(X, converged)``.

    All iteration arrays are allocated once: for the 2- and 3-state problems that dominate,
    allocation would otherwise cost more than the arithmetic.
    """
    n = A.shape[0]
    fastest = np.sqrt((A**2).sum() / n + np.sqrt((G**2).sum()) * np.sqrt((H**2).sum()))
    gamma = np.sqrt(fastest * max(slow_pole, 1e-3)) + 1e-3
    work = np.empty((n, n))
    T1 = np.empty((n, n))
    T2 = np.empty((n, n))
    Ag = A - gamma * np.eye(n)
    Ag_inv = np.empty((n, n))
    W_inv = np.empty((n, n))
    if not _inverse_into(Ag, Ag_inv, work):
        return H, False
    Ag_invT = Ag_inv.T.copy()
    _mm_into(G, Ag_invT, T1)
    _mm_into(T1, H, T2)
    if not _inverse_into(Ag + T2, W_inv, work):
        return H, False
    E = np.eye(n) + 2 * gamma * W_inv
    Gk = np.empty((n, n))
    Hk = np.empty((n, n))
    _mm_into(W_inv, G, T1)
    _mm_into(T1, Ag_invT, Gk)
    _mm_into(W_inv.T, H, T1)
    _mm_into(T1, Ag_inv, Hk)
    Gk *= 2 * gamma
    Hk *= 2 * gamma
    Minv = np.empty((n, n))
    EM = np.empty((n, n))
    for _ in range(60):
        _mm_into(Gk, Hk, T1)
        for i in range(n):
            T1[i, i] += 1.0
        if not _inverse_into(T1, Minv, work):
            return Hk, False
        _mm_into(E, Minv, EM)
        # Gk += EM Gk E'
        _mm_into(EM, Gk, T1)
        for i in range(n):
            for j in range(n):
                s = 0.0
                for k in range(n):
                    s += T1[i, k] * E[j, k]
                T2[i, j] = s
        Gk += T2
        # Hk += E' Minv' Hk E
        _mm_into(Minv, E, T1)
        _mm_into(T1.T, Hk, T2)
        _mm_into(T2, E, T1)
        change = 0.0
        top = 0.0
        for i in range(n):
            for j in range(n):
                change = max(change, abs(T1[i, j]))
                Hk[i, j] += T1[i, j]
                top = max(top, abs(Hk[i, j]))
        _mm_into(EM, E, T2)
        e_max = 0.0
        for i in range(n):
            for j in range(n):
                E[i, j] = T2[i, j]
                e_max = max(e_max, abs(T2[i, j]))
        if not np.isfinite(change):
            return Hk, False
        if change <= 1e-14 * top and e_max < 1e-8:
            return 0.5 * (Hk + Hk.T), True
    return Hk, False


@njit(cache=True)
def _care_gain_one(A, B, Q, Rinv, slow_pole, tol, K):
    """Gain of one sub-problem CARE on its reachable part (see ``linalg.care_gain_batch``).

    Returns 1 solved, 0 no stabilising solution (the unreached part is not Hurwitz), -1 unsure.
    """
    n, p = B.shape
    reach = np.zeros(n, dtype=np.bool_)
    for i in range(n):
        for j in range(p):
            if B[i, j] != 0.0:
                reach[i] = True
    grown = True
    while grown:
        grown = False
        for i in range(n):
            if reach[i]:
                for j in range(n):
                    if not reach[j] and A[j, i] != 0.0:
                        reach[j] = True
                        grown = True
    d1 = 0
    for i in range(n):
        if reach[i]:
            d1 += 1
    d2 = n - d1
    one = np.empty(d1, dtype=np.int64)
    two = np.empty(d2, dtype=np.int64)
    a = 0
    c = 0
    for i in range(n):
        if reach[i]:
            one[a] = i
            a += 1
        else:
            two[c] = i
            c += 1
    A22 = np.empty((d2, d2))
    for i in range(d2):
        for j in range(d2):
            A22[i, j] = A[two[i], two[j]]
    if d2 > 0:
        hurwitz = _hurwitz(A22)
        if hurwitz <= 0:
            return hurwitz
    for i in range(p):
        for j in range(n):
            K[i, j] = 0.0
    if d1 == 0:
        return 1
    A11 = np.empty((d1, d1))
    Q11 = np.empty((d1, d1))
    B1 = np.empty((d1, p))
    for i in range(d1):
        for j in range(d1):
            A11[i, j] = A[one[i], one[j]]
            Q11[i, j] = Q[one[i], one[j]]
        for j in range(p):
            B1[i, j] = B[one[i], j]
    RB = _mm(Rinv, B1.T.copy())
    G11 = _mm(B1, RB)
    G11 = 0.5 * (G11 + G11.T)
    P11, converged = _sda(A11, G11, Q11, slow_pole)
    if not converged:
        return -1
    AP = _mm(A11.T.copy(), P11)
    PGP = _mm(_mm(P11, G11), P11)
    resid = np.abs(AP + AP.T - PGP + Q11).max()
    if not resid <= tol * max(np.abs(AP).max() + np.abs(PGP).max() + np.abs(Q11).max(), 1e-300):
        return -1
    K1 = _mm(RB, P11)
    for i in range(p):
        for j in range(d1):
            K[i, one[j]] = K1[i, j]
    if d2 == 0:
        return 1
    # (A11 - G11 P11)' P12 + P12 A22 = -(P11 A12 + Q12): the off-diagonal block solver of the
    # Lyapunov kernel, on a block matrix [[closed, 0], [0, A22]].
    closed = A11 - _mm(B1, K1)
    S = np.zeros((n, n))
    C = np.zeros((n, n))
    for i in range(d1):
        for j in range(d1):
            S[i, j] = closed[i, j]
    for i in range(d2):
        for j in range(d2):
            S[d1 + i, d1 + j] = A22[i, j]
    for i in range(d1):
        for j in range(d2):
            s = -Q[one[i], two[j]]
            for k in range(d1):
                s -= P11[i, k] * A[one[k], two[j]]
            C[i, d1 + j] = s
    X = np.zeros((n, n))
    if not _off_block(S, C, 0, d1, d1, n, X, np.empty((d1 * d2, d1 * d2)), np.empty(d1 * d2)):
        return -1
    P12 = X[:d1, d1:].copy()
    check = _mm(closed.T.copy(), P12) + _mm(P12, A22) - C[:d1, d1:]
    scale = (np.abs(closed).max() + np.abs(A22).max()) * np.abs(P12).max() + np.abs(C).max()
    if not np.abs(check).max() <= RESIDUAL_TOL * max(scale, 1e-300):
        return -1
    K2 = _mm(RB, P12)
    for i in range(p):
        for j in range(d2):
            K[i, two[j]] = K2[i, j]
    return 1


@njit(cache=True)
def care_gains(A, B, Q, Rinv, slow_pole, tol, K, status):
    """:func:`_care_gain_one` for every item of stacks ``A`` (B, n, n), ``B`` (B, n, p), ``Q``, ``Rinv`` (B, p, p)."""
    for b in range(A.shape[0]):
        status[b] = _care_gain_one(A[b], B[b], Q[b], Rinv[b], slow_pole, tol, K[b])
