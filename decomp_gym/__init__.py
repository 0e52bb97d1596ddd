"""decomp_gym: policy decomposition for optimal control.

Importing the package registers the Gymnasium env ids; it loads neither MuJoCo nor torch until an
env is made. The curated API below loads on first use (a module ``__getattr__``)::

    from decomp_gym import get_system, Evaluator, exhaustive, solve, rollout, search

- systems: :func:`get_system`, :func:`register_system`, :func:`available_systems`, :class:`ControlProblem`
- trees: :class:`InputTree`, :class:`Node`, :func:`parse_tree`, :func:`count`, :func:`enumerate_all`,
  :func:`sample_uniform`
- estimate: :class:`Evaluator`, :class:`Estimate`, :class:`ScoredTree`, :func:`exhaustive`
- search: :func:`search` (a named method: ``"ga"``, ``"random"``, ``"nsga2"``, ``"mcts"``)
- synthesis and closed loop: :func:`solve`, :class:`DecomposedPolicy`, :func:`rollout`, :func:`simulate_one`,
  :func:`lqr_policy`
- the whole workflow: :func:`design` (candidates, budget, screen, solve, verify, choose, report)
"""

from __future__ import annotations

import importlib

from .envs.registration import register_envs

register_envs()

#: Public name -> module it lives in (imported when the name is first used).
_LAZY: dict[str, str] = {
    "ControlProblem": "decomp_gym.systems",
    "available_systems": "decomp_gym.systems",
    "get_system": "decomp_gym.systems",
    "register_system": "decomp_gym.systems",
    "InputTree": "decomp_gym.tree",
    "Names": "decomp_gym.tree",
    "Node": "decomp_gym.tree",
    "parse_tree": "decomp_gym.tree",
    "count": "decomp_gym.combinatorics",
    "enumerate_all": "decomp_gym.combinatorics",
    "sample_uniform": "decomp_gym.combinatorics",
    "Estimate": "decomp_gym.estimate",
    "Evaluator": "decomp_gym.estimate",
    "ScoredTree": "decomp_gym.estimate",
    "exhaustive": "decomp_gym.exhaustive_search",
    "search": "decomp_gym.agents",
    "DecomposedPolicy": "decomp_gym.synthesis",
    "solve": "decomp_gym.synthesis",
    "lqr_policy": "decomp_gym.closedloop",
    "rollout": "decomp_gym.closedloop",
    "simulate_one": "decomp_gym.closedloop",
    "warm_up": "decomp_gym.warmup",
    "design": "decomp_gym.workflow",
}

__all__ = sorted(_LAZY)
__version__ = "0.2.0"


def __getattr__(name: str):
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value  # later look-ups skip this hook
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
