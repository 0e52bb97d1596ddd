"""decomp_gym: policy decomposition for optimal control.

Importing the package registers the Gymnasium env ids; it loads neither MuJoCo nor torch until an
env is made.
"""

from .combinatorics import count, enumerate_all, sample_uniform
from .tree import InputTree, Names, Node, parse_tree
from .envs.registration import register_envs

register_envs()

__all__ = ["InputTree", "Names", "Node", "count", "enumerate_all", "parse_tree", "sample_uniform"]
__version__ = "0.1.0"
