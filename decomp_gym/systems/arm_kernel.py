"""Compiled (numba) state derivative of the planar arm on real batches.

The arm's equations are solved in absolute link angles ``q = cumsum(theta) - pi/2``, where the mass
matrix is ``H_ab cos(q_a - q_b)`` (see :func:`~decomp_gym.systems.manipulator_model._chain_constants`):

    sum_b H_ab cos(q_a - q_b) ddq_b = (tau_a - tau_{a+1}) - sum_b H_ab sin(q_a - q_b) dq_b^2 - g w_a cos(q_a)

and ``ddtheta`` is the difference of consecutive ``ddq``. The batch is processed in blocks of
:data:`BLOCK` samples laid out state-major, so that every loop runs along the samples and
vectorises; the ``n x n`` system is solved by a Cholesky factorisation per sample. ``sin`` and
``cos`` use the fdlibm kernels with a two-part reduction by ``pi/2``: they vectorise, unlike the C
library's, and agree with it to about 1 ulp.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["BLOCK", "arm_block", "arm_rates", "arm_workspace"]

BLOCK = 64
# fdlibm's __kernel_sin and __kernel_cos minimax coefficients on [-pi/4, pi/4]
_SIN = (
    -1.66666666666666324348e-01,
    8.33333333332248946124e-03,
    -1.98412698298579493134e-04,
    2.75573137070700676789e-06,
    -2.50507602534068634195e-08,
    1.58969099521155010221e-10,
)
_COS = (
    4.16666666666666019037e-02,
    -1.38888888888741095749e-03,
    2.48015872894767294178e-05,
    -2.75573143513906633035e-07,
    2.08757232129817482790e-09,
    -1.13596475577881948265e-11,
)
_S1, _S2, _S3, _S4, _S5, _S6 = _SIN
_C1, _C2, _C3, _C4, _C5, _C6 = _COS
_INV_PIO2 = 6.36619772367581382433e-01
_PIO2_HI = 1.57079632673412561417e00  # the first 33 bits of pi/2: fn * _PIO2_HI is exact
_PIO2_LO = 6.07710050650619224932e-11
_REDUCTION_RANGE = 1e5  # beyond it (or for NaN and inf) the C library's sin and cos are used


@njit(inline="always")
def _sincos(x):
    """``(sin x, cos x)`` for ``|x| <= _REDUCTION_RANGE``, branch-free."""
    fn = np.rint(x * _INV_PIO2)
    r = (x - fn * _PIO2_HI) - fn * _PIO2_LO
    z = r * r
    s = r + z * r * (_S1 + z * (_S2 + z * (_S3 + z * (_S4 + z * (_S5 + z * _S6)))))
    tail = z * z * (_C1 + z * (_C2 + z * (_C3 + z * (_C4 + z * (_C5 + z * _C6)))))
    half = 0.5 * z
    w = 1.0 - half
    c = w + (((1.0 - w) - half) + tail)
    # by quadrant k = fn mod 4, (sin x, cos x) is (s, c), (c, -s), (-s, -c), (-c, s)
    quadrant = np.int64(fn)
    odd = (quadrant & 1) == 1
    sin = c if odd else s
    cos = s if odd else c
    return sin * (1 - (quadrant & 2)), cos * (1 - ((quadrant + 1) & 2))


@njit(cache=True, error_model="numpy")
def arm_rates(xt, ut, H, w, g, out):
    """State derivatives of the arm, state-major: column ``i`` of ``out`` is ``f(xt[:, i], ut[:, i])``.

    Parameters
    ----------
    xt : ndarray of float64, shape (2n, N), C-contiguous
        Relative joint angles (rows ``0..n-1``) and rates (rows ``n..2n-1``) of ``N`` samples.
    ut : ndarray of float64, shape (n, N), C-contiguous
        Joint torques, ``tau_1`` (at the base) first.
    H : ndarray, shape (n, n)
        Kinetic-energy constants in absolute angles.
    w : ndarray, shape (n,)
        Potential-energy constants: ``V = g sum_a w_a sin(q_a)``.
    g : float
        Gravity.
    out : ndarray of float64, shape (2n, N), C-contiguous
        Written with ``(dtheta, ddtheta)``; returned.
    """
    work, L = arm_workspace(H.shape[0])
    for start in range(0, xt.shape[1], BLOCK):
        _arm_rates_block(xt, ut, H, w, g, out, work, L, start, min(BLOCK, xt.shape[1] - start))
    return out


@njit(inline="always")
def arm_workspace(n):
    """Scratch for :func:`arm_block` on an ``n``-link arm: ``(work (7, n, BLOCK), L (n, n, BLOCK))``."""
    return np.empty((7, n, BLOCK)), np.empty((n, n, BLOCK))


@njit(inline="always")
def arm_block(xt, ut, H, w, g, out, work, L):
    """:func:`arm_rates` on exactly :data:`BLOCK` samples (``xt``, ``ut``, ``out`` of ``BLOCK`` columns), with the
    scratch of :func:`arm_workspace`: no allocation, and loops of a length known at compile time."""
    _arm_rates_block(xt, ut, H, w, g, out, work, L, 0, BLOCK)


@njit(inline="always")
def _arm_rates_block(xt, ut, H, w, g, out, work, L, start, nb):
    q, dq2, s, c, y, inv, acc = work[0], work[1], work[2], work[3], work[4], work[5], work[6, 0]
    _absolute_angles(xt, start, nb, q, dq2, acc)
    _sin_cos(q, nb, s, c)
    _torques(ut, start, nb, H, w, g, s, c, dq2, y)
    _cholesky(H, s, c, nb, L, inv, acc)
    _solve(L, inv, nb, y)
    _relative_rates(xt, y, start, nb, out)


@njit(inline="always")
def _absolute_angles(xt, start, nb, q, dq2, dq):
    """``q = cumsum(theta) - pi/2`` and ``dq**2`` with ``dq = cumsum(dtheta)``, for one block."""
    n = q.shape[0]
    for r in range(nb):
        q[0, r] = xt[0, start + r] - 0.5 * math.pi
        dq[r] = xt[n, start + r]
        dq2[0, r] = dq[r] * dq[r]
    for a in range(1, n):
        for r in range(nb):
            q[a, r] = q[a - 1, r] + xt[a, start + r]
            dq[r] += xt[n + a, start + r]
            dq2[a, r] = dq[r] * dq[r]


@njit(inline="always")
def _sin_cos(q, nb, s, c):
    for a in range(q.shape[0]):
        far = 0  # counted in the vectorised loop, so that the scalar fallback loop runs only when needed
        for r in range(nb):
            sa, ca = _sincos(q[a, r])
            s[a, r] = sa
            c[a, r] = ca
            far += not abs(q[a, r]) <= _REDUCTION_RANGE
        if far:
            for r in range(nb):
                if not abs(q[a, r]) <= _REDUCTION_RANGE:
                    s[a, r] = math.sin(q[a, r])
                    c[a, r] = math.cos(q[a, r])


@njit(inline="always")
def _torques(ut, start, nb, H, w, g, s, c, dq2, y):
    """The right-hand side per link: joint torques, minus centrifugal and gravity terms.

    ``sin(q_a - q_b)`` is formed once per pair and negated for ``(b, a)`` (exact); every row still
    subtracts its terms in the order of ``b``."""
    n = H.shape[0]
    for a in range(n):
        gw = g * w[a]
        if a + 1 < n:
            for r in range(nb):
                y[a, r] = ut[a, start + r] - ut[a + 1, start + r] - gw * c[a, r]
        else:
            for r in range(nb):
                y[a, r] = ut[a, start + r] - gw * c[a, r]
    for a in range(n):
        for b in range(a + 1, n):
            hab, hba = H[a, b], H[b, a]
            for r in range(nb):
                sab = s[a, r] * c[b, r] - c[a, r] * s[b, r]
                y[a, r] -= hab * sab * dq2[b, r]
                y[b, r] += hba * sab * dq2[a, r]


@njit(inline="always")
def _cholesky(H, s, c, nb, L, inv, acc):
    """The strictly lower Cholesky factor ``L`` of ``H_ab cos(q_a - q_b)`` and ``1 / diag(L)``."""
    n = H.shape[0]
    for j in range(n):
        if j == 0:  # the first pivot is H_00 for every sample: one square root, not one per sample
            pivot = 1.0 / math.sqrt(H[0, 0])
            for r in range(nb):
                inv[0, r] = pivot
        else:
            for r in range(nb):
                acc[r] = H[j, j]
            for k in range(j):
                for r in range(nb):
                    acc[r] -= L[j, k, r] * L[j, k, r]
            for r in range(nb):
                inv[j, r] = 1.0 / math.sqrt(acc[r])
        for i in range(j + 1, n):
            hij = H[i, j]
            for r in range(nb):
                acc[r] = hij * (c[i, r] * c[j, r] + s[i, r] * s[j, r])
            for k in range(j):
                for r in range(nb):
                    acc[r] -= L[i, k, r] * L[j, k, r]
            for r in range(nb):
                L[i, j, r] = acc[r] * inv[j, r]


@njit(inline="always")
def _solve(L, inv, nb, y):
    """``y <- (L L')^-1 y`` by forward and back substitution."""
    n = y.shape[0]
    for i in range(n):
        for k in range(i):
            for r in range(nb):
                y[i, r] -= L[i, k, r] * y[k, r]
        for r in range(nb):
            y[i, r] *= inv[i, r]
    for i in range(n - 1, -1, -1):
        for k in range(i + 1, n):
            for r in range(nb):
                y[i, r] -= L[k, i, r] * y[k, r]
        for r in range(nb):
            y[i, r] *= inv[i, r]


@njit(inline="always")
def _relative_rates(xt, ddq, start, nb, out):
    """``(dtheta, ddtheta)`` into ``out``: ``ddtheta`` is the difference of consecutive ``ddq``."""
    n = ddq.shape[0]
    for a in range(n):
        for r in range(nb):
            out[a, start + r] = xt[n + a, start + r]
    for r in range(nb):
        out[n, start + r] = ddq[0, r]
    for a in range(1, n):
        for r in range(nb):
            out[n + a, start + r] = ddq[a, r] - ddq[a - 1, r]
