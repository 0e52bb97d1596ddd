"""The certified optima of the registered systems, shipped as package data (``decomp_gym/data/optima/*.json``).

Each file is the result file of a complete exhaustive search (:mod:`decomp_gym.exhaustive_search`) without
its resume blocks, made by the command it records (``decomp-gym exhaustive SYSTEM --top 10 --out FILE``, then
``python benchmarks/certified_optima.py FILE``): the system's fingerprint, the count of trees covered, the top
10 trees by ``F`` (notation, JSON form, key, ``F``, ``err_lqr``, ``F_comp``, ``F_err``) and the Pareto set.
Benchmarks and the splitting MDP's leaderboard score a search by ``F_opt / F_best`` against it (docs/mdp.md).

:func:`certified_optimum` reads one and checks that it still describes the system as registered: the same
fingerprint (definition and block plan) and a complete search.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from importlib import resources

from .estimate.scored import ScoredTree
from .exhaustive_search import LEGACY_FORMATS, fingerprint
from .fileformat import check_format
from .systems import ControlProblem, get_system
from .tree import InputTree

__all__ = ["OPTIMUM_RTOL", "CertifiedOptimum", "certified_optimum", "certified_systems"]

#: A search "reaches" the optimum when its best ``F`` is within this relative distance of ``F_opt``.
OPTIMUM_RTOL = 1e-9


@dataclass(frozen=True)
class CertifiedOptimum:
    """The certified best decompositions of one system.

    Attributes
    ----------
    system : str
        The registered name.
    fitness : float
        ``F_opt``, the least ``F`` over all ``N(n, m)`` decompositions.
    top : tuple of ScoredTree
        The exhaustive search's best trees, best first (``top[0].fitness == fitness``).
    keys : tuple of str
        ``tree.key().hex()`` of each of ``top``.
    count : int
        Trees the search covered (``N(n, m)``).
    fingerprint : str
        :func:`decomp_gym.exhaustive_search.fingerprint` of the system searched.
    command : str
        The command that makes the file again.
    """

    system: str
    fitness: float
    top: tuple[ScoredTree, ...]
    keys: tuple[str, ...]
    count: int
    fingerprint: str
    command: str

    @property
    def optimal(self) -> tuple[ScoredTree, ...]:
        """The trees of ``top`` whose ``F`` is the optimum (within :data:`OPTIMUM_RTOL`); ties are common."""
        return tuple(t for t in self.top if self.reached(t.fitness))

    def reached(self, fitness: float) -> bool:
        """Whether a best ``F`` of ``fitness`` is the optimum, within :data:`OPTIMUM_RTOL`."""
        return fitness <= self.fitness * (1 + OPTIMUM_RTOL)

    def score(self, fitness: float) -> float:
        """The normalised score ``F_opt / F_best`` in ``[0, 1]`` (1: the optimum; 0 when nothing was found)."""
        if not fitness > 0 or not math.isfinite(fitness):
            return 0.0
        return min(1.0, self.fitness / fitness)


def _files():
    return resources.files("decomp_gym").joinpath("data", "optima")


def certified_systems() -> tuple[str, ...]:
    """The systems with a shipped certified optimum, sorted."""
    return tuple(sorted(p.name[: -len(".json")] for p in _files().iterdir() if p.name.endswith(".json")))


def certified_optimum(system: ControlProblem | str) -> CertifiedOptimum:
    """The shipped certified optimum of ``system`` (a registered name or its ``ControlProblem``).

    Raises
    ------
    ValueError
        If no optimum is shipped for the system, or the shipped file no longer describes it (its fingerprint
        differs from the system's: the definition or the enumeration changed) or is not of a complete search.
    """
    problem = get_system(system) if isinstance(system, str) else system
    if not isinstance(problem, ControlProblem):
        raise TypeError(f"system must be a ControlProblem or a registered name, got {type(system).__name__}")
    known = certified_systems()
    if problem.name not in known:
        raise ValueError(f"no certified optimum is shipped for system {problem.name!r}; shipped: {list(known)}")
    data = json.loads(_files().joinpath(f"{problem.name}.json").read_text(encoding="utf-8"))
    where = f"decomp_gym/data/optima/{problem.name}.json"
    check_format(data, "exhaustive", (1,), where, legacy=LEGACY_FORMATS)
    if data.get("fingerprint") != fingerprint(problem):
        raise ValueError(
            f"{where} is not a certified optimum of {problem.name!r} as registered now (fingerprint"
            f" {data.get('fingerprint')!r}, the system's {fingerprint(problem)!r}); make it again with the command it"
            f" records: {data.get('command')!r}"
        )
    if not data.get("complete") or data.get("count") != data.get("total"):
        raise ValueError(f"{where} is not of a complete search ({data.get('count')} of {data.get('total')} trees)")
    top = tuple(
        ScoredTree.of(
            InputTree.from_json(item["tree_json"], problem),
            _estimate(item),
            problem,
        )
        for item in data["top"]
    )
    return CertifiedOptimum(
        system=problem.name,
        fitness=float(data["top"][0]["fitness"]),
        top=top,
        keys=tuple(item["key"] for item in data["top"]),
        count=int(data["count"]),
        fingerprint=str(data["fingerprint"]),
        command=str(data["command"]),
    )


def _estimate(item: dict):
    from .estimate import Estimate

    return Estimate(float(item["err_lqr"]), float(item["f_comp"]), float(item["f_err"]), float(item["fitness"]))
