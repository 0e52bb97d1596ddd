"""Compiled (numba) per-matrix kernels for the estimator's final Lyapunov equations.

``A' X + X A + W = 0`` is solved through the block-triangular structure of ``A``: ordered by its
strongly connected components, sinks first, ``A`` is block upper triangular, so ``X`` follows block by
block from small Sylvester equations (Bartels-Stewart with the components as the diagonal blocks).
Decomposed closed loops are mostly such chains of one- to three-state components, so this is far
cheaper than one dense solve over all ``n (n + 1) / 2`` unknowns, and it is exact: the blocks are read
off the exact zeros of ``A``.
"""

from __future__ import annotations

import numpy as np
from numba import njit

RESIDUAL_TOL = 1e-9
ILL_POSED = 1e13


@njit(cache=True)
def _block_order(A):
    """Permutation of the states into strongly connected components of ``A``'s graph, sinks first, and block starts."""
    n = A.shape[0]
    reach = np.zeros((n, n), dtype=np.bool_)  # reach[i, j]: a path i -> j, with edges i -> j where A[j, i] != 0
    for i in range(n):
        reach[i, i] = True
        for j in range(n):
            if A[j, i] != 0.0:
                reach[i, j] = True
    for k in range(n):
        for i in range(n):
            if reach[i, k]:
                for j in range(n):
                    if reach[k, j]:
                        reach[i, j] = True
    rank = np.empty(n, dtype=np.int64)
    for i in range(n):
        count = 0
        first = n
        for j in range(n):
            if reach[i, j]:
                count += 1
                if reach[j, i] and j < first:
                    first = j
        # Everything a component reaches lies in strictly smaller reach sets, so this sorts sinks first.
        rank[i] = count * n + first
    perm = np.argsort(rank, kind="mergesort")
    starts = np.empty(n + 1, dtype=np.int64)
    blocks = 0
    for i in range(n):
        if i == 0 or rank[perm[i]] != rank[perm[i - 1]]:
            starts[blocks] = i
            blocks += 1
    starts[blocks] = n
    return perm, starts[: blocks + 1]


@njit(cache=True)
def _pivot_row(M, k):
    """Row of the largest ``|M[i, k]|`` for ``i >= k`` (partial pivoting); -1 when that is 0 or not finite."""
    p = k
    best = abs(M[k, k])
    for i in range(k + 1, M.shape[0]):
        if abs(M[i, k]) > best:
            best = abs(M[i, k])
            p = i
    return p if best > 0.0 and np.isfinite(best) else -1


@njit(cache=True)
def _gauss(L, c):
    """Solve ``L y = c`` in place by partial pivoting; False when a pivot vanishes."""
    size = L.shape[0]
    for k in range(size):
        p = _pivot_row(L, k)
        if p < 0:
            return False
        if p != k:
            for j in range(k, size):
                L[k, j], L[p, j] = L[p, j], L[k, j]
            c[k], c[p] = c[p], c[k]
        for i in range(k + 1, size):
            f = L[i, k] / L[k, k]
            if f != 0.0:
                for j in range(k + 1, size):
                    L[i, j] -= f * L[k, j]
                c[i] -= f * c[k]
    for k in range(size - 1, -1, -1):
        s = c[k]
        for j in range(k + 1, size):
            s -= L[k, j] * c[j]
        c[k] = s / L[k, k]
    return True


@njit(cache=True)
def _diagonal_block(A, C, lo, hi, X, L, c):
    """``A_II' Y + Y A_II = C_II`` for the symmetric diagonal block ``[lo, hi)``, into ``X`` (``L``, ``c``: workspace)."""
    b = hi - lo
    if b == 1:
        denominator = 2.0 * A[lo, lo]
        if denominator == 0.0:
            return False
        X[lo, lo] = C[lo, lo] / denominator
        return True
    size = b * (b + 1) // 2
    index = np.empty((b, b), dtype=np.int64)
    k = 0
    for p in range(b):
        for q in range(p, b):
            index[p, q] = k
            index[q, p] = k
            k += 1
    L[:size, :size] = 0.0
    for p in range(b):
        for q in range(p, b):
            row = index[p, q]
            c[row] = C[lo + p, lo + q]
            for s in range(b):
                L[row, index[s, q]] += A[lo + s, lo + p]
                L[row, index[p, s]] += A[lo + s, lo + q]
    if not _gauss(L[:size, :size], c[:size]):
        return False
    for p in range(b):
        for q in range(b):
            X[lo + p, lo + q] = c[index[p, q]]
    return True


@njit(cache=True)
def _off_block(A, C, lo_i, hi_i, lo_j, hi_j, X, L, c):
    """``A_II' Y + Y A_JJ = C_IJ`` for the block ``[lo_i, hi_i) x [lo_j, hi_j)``, into ``X`` and its mirror."""
    bi, bj = hi_i - lo_i, hi_j - lo_j
    if bi == 1 and bj == 1:
        denominator = A[lo_i, lo_i] + A[lo_j, lo_j]
        if denominator == 0.0:
            return False
        X[lo_i, lo_j] = X[lo_j, lo_i] = C[lo_i, lo_j] / denominator
        return True
    size = bi * bj
    L[:size, :size] = 0.0
    for p in range(bi):
        for q in range(bj):
            row = p * bj + q
            c[row] = C[lo_i + p, lo_j + q]
            for s in range(bi):
                L[row, s * bj + q] += A[lo_i + s, lo_i + p]
            for s in range(bj):
                L[row, p * bj + s] += A[lo_j + s, lo_j + q]
    if not _gauss(L[:size, :size], c[:size]):
        return False
    for p in range(bi):
        for q in range(bj):
            X[lo_i + p, lo_j + q] = c[p * bj + q]
            X[lo_j + q, lo_i + p] = c[p * bj + q]
    return True


@njit(cache=True)
def _lyapunov_one(A0, W0, X0, tol):
    n = A0.shape[0]
    perm, starts = _block_order(A0)
    A = np.empty((n, n))
    C = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            A[i, j] = A0[perm[i], perm[j]]
            C[i, j] = -W0[perm[i], perm[j]]
    X = np.zeros((n, n))
    blocks = starts.shape[0] - 1
    size = 1
    for I in range(blocks):
        b = starts[I + 1] - starts[I]
        size = max(size, b * (b + 1) // 2, b * (n - starts[I + 1]))
    work_L = np.empty((size, size))
    work_c = np.empty(size)
    for I in range(blocks):
        lo_i, hi_i = starts[I], starts[I + 1]
        for J in range(I, blocks):
            lo_j, hi_j = starts[J], starts[J + 1]
            # Move the known blocks to the right: A_KI' X_KJ for K < I and X_IL A_LJ for L < J.
            for r in range(lo_i, hi_i):
                for c in range(lo_j, hi_j):
                    s = C[r, c]
                    for k in range(lo_i):
                        s -= A[k, r] * X[k, c]
                    for l in range(lo_j):
                        s -= X[r, l] * A[l, c]
                    C[r, c] = s
            if hi_i - lo_i == 1 and hi_j - lo_j == 1:
                denominator = A[lo_i, lo_i] + A[lo_j, lo_j]
                if denominator == 0.0:
                    return False
                X[lo_i, lo_j] = X[lo_j, lo_i] = C[lo_i, lo_j] / denominator
            elif I == J:
                if not _diagonal_block(A, C, lo_i, hi_i, X, work_L, work_c):
                    return False
            elif not _off_block(A, C, lo_i, hi_i, lo_j, hi_j, X, work_L, work_c):
                return False
    for i in range(n):
        for j in range(n):
            X0[perm[i], perm[j]] = X[i, j]
    resid = 0.0
    a_max = 0.0
    x_max = 0.0
    w_max = 0.0
    for i in range(n):
        for j in range(n):
            s = W0[i, j]
            for k in range(n):
                s += A0[k, i] * X0[k, j] + X0[i, k] * A0[k, j]
            resid = max(resid, abs(s))
            a_max = max(a_max, abs(A0[i, j]))
            x_max = max(x_max, abs(X0[i, j]))
            w_max = max(w_max, abs(W0[i, j]))
    if not np.isfinite(resid) or resid > tol * max(a_max * x_max + w_max, 1e-300):
        return False
    # A (near-)singular operator gives a huge X whose residual still looks small next to |A||X|.
    return x_max * a_max <= ILL_POSED * w_max


@njit(cache=True)
def lyapunov_blocks(A, W, X, ok, tol):
    """Solve ``A[b]' X + X A[b] + W[b] = 0`` into ``X[b]`` for every ``b``; ``ok[b]`` False where unsure.

    An item fails (``ok`` False, ``X`` undefined) when a block equation is singular, the residual
    exceeds ``tol`` relative, or the solution is ill-posed; callers re-solve those another way.
    """
    for b in range(A.shape[0]):
        ok[b] = _lyapunov_one(A[b], W[b], X[b], tol)


@njit(cache=True)
def _positive_definite(S):
    """Whether the symmetric part of ``S`` has a Cholesky factor."""
    n = S.shape[0]
    L = np.zeros((n, n))
    for j in range(n):
        s = 0.5 * (S[j, j] + S[j, j])
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not s > 0.0:
            return False
        L[j, j] = np.sqrt(s)
        for i in range(j + 1, n):
            t = 0.5 * (S[i, j] + S[j, i])
            for k in range(j):
                t -= L[i, k] * L[j, k]
            L[i, j] = t / L[j, j]
    return True


@njit(cache=True)
def value_errors(A, W, P, M, err, status, tol):
    """Final step of the estimate for stacks: ``E`` from ``A' E + E A + W = 0``, then ``sum(E * M)``.

    ``status[b]``: 1 solved and stable (``P + E`` positive definite, which with ``Q > 0`` is the same
    as ``A`` Hurwitz), 0 solved and unstable, -1 unsure (re-solve another way).
    """
    n = A.shape[1]
    E = np.empty((n, n))
    for b in range(A.shape[0]):
        if not _lyapunov_one(A[b], W[b], E, tol):
            status[b] = -1
            continue
        total = 0.0
        for i in range(n):
            for j in range(n):
                total += E[i, j] * M[i, j]
        err[b] = total
        for i in range(n):
            for j in range(n):
                E[i, j] += P[i, j]
        status[b] = 1 if _positive_definite(E) else 0


@njit(cache=True)
def _mm(A, B):
    out = np.empty((A.shape[0], B.shape[1]))
    _mm_into(A, B, out)
    return out


@njit(cache=True)
def _hurwitz(A):
    """1 when ``A`` is Hurwitz, 0 when not, -1 when unsure; per strongly connected block of ``A``."""
    perm, starts = _block_order(A)
    for I in range(starts.shape[0] - 1):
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


def lyapunov_structured(A: np.ndarray, W: np.ndarray, tol: float = RESIDUAL_TOL) -> tuple[np.ndarray, np.ndarray]:
    """Run :func:`lyapunov_blocks` on stacks ``A``, ``W`` (B, n, n).

    Returns
    -------
    X : ndarray, shape (B, n, n)
    ok : ndarray of bool, shape (B,)
        False where the kernel could not certify its answer.
    """
    A = np.ascontiguousarray(A, dtype=float)
    W = np.ascontiguousarray(W, dtype=float)
    X = np.zeros_like(A)
    ok = np.zeros(len(A), dtype=bool)
    if len(A):
        lyapunov_blocks(A, W, X, ok, tol)
    return X, ok
