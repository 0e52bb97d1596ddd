"""One compiled entry point to the systems' compiled state derivatives, chosen by a kernel id.

A system's dynamics object that has a compiled twin says so with ``compiled() -> (name, params)``;
:func:`kernel_of` maps that to ``(kind, params)`` and :func:`rates` (inlined into the caller's
numba loop) calls the kernel of that kind on state-major batches.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .arm_kernel import arm_rates
from .biped_kernel import biped_rates
from .linear_kernel import linear_rates
from .quadcopter_kernel import quadcopter_rates

__all__ = ["KERNELS", "kernel_of", "rates"]

#: The compiled kernels :func:`rates` knows, by the name ``dynamics.compiled()`` returns.
KERNELS = {"arm": 0, "quadcopter": 1, "biped": 2, "linear": 3}


def kernel_of(dynamics) -> tuple[int, np.ndarray] | None:
    """``(kind, params)`` when ``dynamics`` has a compiled twin that :func:`rates` knows, else None."""
    probe = getattr(dynamics, "compiled", None)
    if probe is None:
        return None
    name, params = probe()
    if name not in KERNELS:
        return None
    return KERNELS[name], np.ascontiguousarray(params, dtype=np.float64)


@njit(inline="always")
def rates(kind, params, xt, ut, out):
    """``out = f(xt, ut)`` (state-major, ``(n, N)`` and ``(m, N)``) by the kernel of ``kind``."""
    if kind == 0:
        n = ut.shape[0]
        arm_rates(xt, ut, params[: n * n].reshape((n, n)), params[n * n : n * n + n], params[n * n + n], out)
    elif kind == 1:
        quadcopter_rates(xt, ut, params, out)
    elif kind == 2:
        biped_rates(xt, ut, params, out)
    else:
        linear_rates(xt, ut, params, out)
