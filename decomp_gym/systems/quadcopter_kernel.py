"""Compiled (numba) state derivative of the quadcopter on real batches, state-major.

The same equations as :func:`~decomp_gym.systems.quadcopter_model.quadcopter_dynamics` (docs/spec.md section 3),
written per sample: ``W(phi, theta)`` is inverted in closed form (its determinant is ``cos(theta)``)
instead of by a batched LU solve, so results agree with the numpy reference to round-off.
"""

from __future__ import annotations

import math

from numba import njit

__all__ = ["quadcopter_rates"]


@njit(cache=True, error_model="numpy")
def quadcopter_rates(xt, ut, p, out):
    """State derivatives, state-major: column ``i`` of ``out`` is ``f(xt[:, i], ut[:, i])``.

    Parameters
    ----------
    xt : ndarray of float64, shape (10, N)
        States ``z, phi, theta, psi, dx, dy, dz, dphi, dtheta, dpsi`` of ``N`` samples.
    ut : ndarray of float64, shape (4, N)
        Inputs ``T, F_phi, F_theta, F_psi``.
    p : ndarray of float64, shape (7,)
        ``m, I_x, I_y, I_z, l, k_M, g``.
    out : ndarray of float64, shape (10, N)
        Written with the derivatives; returned.
    """
    m, ix, iy, iz, arm, k_m, g = p[0], p[1], p[2], p[3], p[4], p[5], p[6]
    for r in range(xt.shape[1]):
        phi, theta, psi = xt[1, r], xt[2, r], xt[3, r]
        dphi, dtheta, dpsi = xt[7, r], xt[8, r], xt[9, r]
        sp, cp = math.sin(phi), math.cos(phi)
        st, ct = math.sin(theta), math.cos(theta)
        ss, cs = math.sin(psi), math.cos(psi)
        a = ut[0, r] / m
        out[0, r] = xt[6, r]
        out[1, r] = dphi
        out[2, r] = dtheta
        out[3, r] = dpsi
        out[4, r] = a * (cs * st * cp + ss * sp)
        out[5, r] = a * (ss * st * cp - cs * sp)
        out[6, r] = a * (ct * cp) - g
        # body rates omega = W deta
        w0 = dphi - st * dpsi
        w1 = cp * dtheta + sp * ct * dpsi
        w2 = -sp * dtheta + cp * ct * dpsi
        # domega = I^-1 (tau - omega x I omega)
        d0 = (arm * ut[1, r] - (w1 * iz * w2 - w2 * iy * w1)) / ix
        d1 = (arm * ut[2, r] - (w2 * ix * w0 - w0 * iz * w2)) / iy
        d2 = (k_m * ut[3, r] - (w0 * iy * w1 - w1 * ix * w0)) / iz
        # rhs = domega - dW deta
        r0 = d0 + ct * dtheta * dpsi
        r1 = d1 + sp * dphi * dtheta - (cp * ct * dphi - sp * st * dtheta) * dpsi
        r2 = d2 + cp * dphi * dtheta + (sp * ct * dphi + cp * st * dtheta) * dpsi
        # W^-1 rhs: rows 2-3 form a rotation-like 2x2 block with determinant cos(theta)
        c = (sp * r1 + cp * r2) / ct
        out[7, r] = r0 + st * c
        out[8, r] = cp * r1 - sp * r2
        out[9, r] = c
    return out
