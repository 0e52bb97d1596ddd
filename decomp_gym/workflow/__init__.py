"""``design``: from a system to a verified policy, the paper's workflow closed by a closed-loop check.

The stages, one module each, run in order by :func:`design` (:mod:`~decomp_gym.workflow.run`):

1. :mod:`~decomp_gym.workflow.candidates`: the exhaustive search's certified best and Pareto set when it fits a
   share of the budget, otherwise GA runs and an NSGA-II front.
2. :mod:`~decomp_gym.workflow.budget`: drop the trees whose projected DP time or memory does not fit.
3. :mod:`~decomp_gym.workflow.screen`: ``err_cl`` over the shortlist, to order it.
4. :mod:`~decomp_gym.workflow.solve`: solve the best few, on local processes or Ray.
5. :mod:`~decomp_gym.workflow.verify`: fly every policy and the references from the same seeded starts.
6. :mod:`~decomp_gym.workflow.choose`: success, then cost, then the smaller tree.
7. :mod:`~decomp_gym.workflow.report`: ``report.md`` and its figures.

This is a wiring layer, like :mod:`decomp_gym.report`: it uses the searches (``agents``) and the envs, which the
core never imports. The folder it writes is described in :mod:`~decomp_gym.workflow.store`.
"""

from .config import DesignConfig
from .run import DesignInterrupted, DesignResult, design

__all__ = ["DesignConfig", "DesignInterrupted", "DesignResult", "design"]
