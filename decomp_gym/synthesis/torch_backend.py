"""Bellman sweeps in PyTorch, for a GPU (``Settings(array_backend="torch", device="cuda")``).

Only the policy evaluation runs here (for either solver: :class:`TorchSweeps` for the paper scheme,
:func:`evaluate_to_tolerance` for the semi-Lagrangian one); the dynamics and the policy improvement
stay in numpy (the systems' ``f`` is numpy code). The stencils live on the device and are updated row-wise when the
policy changes; the value crosses to the host once per evaluation. Same interface and, up to
round-off, the same result as :class:`~decomp_gym.synthesis.paper_sweeps.NumpySweeps`.
"""

from __future__ import annotations

import numpy as np

__all__ = ["TorchSweeps", "evaluate_to_tolerance"]


class TorchSweeps:
    """Policy evaluation ``V <- c + P V`` with a gather and a row sum on a torch device.

    Parameters
    ----------
    index : ndarray of int, shape (G, K)
    weight : ndarray, shape (G, K)
        Corner weights times ``gamma``, zero on the goal row.
    cost : ndarray, shape (G,)
    device : str
        A torch device, e.g. ``"cpu"`` or ``"cuda"``.
    """

    def __init__(self, index: np.ndarray, weight: np.ndarray, cost: np.ndarray, device: str = "cpu") -> None:
        try:
            import torch
        except ImportError:  # pragma: no cover - torch is optional
            raise ValueError(
                "array_backend 'torch' needs PyTorch; install torch or use array_backend='numpy'"
            ) from None
        self.torch = torch
        try:
            self.device = torch.device(device)
            torch.empty(1, device=self.device)
        except (RuntimeError, AssertionError) as exc:
            raise ValueError(f"torch device {device!r} is not usable here: {exc}") from None
        self.dtype = weight.dtype
        self.size = index.shape[0]
        self.index = torch.as_tensor(np.asarray(index, dtype=np.int64), device=self.device)
        self.weight = torch.as_tensor(np.ascontiguousarray(weight), device=self.device)
        self.cost = torch.as_tensor(np.ascontiguousarray(cost, dtype=self.dtype), device=self.device)

    def set_rows(self, rows: np.ndarray, index: np.ndarray, weight: np.ndarray, cost: np.ndarray) -> None:
        """Replace the stencils and costs of grid nodes ``rows``."""
        torch = self.torch
        where = torch.as_tensor(np.asarray(rows, dtype=np.int64), device=self.device)
        self.index[where] = torch.as_tensor(np.asarray(index, dtype=np.int64), device=self.device)
        self.weight[where] = torch.as_tensor(np.asarray(weight, dtype=self.dtype), device=self.device)
        self.cost[where] = torch.as_tensor(np.asarray(cost, dtype=self.dtype), device=self.device)

    def apply(self, value):
        """One sweep on a device tensor."""
        return self.cost + (value[self.index] * self.weight).sum(dim=1)

    def run(self, value: np.ndarray, max_sweeps: int, gtol: float | None) -> tuple[np.ndarray, int]:
        """Sweep until ``max|dV| < gtol`` or ``max_sweeps`` sweeps; returns the value (numpy) and the sweeps done."""
        torch = self.torch
        v = torch.as_tensor(np.ascontiguousarray(value, dtype=self.dtype), device=self.device)
        done = max_sweeps
        for sweep in range(1, max_sweeps + 1):
            new = self.apply(v)
            if gtol is not None and float((new - v).abs().max()) < gtol:
                v = new
                done = sweep
                break
            v = new
        return v.cpu().numpy(), done


def evaluate_to_tolerance(
    index: np.ndarray,
    weight: np.ndarray,
    cost: np.ndarray,
    value: np.ndarray,
    rtol: float,
    max_sweeps: int,
    device: str = "cpu",
) -> tuple[np.ndarray, int, float]:
    """Jacobi sweeps ``V <- c + P V`` on a torch device until a sweep changes no value by ``rtol * max|V|``.

    The semi-Lagrangian solver's evaluation (:func:`~decomp_gym.synthesis.sl_sweeps.evaluate`) on a
    device: the stencils are copied over once per evaluation, the value comes back once.

    Parameters
    ----------
    index : ndarray of int, shape (G, C)
    weight : ndarray, shape (G, C)
        Corner weights times the step's discount.
    cost : ndarray, shape (G,)
    value : ndarray, shape (G,)
        Start value.
    rtol : float
    max_sweeps : int
    device : str

    Returns
    -------
    value : ndarray, shape (G,)
        In ``weight``'s dtype.
    sweeps : int
    change : float
        The last sweep's largest change relative to ``max|V|``.
    """
    sweeps = TorchSweeps(index, weight, cost, device=device)
    torch = sweeps.torch
    v = torch.as_tensor(np.ascontiguousarray(value, dtype=sweeps.dtype), device=sweeps.device)
    change, done = float("inf"), max_sweeps
    for sweep in range(1, max_sweeps + 1):
        new = sweeps.apply(v)
        scale = float(new.abs().max()) if new.numel() else 0.0
        change = float((new - v).abs().max()) / scale if scale > 0 else 0.0
        v = new
        if not np.isfinite(change) or change < rtol:
            done = sweep
            break
    return v.cpu().numpy(), done, change
