"""Policy synthesis by dynamic programming on lookup tables (docs/spec.md section 4).

``solve(system, tree)`` computes one table per input over its node's states, child-first (by the
semi-Lagrangian solver, or with ``method="paper"`` by docs/spec.md section 4's scheme), and returns a :class:`DecomposedPolicy` (callable on states, saved as ``.npz`` with a JSON header).
"""

from .grid import Grid
from .node import NodeSolution
from .paper_scheme import solve_node
from .policy import DecomposedPolicy
from .semi_lagrangian import InsufficientMemory
from .settings import Settings
from .solver import SolveInterrupted, SolveProgress, solve

__all__ = [
    "DecomposedPolicy",
    "Grid",
    "InsufficientMemory",
    "NodeSolution",
    "SolveProgress",
    "Settings",
    "SolveInterrupted",
    "solve",
    "solve_node",
]
