"""Compiled (numba) kernels of the estimator: :mod:`.lyapunov` (block-triangular Lyapunov solves and value
errors) and :mod:`.care` (reduced CARE gains by doubling). Private: :mod:`decomp_gym.linalg` and the
Evaluator call them with their fallbacks.

Numba's cache tracks each module's own source only: after editing a kernel in :mod:`.lyapunov` that
:mod:`.care` calls, clear ``__pycache__`` so the caller recompiles.
"""

__all__ = []
