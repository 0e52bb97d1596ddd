"""Compiled (numba) state derivative of the quadcopter on real batches.

The same equations as :func:`~decomp_gym.systems.quadcopter.quadcopter_dynamics`, per sample in
scalars: the Euler-rate matrix ``W`` is solved in closed form (its lower-right block has
determinant ``cos(theta)``) instead of by a batched LU, and nothing is allocated per sample.
"""

from __future__ import annotations

import math

from numba import njit

__all__ = ["quadcopter_rates"]


@njit(cache=True, error_model="numpy")
def quadcopter_rates(xt, ut, m, inertia, l, k_M, g, out):  # noqa: E741
    """State derivatives of the samples ``xt (10, N)``, ``ut (4, N)`` into ``out (10, N)``.

    Parameters
    ----------
    xt, ut : ndarray of float64
        States ``z, phi, theta, psi, dx, dy, dz, dphi, dtheta, dpsi`` and inputs ``T, F_phi, F_theta,
        F_psi``, one row each.
    m, l, k_M, g : float
        Mass, arm length, rotor moment factor and gravity.
    inertia : ndarray of float64, shape (3,)
        The diagonal of the inertia.
    out : ndarray of float64, shape (10, N)
    """
    I0, I1, I2 = inertia[0], inertia[1], inertia[2]
    for i in range(xt.shape[1]):
        phi, theta, psi = xt[1, i], xt[2, i], xt[3, i]
        d0, d1, d2 = xt[7, i], xt[8, i], xt[9, i]
        sp, cp = math.sin(phi), math.cos(phi)
        st, ct = math.sin(theta), math.cos(theta)
        ss, cs = math.sin(psi), math.cos(psi)
        a = ut[0, i] / m
        # omega = W deta, W = [[1, 0, -st], [0, cp, sp ct], [0, -sp, cp ct]]
        w0 = d0 - st * d2
        w1 = cp * d1 + sp * ct * d2
        w2 = -sp * d1 + cp * ct * d2
        # domega = (tau - omega x (I omega)) / I
        e0 = (l * ut[1, i] - (w1 * I2 * w2 - w2 * I1 * w1)) / I0
        e1 = (l * ut[2, i] - (w2 * I0 * w0 - w0 * I2 * w2)) / I1
        e2 = (k_M * ut[3, i] - (w0 * I1 * w1 - w1 * I0 * w0)) / I2
        # rhs = domega - dW deta
        r0 = e0 - (-ct * d1 * d2)
        r1 = e1 - (-sp * d0 * d1 + (cp * ct * d0 - sp * st * d1) * d2)
        r2 = e2 - (-cp * d0 * d1 + (-sp * ct * d0 - cp * st * d1) * d2)
        dd2 = (sp * r1 + cp * r2) / ct
        out[0, i] = xt[6, i]
        out[1, i] = d0
        out[2, i] = d1
        out[3, i] = d2
        out[4, i] = a * (cs * st * cp + ss * sp)
        out[5, i] = a * (ss * st * cp - cs * sp)
        out[6, i] = a * (ct * cp) - g
        out[7, i] = r0 + st * dd2
        out[8, i] = cp * r1 - sp * r2
        out[9, i] = dd2
