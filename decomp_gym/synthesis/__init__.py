"""Policy synthesis by dynamic programming on lookup tables (SPEC section 4).

``solve(system, tree)`` computes one table per input over its node's states, child-first, and
returns a :class:`DecomposedPolicy` (callable on states, saved as ``.npz`` with a JSON header).
"""

from .grid import Grid
from .policy import DecomposedPolicy
from .policy_iteration import NodeSolution, solve_node
from .settings import Settings
from .solve import Progress, SolveInterrupted, solve

__all__ = ["DecomposedPolicy", "Grid", "NodeSolution", "Progress", "Settings", "SolveInterrupted", "solve", "solve_node"]
