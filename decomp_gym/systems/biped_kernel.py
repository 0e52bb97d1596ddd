"""Compiled (numba) state derivative of the biped on real batches, state-major.

The same equations as :func:`~decomp_gym.systems.biped_model.biped_dynamics` (docs/spec.md section 3), per sample.
"""

from __future__ import annotations

import math

from numba import njit

__all__ = ["biped_rates"]


@njit(cache=True, error_model="numpy")
def biped_rates(xt, ut, p, out):
    """State derivatives, state-major: column ``i`` of ``out`` is ``f(xt[:, i], ut[:, i])``.

    Parameters
    ----------
    xt : ndarray of float64, shape (6, N)
        States ``l_r, alpha_r, dx, dz, theta, dtheta``.
    ut : ndarray of float64, shape (4, N)
        Inputs ``F_r, F_l, tau_r, tau_l``.
    p : ndarray of float64, shape (6,)
        ``m, I, d, df, l0, g``.
    out : ndarray of float64, shape (6, N)
        Written with the derivatives; returned.
    """
    m, inertia, d, df, l0, g = p[0], p[1], p[2], p[3], p[4], p[5]
    for r in range(xt.shape[1]):
        l_r, a, dx, dz, th, dth = xt[0, r], xt[1, r], xt[2, r], xt[3, r], xt[4, r], xt[5, r]
        ca, sa = math.cos(a), math.sin(a)
        hx0 = l_r * ca + df
        hz0 = l_r * sa
        l_l = math.sqrt(hx0 * hx0 + hz0 * hz0)
        ca_l = hx0 / l_l
        sa_l = (1.0 if hz0 >= 0 else -1.0) * hz0 / l_l
        on_r = 1.0 if l_r <= l0 else 0.0
        on_l = 1.0 if l_l <= l0 else 0.0
        F_r, tau_r = ut[0, r] * on_r, ut[2, r] * on_r
        F_l, tau_l = ut[1, r] * on_l, ut[3, r] * on_l
        cth, sth = math.cos(th), math.sin(th)
        Fo_r = tau_r / l_r
        Fo_l = tau_l / l_l
        hx = dx + d * cth * dth
        hz = dz + d * sth * dth
        out[0, r] = hx * ca + hz * sa
        out[1, r] = (-hx * sa + hz * ca) / l_r
        out[2, r] = (F_r * ca + Fo_r * sa + F_l * ca_l + Fo_l * sa_l) / m
        out[3, r] = (F_r * sa - Fo_r * ca + F_l * sa_l - Fo_l * ca_l) / m - g
        out[4, r] = dth
        cos_r, sin_r = ca * cth + sa * sth, sa * cth - ca * sth
        cos_l, sin_l = ca_l * cth + sa_l * sth, sa_l * cth - ca_l * sth
        out[5, r] = (Fo_r * (l_r + d * sin_r) + Fo_l * (l_l + d * sin_l) + d * F_r * cos_r + d * F_l * cos_l) / inertia
    return out
