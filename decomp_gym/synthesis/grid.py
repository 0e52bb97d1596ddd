"""Regular grids over a box and multilinear interpolation of tables on them.

A :class:`Grid` covers some of a system's states (``dims``, in system order) with ``num_points`` nodes
per state between the ``limits``. Tables on a grid are flat arrays in C order: the last state varies
fastest, so ``table.reshape(grid.shape)`` indexes it by state.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from . import multilinear

__all__ = ["Grid"]


@dataclass(frozen=True, eq=False)
class Grid:
    """A regular grid over ``limits`` restricted to the states ``dims``.

    Parameters
    ----------
    dims : tuple of int
        System state indices covered by the grid, sorted, non-empty.
    lower, upper : array, shape (d,)
        Box bounds of those states.
    num_points : array of int, shape (d,)
        Nodes per state, at least 2 each.
    """

    dims: tuple[int, ...]
    lower: np.ndarray
    upper: np.ndarray
    num_points: np.ndarray

    def __post_init__(self) -> None:
        dims = tuple(int(i) for i in self.dims)
        if not dims or list(dims) != sorted(set(dims)):
            raise ValueError(f"grid dims must be sorted, distinct and non-empty, got {list(dims)}")
        d = len(dims)
        lower = np.asarray(self.lower, dtype=float).reshape(-1)
        upper = np.asarray(self.upper, dtype=float).reshape(-1)
        num = np.asarray(self.num_points).reshape(-1)
        if lower.shape != (d,) or upper.shape != (d,) or num.shape != (d,):
            raise ValueError(
                f"grid over {d} states needs {d} lower, upper and num_points, got {lower.size}, {upper.size}, {num.size}"
            )
        if np.any(lower >= upper):
            raise ValueError(f"grid needs lower < upper, got lower={lower.tolist()} upper={upper.tolist()}")
        if np.any(num < 2) or np.any(num != np.round(num)):
            raise ValueError(f"grid num_points must be integers >= 2, got {num.tolist()}")
        for name, value in (("lower", lower), ("upper", upper), ("num_points", num.astype(np.int64))):
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        object.__setattr__(self, "dims", dims)

    @classmethod
    def for_states(cls, limits: np.ndarray, num_points: np.ndarray, dims) -> Grid:
        """The grid of a system's ``limits`` (n x 2) and ``num_points`` (n,) over the states ``dims``."""
        dims = tuple(sorted(int(i) for i in dims))
        limits = np.asarray(limits, dtype=float)
        num_points = np.asarray(num_points)
        return cls(dims, limits[list(dims), 0], limits[list(dims), 1], num_points[list(dims)])

    @classmethod
    def for_node(cls, limits: np.ndarray, settings, dims) -> Grid:
        """The grid of a node over the states ``dims`` under :class:`~.settings.Settings` (its :meth:`~.settings.Settings.node_points`)."""
        dims = tuple(sorted(int(i) for i in dims))
        limits = np.asarray(limits, dtype=float)
        return cls(dims, limits[list(dims), 0], limits[list(dims), 1], np.array(settings.node_points(dims)))

    @property
    def ndim(self) -> int:
        """Number of states ``d``."""
        return len(self.dims)

    @property
    def shape(self) -> tuple[int, ...]:
        """Nodes per state."""
        return tuple(int(k) for k in self.num_points)

    @cached_property
    def size(self) -> int:
        """Total number of nodes ``G``."""
        return int(np.prod(self.num_points, dtype=np.int64))

    @cached_property
    def spacing(self) -> np.ndarray:
        """Node spacing per state."""
        return (self.upper - self.lower) / (self.num_points - 1)

    @cached_property
    def strides(self) -> np.ndarray:
        """Flat-index stride per state (C order)."""
        out = np.ones(self.ndim, dtype=np.int64)
        for k in range(self.ndim - 2, -1, -1):
            out[k] = out[k + 1] * self.num_points[k + 1]
        return out

    def axes(self) -> list[np.ndarray]:
        """The node coordinates along each state."""
        return [np.linspace(lo, hi, int(k)) for lo, hi, k in zip(self.lower, self.upper, self.num_points)]

    def points(self) -> np.ndarray:
        """All nodes, shape ``(G, d)``, in flat-index order."""
        mesh = np.meshgrid(*self.axes(), indexing="ij")
        return np.stack([a.reshape(-1) for a in mesh], axis=-1)

    def nearest(self, x) -> int:
        """Flat index of the node nearest to ``x`` (shape ``(d,)``), per state."""
        x = np.asarray(x, dtype=float).reshape(-1)
        if x.shape != (self.ndim,):
            raise ValueError(f"nearest needs a point with {self.ndim} coordinates, got shape {x.shape}")
        sub = np.clip(np.rint((x - self.lower) / self.spacing), 0, self.num_points - 1).astype(np.int64)
        return int(sub @ self.strides)

    def project(self, sub_dims) -> np.ndarray:
        """For a grid over ``sub_dims`` (a subset of ``dims``) with the same axes, the flat index of each node's projection.

        Returns
        -------
        ndarray of int64, shape (G,)
            Entry ``g`` is the node of the smaller grid with the same coordinates as node ``g`` here.
        """
        sub_dims = tuple(sorted(int(i) for i in sub_dims))
        missing = sorted(set(sub_dims) - set(self.dims))
        if missing:
            raise ValueError(
                f"states {missing} are not on this grid (dims {list(self.dims)}); a projection needs a subset"
            )
        pos = [self.dims.index(i) for i in sub_dims]
        sub_num = self.num_points[pos]
        sub_strides = np.ones(len(pos), dtype=np.int64)
        for k in range(len(pos) - 2, -1, -1):
            sub_strides[k] = sub_strides[k + 1] * sub_num[k + 1]
        out = np.zeros(self.shape, dtype=np.int64)
        for k, p in enumerate(pos):
            shape = [1] * self.ndim
            shape[p] = self.shape[p]
            out = out + (np.arange(self.shape[p], dtype=np.int64) * sub_strides[k]).reshape(shape)
        return out.reshape(-1)

    def weights(self, x, dtype=np.float64) -> tuple[np.ndarray, np.ndarray]:
        """Multilinear interpolation stencils at points ``x``.

        Points outside the box are clamped to it.

        Parameters
        ----------
        x : array, shape (..., d)
            Query points in this grid's states.
        dtype : numpy dtype
            Dtype of the weights.

        Returns
        -------
        index : ndarray of int32 (int64 for grids over 2**31 nodes), shape (..., 2**d)
            Flat node indices of the enclosing cell's corners.
        weight : ndarray, shape (..., 2**d)
            Their weights; they are non-negative and sum to 1.
        """
        x = np.asarray(x, dtype=float)
        if x.shape[-1:] != (self.ndim,):
            raise ValueError(f"interpolation points need trailing dimension {self.ndim}, got shape {x.shape}")
        lead = x.shape[:-1]
        index, weight = self.weights_t(x.reshape(-1, self.ndim).T, dtype)
        corners = 2**self.ndim
        return index.T.reshape(lead + (corners,)), weight.T.reshape(lead + (corners,))

    def weights_t(self, x_t, dtype=np.float64) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`weights` in corner-major layout, the fast path.

        Parameters
        ----------
        x_t : array, shape (d, N)
            ``N`` query points, one row per state.

        Returns
        -------
        index, weight : ndarray, shape (2**d, N)
            Row ``c`` is corner ``c``: bit ``k`` of ``c`` set means the upper node along state ``k``.
        """
        x_t = np.ascontiguousarray(x_t, dtype=np.float64)
        if x_t.ndim != 2 or x_t.shape[0] != self.ndim:
            raise ValueError(f"weights_t needs points of shape ({self.ndim}, N), got {x_t.shape}")
        itype = np.int32 if self.size < 2**31 else np.int64
        N = x_t.shape[1]
        index = np.empty((2**self.ndim, N), dtype=itype)
        weight = np.empty((2**self.ndim, N), dtype=dtype)
        multilinear.stencils_t(x_t, self.lower, self._inv_spacing, self._last, self.strides, index, weight)
        return index, weight

    def interpolate_t(self, table: np.ndarray, x_t) -> np.ndarray:
        """Multilinear interpolation of ``table`` (shape ``(G,)``) at ``N`` points ``x_t (d, N)``.

        One compiled pass with the stencils of :meth:`weights_t` (bit for bit), without storing them:
        the fast path for many points. Returns shape ``(N,)`` in the table's dtype.
        """
        table = np.ascontiguousarray(table)
        x_t = np.ascontiguousarray(x_t, dtype=np.float64)
        if x_t.ndim != 2 or x_t.shape[0] != self.ndim:
            raise ValueError(f"interpolate_t needs points of shape ({self.ndim}, N), got {x_t.shape}")
        if table.shape != (self.size,):
            raise ValueError(f"table must have shape ({self.size},), got {table.shape}")
        out = np.empty(x_t.shape[1], dtype=table.dtype)
        return multilinear.interpolate_t(x_t, self.lower, self._inv_spacing, self._last, self.strides, table, out)

    @cached_property
    def _inv_spacing(self) -> np.ndarray:
        return 1.0 / self.spacing

    @cached_property
    def _last(self) -> np.ndarray:
        return self.num_points - 1

    def interpolate(self, table, x) -> np.ndarray:
        """Multilinear interpolation of ``table`` (shape ``(G,)`` or ``grid.shape``, or ``(G, k)``) at ``x (..., d)``.

        Returns an array of shape ``(...)``, or ``(..., k)`` for a table with ``k`` columns.
        """
        table = np.asarray(table)
        if table.shape == self.shape and self.ndim > 1:
            table = table.reshape(-1)
        if table.shape[0] != self.size:
            raise ValueError(f"table must have {self.size} rows (one per grid node), got shape {table.shape}")
        index, weight = self.weights(x)
        if table.ndim == 1:
            return np.einsum("...k,...k->...", table[index], weight)
        return np.einsum("...kc,...k->...c", table[index], weight)
