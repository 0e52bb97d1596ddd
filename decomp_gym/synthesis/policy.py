"""A decomposed policy: one lookup table per input over its node's states, callable on states.

Files are ``.npz`` archives read with ``np.load(..., allow_pickle=False)``: a ``header`` entry (JSON
text: format, system name, tree JSON, settings, seed, completeness and per-node statistics) and
``policy_<i>`` (G_i x k_i) and ``value_<i>`` (G_i,) arrays for the ``i``-th solved node of the header's
``nodes`` list. They are written atomically (a temporary file in the same folder, then ``os.replace``).
"""

from __future__ import annotations

import json
import math
import os
import stat
import zipfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .._echo import echo, echo_path, excerpt
from .._memory import check_memory
from .._validate import is_int
from ..fileformat import json_number, read_number
from ..io import atomic_path, file_kind
from ..systems.problem import ControlProblem
from ..tree import InputTree, Node, parse_tree
from .grid import Grid
from .node import NodeSolution
from .settings import Settings

__all__ = ["DecomposedPolicy", "FORMAT", "VERSION", "MAX_HEADER_BYTES"]

FORMAT = "decomp_gym.policy"
VERSION = 1


@dataclass(frozen=True, eq=False)
class DecomposedPolicy:
    """The solved tables of an input-tree, possibly partial (an interrupted solve).

    Attributes
    ----------
    system : ControlProblem
    tree : InputTree
        The decomposition (or :meth:`InputTree.undecomposed` for the joint policy).
    settings : Settings
        How the tables were computed.
    solutions : tuple of NodeSolution
        The solved nodes, in the tree's solve order (child-first).
    seed : int or None
        The seed, when the solve was seeded with an integer.
    """

    system: ControlProblem
    tree: InputTree
    settings: Settings
    solutions: tuple[NodeSolution, ...]
    seed: int | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "solutions", tuple(self.solutions))
        by_inputs = {node.inputs: node for node in self.tree.nodes}
        seen: set[tuple[int, ...]] = set()
        for sol in self.solutions:
            node = by_inputs.get(sol.inputs)
            if node is None:
                raise ValueError(f"solution for inputs {list(sol.inputs)} matches no node of the tree")
            if sol.inputs in seen:
                raise ValueError(
                    f"two solutions for the node with inputs {list(sol.inputs)}: each node is solved at most once"
                )
            seen.add(sol.inputs)
            if sol.grid.dims != node.subtree_states:
                raise ValueError(
                    f"solution for inputs {list(sol.inputs)} is over states {list(sol.grid.dims)}; its node's subtree has {list(node.subtree_states)}"
                )
            if sol.policy.shape != (sol.grid.size, len(sol.inputs)) or sol.value.shape != (sol.grid.size,):
                raise ValueError(
                    f"solution for inputs {list(sol.inputs)} has tables of shapes {sol.policy.shape} and {sol.value.shape}; the grid has {sol.grid.size} nodes"
                )

    # ---- structure ---------------------------------------------------------------------------------

    @property
    def complete(self) -> bool:
        """Whether every node of the tree is solved, each exactly once."""
        return {sol.inputs for sol in self.solutions} == {node.inputs for node in self.tree.nodes}

    def finished_nodes(self) -> list[Node]:
        """The solved nodes, in solve order."""
        solved = {sol.inputs for sol in self.solutions}
        return [node for node in self.tree.solve_order if node.inputs in solved]

    def missing_nodes(self) -> list[Node]:
        """The nodes without tables, in solve order."""
        solved = {sol.inputs for sol in self.solutions}
        return [node for node in self.tree.solve_order if node.inputs not in solved]

    def solution_for(self, node_or_input) -> NodeSolution:
        """The solution of a node (a :class:`Node`) or of the node holding an input (index or name)."""
        if isinstance(node_or_input, Node):
            key = node_or_input.inputs
        else:
            j = self.system.input_index(node_or_input) if isinstance(node_or_input, str) else int(node_or_input)
            key = self.tree.node_of_input(j).inputs
        for sol in self.solutions:
            if sol.inputs == key:
                return sol
        raise ValueError(f"node with inputs {[self.system.input_names[j] for j in key]} is not solved in this policy")

    @property
    def num_parameters(self) -> int:
        """Policy table entries, ``sum_v |U_v| prod num_points[X^_v]``."""
        return sum(sol.policy.size for sol in self.solutions)

    @property
    def seconds(self) -> float:
        """Total solve time of the solved nodes."""
        return float(sum(sol.seconds for sol in self.solutions))

    def summary(self) -> list[dict]:
        """Per solved node: inputs and states by name, grid size, iterations, sweeps, converged, seconds,
        the last policy change (fraction of the inputs' ranges), value residual and improvements in whole-grid
        searches (``None`` if unknown)."""
        names_u, names_x = self.system.input_names, self.system.state_names
        return [
            {
                "inputs": [names_u[j] for j in sol.inputs],
                "states": [names_x[i] for i in sol.grid.dims],
                "grid_points": sol.grid.size,
                "iterations": sol.iterations,
                "sweeps": sol.sweeps,
                "converged": sol.converged,
                "seconds": sol.seconds,
                "policy_change": json_number(float(sol.policy_change)),
                "value_residual": json_number(float(sol.value_residual)),
                "improvements": json_number(float(sol.improvements)),
            }
            for sol in self.solutions
        ]

    # ---- evaluation --------------------------------------------------------------------------------

    def _check_complete(self) -> None:
        if not self.complete:
            missing = [[self.system.input_names[j] for j in node.inputs] for node in self.missing_nodes()]
            raise ValueError(f"policy is incomplete (an interrupted solve): nodes with inputs {missing} have no tables")

    def __call__(self, x) -> np.ndarray:
        """Inputs at states ``x (..., n)``: each node's tables interpolated on its states, clipped to ``lims``.

        Raises
        ------
        ValueError
            If the policy is incomplete or ``x`` has the wrong trailing dimension.
        """
        self._check_complete()
        x = np.asarray(x, dtype=float)
        if x.shape[-1:] != (self.system.n,):
            raise ValueError(f"states must have trailing dimension n={self.system.n}, got shape {x.shape}")
        u = np.full(x.shape[:-1] + (self.system.m,), np.nan)  # every input is written below (complete)
        for sol in self.solutions:
            u[..., list(sol.inputs)] = sol.actions(x)
        return np.clip(u, self.system.lims[:, 0], self.system.lims[:, 1])

    def as_callable(self, env=None, *, normalized: bool | None = None, dtype=None):
        """This policy as an env's callable, observation -> action, for RL users (:mod:`decomp_gym.policies`).

        Parameters
        ----------
        env : gymnasium.Env, optional
            A control env of this policy's system: its ``normalize_actions`` and action dtype set the
            defaults of ``normalized`` and ``dtype``.
        normalized : bool, optional
            Actions in ``[-1, 1]`` (:func:`~decomp_gym.policies.input_to_unit`) instead of physical units.
        dtype : optional
            dtype of the actions (``float64`` by default).

        Returns
        -------
        decomp_gym.policies.EnvPolicy
            Callable on one observation or a batch, with SB3's ``predict``.

        Raises
        ------
        ValueError
            If the policy is incomplete, or ``env`` simulates another system.
        """
        from ..policies import for_env

        self._check_complete()
        return for_env(self, env, normalized=normalized, dtype=dtype)

    def node_value(self, node_or_input, x) -> np.ndarray:
        """The DP value of a node's subsystem at states ``x (..., n)`` (interpolated on its states)."""
        sol = self.solution_for(node_or_input)
        x = np.asarray(x, dtype=float)
        return sol.grid.interpolate(sol.value, x[..., list(sol.grid.dims)])

    # ---- files -------------------------------------------------------------------------------------

    def header(self) -> dict:
        """The JSON header written by :meth:`save`."""
        return {
            "format": FORMAT,
            "version": VERSION,
            "system": self.system.name,
            "tree": self.tree.to_json(self.system),
            "notation": self.tree.notation(self.system),
            "undecomposed": not self.tree.is_decomposition,
            "settings": self.settings.to_dict(),
            "seed": self.seed,
            "complete": self.complete,
            "finished_nodes": [_node_label(node, self.system) for node in self.finished_nodes()],
            "nodes": self.summary(),
        }

    def save(self, path) -> Path:
        """Write the policy to ``path`` (``.npz``) atomically; returns the path."""
        path = Path(path)
        arrays = {"header": np.array(json.dumps(self.header()))}
        for i, sol in enumerate(self.solutions):
            arrays[f"policy_{i}"] = sol.policy
            arrays[f"value_{i}"] = sol.value
        with atomic_path(path) as tmp, open(tmp, "wb") as handle:
            np.savez_compressed(handle, **arrays)
        return path

    @classmethod
    def read_header(cls, path) -> dict:
        """The JSON header of a policy file, without building the policy."""
        with _open(path) as data:
            return _parse_header(data, path)

    @classmethod
    def load(cls, path, system: ControlProblem | None = None) -> DecomposedPolicy:
        """Read a policy written by :meth:`save`.

        Parameters
        ----------
        path : path-like
        system : ControlProblem, optional
            The system; by default the registered system named in the header (a file never imports a
            ``module:attribute`` it names). Pass it for a system that is not in the registry.

        Raises
        ------
        ValueError
            If the file is not a policy file, names another system (or, without ``system``, a system
            that is not registered), or a field of its header or its tables does not fit the system.
        """
        with _open(path) as data:
            header = _parse_header(data, path)
            return cls._from(data, header, path, system)

    @classmethod
    def _from(cls, data, header: dict, path, system: ControlProblem | None) -> DecomposedPolicy:
        where = f"policy file {echo_path(path)}"
        name = _field(header, "system", str, where)
        if system is None:
            from ..systems import registered_system

            system = registered_system(name, where, "pass the system to DecomposedPolicy.load(path, system)")
        elif system.name != name:
            raise ValueError(f"{where} is for system {echo(name)}, not {echo(system.name)}")
        try:
            if _field(header, "undecomposed", bool, where, default=False):
                tree = InputTree.undecomposed(system.n, system.m)
            else:
                tree = parse_tree(_field(header, "tree", (list, str), where), system)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{where}: its tree is not a tree of {system.name} ({excerpt(str(exc))})") from None
        try:
            settings = Settings.from_dict(_field(header, "settings", dict, where))
            settings.check(system)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{where}: its settings are not valid solver settings ({excerpt(str(exc))})") from None
        seed = header.get("seed")
        if seed is not None and not is_int(seed):
            raise ValueError(f"{where}: its seed must be an integer or null, got {echo(seed)}")
        nodes = _field(header, "nodes", list, where)
        if len(nodes) > len(tree.nodes):
            raise ValueError(f"{where} lists {len(nodes)} solved nodes; its tree has {len(tree.nodes)}")
        solutions = []
        for i, info in enumerate(nodes):
            node = f"{where}: node {i} of its header"
            info = _field({"node": info}, "node", dict, node)
            inputs = tuple(sorted(_names(info, "inputs", system.input_names, node)))
            dims = tuple(sorted(_names(info, "states", system.state_names, node)))
            grid = Grid.for_node(system.limits, settings, dims)
            policy = _table(data, f"policy_{i}", (grid.size, len(inputs)), path)
            value = _table(data, f"value_{i}", (grid.size,), path)
            solutions.append(
                NodeSolution(
                    inputs=inputs,
                    grid=grid,
                    policy=np.asarray(policy, dtype=float),
                    value=np.asarray(value, dtype=float),
                    iterations=_count(info, "iterations", node),
                    sweeps=_count(info, "sweeps", node),
                    converged=_field(info, "converged", bool, node),
                    seconds=_figure(info, "seconds", node, required=True),
                    policy_change=_figure(info, "policy_change", node),
                    value_residual=_figure(info, "value_residual", node),
                    improvements=_figure(info, "improvements", node),
                )
            )
        _check_node_order(nodes, tree, system, where)
        try:
            return cls(system, tree, settings, tuple(solutions), seed)
        except ValueError as exc:
            raise ValueError(f"{where}: {exc}") from None


_MISSING = object()


def _field(header: dict, key: str, kind, where: str, default=_MISSING):
    """``header[key]`` if it is of type ``kind`` (a ``bool`` is not an ``int``), else ``ValueError`` naming it."""
    if key not in header:
        if default is not _MISSING:
            return default
        raise ValueError(f"{where} lacks the field {key!r}")
    value = header[key]
    kinds = kind if isinstance(kind, tuple) else (kind,)
    if not isinstance(value, kinds) or (isinstance(value, bool) and bool not in kinds):
        expected = " or ".join(k.__name__ for k in kinds)
        raise ValueError(f"{where}: field {key!r} must be {expected}, got {echo(value)}")
    return value


def _names(info: dict, key: str, known: tuple[str, ...], where: str) -> list[int]:
    """The indices of the names listed under ``key``: a non-empty list of distinct names among ``known``."""
    names = _field(info, key, list, where)
    if not names or any(not isinstance(v, str) or v not in known for v in names) or len(set(names)) != len(names):
        raise ValueError(f"{where}: {key!r} must list distinct names among {list(known)}, got {echo(names)}")
    return [known.index(v) for v in names]


def _count(info: dict, key: str, where: str) -> int:
    value = _field(info, key, int, where)
    if value < 0:
        raise ValueError(f"{where}: field {key!r} must be a non-negative integer, got {value}")
    return value


def _figure(info: dict, key: str, where: str, *, required: bool = False) -> float:
    """A non-negative number of the header; unless ``required`` also ``"inf"``, or ``"nan"`` (unknown), which files
    written before the one JSON encoding hold as ``null`` or leave out."""
    value = info.get(key) if not required else _field(info, key, (int, float), where)
    if value is None:
        return float("nan")
    rule = "a finite number >= 0" if required else 'a number >= 0, "inf", "nan" or null'
    try:
        number = read_number(key, value, allowed=() if required else ("inf", "nan"))
    except ValueError:
        raise ValueError(f"{where}: field {key!r} must be {rule}, got {echo(value)}") from None
    if number < 0:
        raise ValueError(f"{where}: field {key!r} must be {rule}, got {echo(value)}")
    return number


def _check_node_order(nodes: list, tree: InputTree, system: ControlProblem, where: str) -> None:
    """The header lists its nodes in the tree's solve order (as :meth:`DecomposedPolicy.save` writes them).

    Table ``i`` belongs to the header's node ``i``; nodes listed in another order (a hand-edited header) would
    hand two nodes of equal grids each other's tables, which no shape check can see.
    """
    order = {node.inputs: i for i, node in enumerate(tree.solve_order)}
    positions = []
    for info in nodes:
        inputs = tuple(sorted(system.input_index(name) for name in info["inputs"]))
        if inputs not in order:
            names = [system.input_names[j] for j in inputs]
            raise ValueError(f"{where}: its node with inputs {names} is not a node of its tree")
        positions.append(order[inputs])
    if len(set(positions)) < len(positions):
        return  # a node listed twice: the constructor names it (each node is solved at most once)
    if any(b < a for a, b in zip(positions, positions[1:])):
        listed = [_node_label(tree.solve_order[i], system) for i in positions]
        expected = [_node_label(node, system) for node in tree.solve_order]
        raise ValueError(
            f"{where}: its nodes are listed as {listed}, not in the tree's solve order {expected}, so its "
            "tables cannot be matched to them"
        )


def _node_label(node: Node, system: ControlProblem) -> str:
    label = ", ".join(system.input_names[j] for j in node.inputs)
    args = ", ".join(system.state_names[i] for i in node.subtree_states)
    return f"pi_{{{label}}}({args})"


MAX_HEADER_BYTES = 16 << 20
"""Largest header entry read (uncompressed)."""


@contextmanager
def _open(path) -> Iterator[np.lib.npyio.NpzFile]:
    """``np.load(path, allow_pickle=False)``, with a damaged or non-zip file reported as ``ValueError``.

    Only a regular file is opened: a FIFO or a device would block the read or never end.
    """
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        raise FileNotFoundError(f"no policy file at {echo_path(path)}") from None
    if not stat.S_ISREG(mode):
        raise ValueError(f"policy file {echo_path(path)} is {file_kind(mode)}, not a regular file")
    try:
        data = np.load(path, allow_pickle=False)
    except (EOFError, zipfile.BadZipFile, ValueError, OSError) as exc:
        if isinstance(exc, FileNotFoundError):
            raise
        raise ValueError(
            f"{echo_path(path)} is not a policy file (.npz): {excerpt(f'{type(exc).__name__}: {exc}')}"
        ) from None
    if not isinstance(data, np.lib.npyio.NpzFile):
        raise ValueError(f"{echo_path(path)} is not a policy file: it holds one array, not an .npz archive")
    with data:
        yield data


def _entry(data, name: str, path, limit: int) -> np.ndarray:
    """One array of the archive, read only if its uncompressed size is at most ``limit`` bytes."""
    key = name if name in data.files else None
    if key is None:
        raise ValueError(f"policy file {echo_path(path)} lacks the entry {name!r}")
    try:
        size = data.zip.getinfo(f"{key}.npy").file_size
        if size > limit:
            raise ValueError(
                f"policy file {echo_path(path)}: entry {name!r} unpacks to {size} bytes, more than the {limit} its header allows"
            )
        with data.zip.open(f"{key}.npy") as handle:  # the array's own header, before numpy allocates its shape
            version = np.lib.format.read_magic(handle)
            read = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
            shape, _, dtype = read(handle)
        if dtype.hasobject or math.prod(shape) * dtype.itemsize > limit:
            raise ValueError(
                f"policy file {echo_path(path)}: entry {name!r} declares shape {shape} of {dtype}, more than the {limit} bytes "
                "its header allows"
            )
        return data[key]
    except (ValueError, EOFError, zipfile.BadZipFile, OSError, MemoryError) as exc:
        if isinstance(exc, ValueError) and str(exc).startswith("policy file"):
            raise
        raise ValueError(
            f"policy file {echo_path(path)}: entry {name!r} is damaged ({excerpt(f'{type(exc).__name__}: {exc}')})"
        ) from None


def _table(data, name: str, shape: tuple[int, ...], path) -> np.ndarray:
    """A float table of the given shape, finite everywhere (checked before it is unpacked)."""
    check_memory(
        8 * math.prod(shape),
        f"table {name} of policy file {echo_path(path)}",
        "re-solve on a coarser grid (--num-points)",
    )
    table = _entry(data, name, path, 1024 + 8 * math.prod(shape))
    if table.shape != shape or table.dtype.kind not in "fiu":
        raise ValueError(
            f"policy file {echo_path(path)}: {name} has shape {table.shape} and dtype {table.dtype}; its grid needs a float "
            f"table of shape {shape}"
        )
    table = np.asarray(table, dtype=float)
    if not np.all(np.isfinite(table)):
        raise ValueError(f"policy file {echo_path(path)}: {name} holds NaN or infinite entries")
    return table


def _parse_header(data, path) -> dict:
    if "header" not in data.files:
        raise ValueError(f"{echo_path(path)} is not a decomp_gym policy file: it has no header entry")
    raw = _entry(data, "header", path, MAX_HEADER_BYTES)
    if raw.shape != () or raw.dtype.kind != "U":
        raise ValueError(f"{echo_path(path)} is not a decomp_gym policy file: its header is not one string")
    try:
        header = json.loads(str(raw))
    except (json.JSONDecodeError, RecursionError) as exc:
        raise ValueError(f"{echo_path(path)} has a header that is not JSON: {type(exc).__name__}") from None
    if not isinstance(header, dict):
        raise ValueError(
            f"{echo_path(path)} is not a decomp_gym policy file: its header is {type(header).__name__}, not an object"
        )
    if header.get("format") != FORMAT:
        raise ValueError(
            f"{echo_path(path)} is not a decomp_gym policy file (format {echo(header.get('format'))}, expected {FORMAT!r})"
        )
    if header.get("version") != VERSION:
        raise ValueError(
            f"{echo_path(path)} has policy format version {echo(header.get('version'))}; this version reads {VERSION}"
        )
    return header
