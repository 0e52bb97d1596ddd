"""Batched small-matrix Lyapunov and Riccati solvers for the estimator's hot path.

Both work on stacks ``(B, n, n)``. Every solution is checked by its residual; items that fail the check
are re-solved one by one with scipy (Bartels-Stewart, Schur-based CARE), so defective or repeated
eigenvalues, which decompositions produce often, never give a silently wrong answer.
"""

from __future__ import annotations

import warnings
from functools import cache

import numpy as np
import scipy.linalg

from ._kernels.care import care_gains

__all__ = [
    "CARE_RESIDUAL_TOL",
    "RESIDUAL_TOL",
    "care",
    "care_batch",
    "care_gain_batch",
    "lyapunov_batch",
    "reachable_from_inputs",
    "sylvester_batch",
]

RESIDUAL_TOL = 1e-9
# Riccati residuals of ill-conditioned but sound sub-problems reach 1e-5 relative; garbage is near 1.
CARE_RESIDUAL_TOL = 1e-4


@cache
def _vech_operator_indices(n: int):
    """Index tables to assemble the symmetric-basis matrix of ``X -> A'X + XA``.

    Row ``(i, j)`` with ``i <= j`` and column ``(k, l)`` with ``k <= l`` get
    ``A_ki d_lj + d_ki A_lj`` plus, for ``k < l``, the mirrored term ``A_li d_kj + d_li A_kj``.
    """
    pairs = [(i, j) for i in range(n) for j in range(i, n)]
    terms = []  # (row, col, flat index into A) triples, each contributing +A[flat]
    for r, (i, j) in enumerate(pairs):
        for c, (k, l) in enumerate(pairs):  # noqa: E741 - indices as in the docstring
            for kk, ll in ((k, l), (l, k)) if k < l else ((k, l),):
                if ll == j:
                    terms.append((r, c, kk * n + i))
                if kk == i:
                    terms.append((r, c, ll * n + j))
    layers: list[list[tuple[int, int, int]]] = []
    for term in terms:
        for layer in layers:
            if (term[0], term[1]) not in layer[0]:
                layer[0].add((term[0], term[1]))
                layer[1].append(term)
                break
        else:
            layers.append([{(term[0], term[1])}, [term]])
    # Within a layer every (row, col) is unique, so a plain fancy-index add replaces np.add.at.
    tables = tuple(tuple(np.array(t, dtype=np.intp) for t in zip(*layer[1])) for layer in layers)
    iu = np.triu_indices(n)
    return len(pairs), tables, iu


def lyapunov_batch(A: np.ndarray, W: np.ndarray, tol: float = RESIDUAL_TOL) -> tuple[np.ndarray, np.ndarray]:
    """Solve ``A' X + X A + W = 0`` for stacks of ``A`` (B, n, n) and symmetric ``W`` (B, n, n).

    Returns
    -------
    X : ndarray, shape (B, n, n)
        Symmetric solutions (NaN where no unique solution exists).
    ok : ndarray of bool, shape (B,)
        Whether a unique solution was found with relative residual below ``tol``.
    """
    A = np.asarray(A, dtype=float)
    W = np.asarray(W, dtype=float)
    count, n = A.shape[0], A.shape[1]
    X = np.full((count, n, n), np.nan)
    ok = np.zeros(count, dtype=bool)
    if count == 0:
        return X, ok
    size, tables, iu = _vech_operator_indices(n)
    L = np.zeros((count, size, size))
    flatA = A.reshape(count, -1)
    for rows, cols, flat in tables:
        L[:, rows, cols] += flatA[:, flat]
    rhs = -W[:, iu[0], iu[1]]
    with np.errstate(all="ignore"):
        try:
            vech = np.linalg.solve(L, rhs[..., None])[..., 0]
            solved = np.ones(count, dtype=bool)
        except np.linalg.LinAlgError:
            vech = np.full((count, size), np.nan)
            solved = np.zeros(count, dtype=bool)
            for b in range(count):
                try:
                    vech[b] = np.linalg.solve(L[b], rhs[b])
                    solved[b] = True
                except np.linalg.LinAlgError:
                    pass
        X[:, iu[0], iu[1]] = vech
        X[:, iu[1], iu[0]] = vech
        At = np.swapaxes(A, 1, 2)
        resid = np.abs(At @ X + X @ A + W).max(axis=(1, 2))
        scale = np.abs(At).max(axis=(1, 2)) * np.abs(X).max(axis=(1, 2)) + np.abs(W).max(axis=(1, 2))
        ok = solved & np.isfinite(resid) & (resid <= tol * np.maximum(scale, 1e-300))
        # A (near-)singular operator yields huge X whose residual still looks small next to |A||X|.
        ill_posed = np.abs(X).max(axis=(1, 2)) * np.abs(At).max(axis=(1, 2)) > 1e13 * np.abs(W).max(axis=(1, 2))
        ok &= ~ill_posed
    for b in np.flatnonzero(~(ok | ill_posed)):
        X[b], ok[b] = _lyapunov_scipy(A[b], W[b], tol)
    X[ill_posed] = np.nan
    return X, ok


def _lyapunov_scipy(A: np.ndarray, W: np.ndarray, tol: float) -> tuple[np.ndarray, bool]:
    try:
        with warnings.catch_warnings():
            # scipy warns, then perturbs, on near-singular equations; the checks below judge the answer.
            warnings.simplefilter("ignore", RuntimeWarning)
            X = scipy.linalg.solve_continuous_lyapunov(A.T, -W)
    except (np.linalg.LinAlgError, ValueError):
        return np.full_like(A, np.nan), False
    X = 0.5 * (X + X.T)
    resid = np.abs(A.T @ X + X @ A + W).max()
    scale = np.abs(A).max() * np.abs(X).max() + np.abs(W).max()
    good = bool(np.isfinite(resid) and resid <= max(tol, 1e-7) * max(scale, 1e-300))
    good = good and np.abs(X).max() * np.abs(A).max() <= 1e13 * np.abs(W).max()
    return (X if good else np.full_like(A, np.nan)), good


def care_batch(
    A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, tol: float = CARE_RESIDUAL_TOL, slow_pole: float = 0.5
) -> tuple[np.ndarray, np.ndarray]:
    """Stabilising solutions of ``A'P + PA - P B R^-1 B' P + Q = 0`` for stacks.

    The structure-preserving doubling algorithm (SDA) solves the whole stack at once. It converges
    to the stabilising solution where one exists; items whose doubling does not converge or whose
    residual fails the check go to ``scipy.linalg.solve_continuous_are``.

    Parameters
    ----------
    A : ndarray, shape (B, n, n)
    B : ndarray, shape (B, n, p)
    Q : ndarray, shape (B, n, n)
    R : ndarray, shape (B, p, p)

    slow_pole : float
        A guess of the slowest closed-loop decay rate (``lambda / 2`` for a discounted problem); the
        doubling's Cayley shift is the geometric mean of it and an estimate of the fastest.

    Returns
    -------
    P : ndarray, shape (B, n, n)
        NaN where no stabilising solution was found.
    ok : ndarray of bool, shape (B,)
    """
    A = np.asarray(A, dtype=float)
    Bm = np.asarray(B, dtype=float)
    Q = np.asarray(Q, dtype=float)
    R = np.asarray(R, dtype=float)
    count, n = A.shape[0], A.shape[1]
    P = np.full((count, n, n), np.nan)
    ok = np.zeros(count, dtype=bool)
    if count == 0:
        return P, ok
    Rinv = np.linalg.inv(R)
    G = Bm @ Rinv @ np.swapaxes(Bm, 1, 2)
    G = 0.5 * (G + np.swapaxes(G, 1, 2))
    with np.errstate(all="ignore"):
        Pk, good = _care_sda(A, G, Q, slow_pole)
        At = np.swapaxes(A, 1, 2)
        resid = np.abs(At @ Pk + Pk @ A - Pk @ G @ Pk + Q).max(axis=(1, 2))
        scale = np.abs(At @ Pk).max(axis=(1, 2)) + np.abs(Pk @ G @ Pk).max(axis=(1, 2)) + np.abs(Q).max(axis=(1, 2))
        good &= np.isfinite(resid) & (resid <= tol * np.maximum(scale, 1e-300))
    P[good] = Pk[good]
    ok[good] = True
    for b in np.flatnonzero(~good):
        P[b], ok[b] = _care_scipy(A[b], Bm[b], Q[b], R[b], tol)
    return P, ok


def _care_sda(
    A: np.ndarray, G: np.ndarray, H: np.ndarray, slow_pole: float = 0.5, max_iter: int = 60
) -> tuple[np.ndarray, np.ndarray]:
    """Doubling for ``A'X + XA - XGX + H = 0`` after a Cayley transform with shift ``gamma``.

    With ``A_g = A - gamma I`` and ``W = A_g + G A_g^-T H``, the symplectic pencil starts at
    ``E = I + 2 gamma W^-1``, ``G0 = 2 gamma W^-1 G A_g^-T``, ``H0 = 2 gamma W^-T H A_g^-1``;
    each doubling squares the Cayley image of the closed loop, so ``E -> 0`` and ``H -> X``.
    """
    count, n = A.shape[0], A.shape[1]
    eye = np.eye(n)
    T = lambda X: np.swapaxes(X, 1, 2)  # noqa: E731
    norm = lambda X: np.sqrt((X**2).sum(axis=(1, 2)))  # noqa: E731
    fastest = np.sqrt(norm(A) ** 2 / n + norm(G) * norm(H))
    gamma = (np.sqrt(fastest * max(slow_pole, 1e-3)) + 1e-3)[:, None, None]
    Ag_inv = _inv(A - gamma * eye)
    Ag_invT = T(Ag_inv)
    W_inv = _inv(A - gamma * eye + G @ Ag_invT @ H)
    E = eye + 2 * gamma * W_inv
    Gk = 2 * gamma * W_inv @ G @ Ag_invT
    Hk = 2 * gamma * T(W_inv) @ H @ Ag_inv
    converged = np.zeros(count, dtype=bool)
    out = np.zeros_like(Hk)
    active = np.arange(count)
    for _ in range(max_iter):
        Minv = _inv(eye + Gk @ Hk)
        EM = E @ Minv
        Gk = Gk + EM @ Gk @ T(E)
        H_next = Hk + T(E) @ T(Minv) @ Hk @ E
        E = EM @ E
        change = np.abs(H_next - Hk).max(axis=(1, 2))
        Hk = H_next
        done = (
            np.isfinite(change) & (change <= 1e-14 * np.abs(Hk).max(axis=(1, 2))) & (np.abs(E).max(axis=(1, 2)) < 1e-8)
        )
        dead = ~np.isfinite(change)
        if done.any():
            converged[active[done]] = True
            out[active[done]] = Hk[done]
        keep = ~(done | dead)
        if not keep.any():
            break
        if not keep.all():
            active, E, Gk, Hk = active[keep], E[keep], Gk[keep], Hk[keep]
    Hk = out
    X = 0.5 * (Hk + T(Hk))
    good = converged & np.isfinite(X).all(axis=(1, 2))
    return np.where(good[:, None, None], X, 0.0), good


def _inv(Z: np.ndarray) -> np.ndarray:
    try:
        return np.linalg.inv(Z)
    except np.linalg.LinAlgError:
        return _safe_inv(Z)


def _safe_inv(Z: np.ndarray) -> np.ndarray:
    out = np.full_like(Z, np.nan)
    for b in range(Z.shape[0]):
        try:
            out[b] = np.linalg.inv(Z[b])
        except np.linalg.LinAlgError:
            pass
    return out


def _care_scipy(A, B, Q, R, tol) -> tuple[np.ndarray, bool]:
    n = A.shape[0]
    try:
        P = scipy.linalg.solve_continuous_are(A, B, Q, R, balanced=False)
    except (np.linalg.LinAlgError, ValueError):
        return np.full((n, n), np.nan), False
    P = 0.5 * (P + P.T)
    if not np.all(np.isfinite(P)):
        return np.full((n, n), np.nan), False
    G = B @ np.linalg.solve(R, B.T)
    # The Schur method loses up to 1e-6 relative on stiff sub-problems; Newton-Kleinman steps restore it.
    for _ in range(2):
        K = np.linalg.solve(R, B.T @ P)
        A_cl = A - B @ K
        if not np.all(np.isfinite(A_cl)) or np.linalg.eigvals(A_cl).real.max() >= 0:
            break
        try:
            with warnings.catch_warnings():
                # scipy warns, then perturbs, on near-singular equations; the residual check below judges.
                warnings.simplefilter("ignore", RuntimeWarning)
                P_next = scipy.linalg.solve_continuous_lyapunov(A_cl.T, -(Q + K.T @ R @ K))
        except (np.linalg.LinAlgError, ValueError):
            break
        P = 0.5 * (P_next + P_next.T)
    resid = np.abs(A.T @ P + P @ A - P @ G @ P + Q).max()
    scale = np.abs(A.T @ P).max() + np.abs(P @ G @ P).max() + np.abs(Q).max()
    # scipy returns garbage rather than raising when no stabilising solution exists: check it.
    if not resid <= tol * scale or np.linalg.eigvals(A - G @ P).real.max() >= 0:
        return np.full((n, n), np.nan), False
    return P, True


def care(A, B, Q, R) -> tuple[np.ndarray, bool]:
    """Stabilising CARE solution for one problem (scipy), with a success flag."""
    return _care_scipy(
        np.asarray(A, float), np.asarray(B, float), np.asarray(Q, float), np.asarray(R, float), CARE_RESIDUAL_TOL
    )


def reachable_from_inputs(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """States that the inputs reach through the nonzero pattern of ``A`` (stacks).

    State ``j`` is reached when some input drives it (``B[j] != 0``) or when ``A[j, i] != 0`` for a
    reached state ``i``. The reached set is closed under ``A``, so in the order (reached, rest)
    ``A`` is block upper triangular and ``B`` is zero on the rest: the exact zeros of the matrices
    define the split, whatever their origin.

    Returns
    -------
    ndarray of bool, shape (count, n)
    """
    n = A.shape[1]
    edges = (A != 0).astype(float)
    edges[:, np.arange(n), np.arange(n)] = 0.0
    reach = (B != 0).any(axis=2)
    for _ in range(n):
        grown = reach | ((edges @ reach[..., None].astype(float))[..., 0] > 0)
        if (grown == reach).all():
            break
        reach = grown
    return reach


def sylvester_batch(
    F: np.ndarray, G: np.ndarray, C: np.ndarray, tol: float = RESIDUAL_TOL
) -> tuple[np.ndarray, np.ndarray]:
    """Solve ``F X + X G = C`` for stacks ``F`` (B, p, p), ``G`` (B, q, q), ``C`` (B, p, q).

    Solved through the Kronecker form (``p q`` unknowns), with a residual check.

    Returns
    -------
    X : ndarray, shape (B, p, q)
    ok : ndarray of bool, shape (B,)
    """
    count, p, q = C.shape
    eye_p, eye_q = np.eye(p), np.eye(q)
    L = (
        F[:, :, None, :, None] * eye_q[None, None, :, None, :]
        + eye_p[None, :, None, :, None] * np.swapaxes(G, 1, 2)[:, None, :, None, :]
    )
    with np.errstate(all="ignore"):
        try:
            X = np.linalg.solve(L.reshape(count, p * q, p * q), C.reshape(count, p * q, 1)).reshape(count, p, q)
        except np.linalg.LinAlgError:
            X = np.stack(
                [_solve_or_nan(L[b].reshape(p * q, p * q), C[b].reshape(p * q)) for b in range(count)]
            ).reshape(count, p, q)
        resid = np.abs(F @ X + X @ G - C).max(axis=(1, 2))
        scale = (np.abs(F).max(axis=(1, 2)) + np.abs(G).max(axis=(1, 2))) * np.abs(X).max(axis=(1, 2)) + np.abs(C).max(
            axis=(1, 2)
        )
        ok = np.isfinite(resid) & (resid <= tol * np.maximum(scale, 1e-300))
    return X, ok


def _solve_or_nan(L: np.ndarray, c: np.ndarray) -> np.ndarray:
    try:
        return np.linalg.solve(L, c)
    except np.linalg.LinAlgError:
        return np.full_like(c, np.nan)


def care_gain_batch(
    A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, slow_pole: float = 0.5
) -> tuple[np.ndarray, np.ndarray]:
    """Optimal gains ``K = R^-1 B' P`` of stabilising CARE solutions, solved on the reachable part.

    The compiled kernel :func:`~decomp_gym.kernels.care_gains` solves each item; the items it cannot
    certify go to the same reduction in batched numpy (:func:`_care_gain_reduced`), whose own failures
    go to :func:`care_batch` and from there to scipy.

    Returns
    -------
    K : ndarray, shape (count, p, n)
        Zero where no stabilising solution exists.
    ok : ndarray of bool, shape (count,)
    """
    A = np.ascontiguousarray(A, dtype=float)
    B = np.ascontiguousarray(B, dtype=float)
    Q = np.ascontiguousarray(Q, dtype=float)
    R = np.asarray(R, dtype=float)
    count, n, p = B.shape
    K = np.zeros((count, p, n))
    status = np.zeros(count, dtype=np.int64)
    if count:
        Rinv = np.ascontiguousarray(np.broadcast_to(np.linalg.inv(R), (count, p, p)))
        care_gains(A, B, Q, Rinv, float(slow_pole), CARE_RESIDUAL_TOL, K, status)
    retry = np.flatnonzero(status < 0)
    if retry.size:
        K[retry], solved = _care_gain_reduced(
            A[retry], B[retry], Q[retry], np.broadcast_to(R, (count, p, p))[retry], slow_pole
        )
        status[retry] = solved
    K[status != 1] = 0.0
    return K, status == 1


def _care_gain_reduced(
    A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, slow_pole: float = 0.5
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`care_gain_batch`'s reduction in batched numpy, for the items its kernel could not certify.

    With the states the inputs reach first (:func:`reachable_from_inputs`), ``A = [[A11, A12],
    [0, A22]]`` and ``B = [B1; 0]``. The stabilising solution exists iff it exists for
    ``(A11, B1, Q11, R)`` and ``A22`` is Hurwitz; then ``P11`` is that smaller CARE's solution and
    ``P12`` solves the Sylvester equation ``(A11 - G11 P11)' P12 + P12 A22 + P11 A12 + Q12 = 0``
    (``G11 = B1 R^-1 B1'``), which gives every column of ``K``; ``P22`` is never needed. Items whose
    reduced solve fails a check are solved whole by :func:`care_batch`.
    """
    count, n, p = B.shape
    K = np.zeros((count, p, n))
    ok = np.zeros(count, dtype=bool)
    reach = reachable_from_inputs(A, B)
    sizes = reach.sum(axis=1)
    perm = np.argsort(~reach, axis=1, kind="stable")
    Rinv = np.linalg.inv(R)
    retry = np.zeros(count, dtype=bool)
    cols = np.arange(p)
    for d in np.unique(sizes).tolist():
        idx = np.flatnonzero(sizes == d)
        pi = perm[idx]
        rows, full = pi[:, :, None], pi[:, None, :]
        Ap = A[idx[:, None, None], rows, full]
        Qp = Q[idx[:, None, None], rows, full]
        B1 = B[idx[:, None, None], pi[:, :d, None], cols[None, None, :]]
        Ri = Rinv[idx]
        Kp = np.zeros((len(idx), p, n))
        good = np.ones(len(idx), dtype=bool)
        if d < n:
            with np.errstate(all="ignore"):
                good &= np.linalg.eigvals(Ap[:, d:, d:]).real.max(axis=1) < 0
        if d > 0:
            P11, solved = care_batch(Ap[:, :d, :d], B1, Qp[:, :d, :d], R[idx], slow_pole=slow_pole)
            P11 = np.where(solved[:, None, None], P11, 0.0)
            good &= solved
            RB = Ri @ np.swapaxes(B1, 1, 2)
            Kp[:, :, :d] = RB @ P11
            if d < n:
                closed = Ap[:, :d, :d] - B1 @ Kp[:, :, :d]
                P12, fine = sylvester_batch(
                    np.swapaxes(closed, 1, 2), Ap[:, d:, d:], -(P11 @ Ap[:, :d, d:] + Qp[:, :d, d:])
                )
                Kp[:, :, d:] = RB @ np.where(fine[:, None, None], P12, 0.0)
                retry[idx[good & ~fine]] = True
                good &= fine
        Kp[~good] = 0.0
        K[idx[:, None, None], cols[None, :, None], full] = Kp
        ok[idx] = good
    if retry.any():
        idx = np.flatnonzero(retry)
        P, solved = care_batch(A[idx], B[idx], Q[idx], R[idx], slow_pole=slow_pole)
        K[idx] = np.where(
            solved[:, None, None], Rinv[idx] @ np.swapaxes(B[idx], 1, 2) @ np.where(solved[:, None, None], P, 0.0), 0.0
        )
        ok[idx] = solved
    return K, ok
