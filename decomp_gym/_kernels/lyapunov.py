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

__all__ = ["ILL_POSED", "RESIDUAL_TOL", "lyapunov_blocks", "lyapunov_structured", "value_errors"]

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
    for I in range(blocks):  # noqa: E741 - block index, as in the math
        b = starts[I + 1] - starts[I]
        size = max(size, b * (b + 1) // 2, b * (n - starts[I + 1]))
    work_L = np.empty((size, size))
    work_c = np.empty(size)
    for I in range(blocks):  # noqa: E741 - block index, as in the math
        lo_i, hi_i = starts[I], starts[I + 1]
        for J in range(I, blocks):
            lo_j, hi_j = starts[J], starts[J + 1]
            # Move the known blocks to the right: A_KI' X_KJ for K < I and X_IL A_LJ for L < J.
            for r in range(lo_i, hi_i):
                for c in range(lo_j, hi_j):
                    s = C[r, c]
                    for k in range(lo_i):
                        s -= A[k, r] * X[k, c]
                    for l in range(lo_j):  # noqa: E741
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
