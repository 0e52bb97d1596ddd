"""An SB3 features extractor for the node-table observation of the splitting MDP (``observation="table"``).

:class:`NodeTableExtractor` reads ``obs["nodes"]`` as ``m`` rows of ``W`` columns
(:mod:`decomp_gym.node_table`), encodes every row with one shared MLP (the same weights for every
node, so what it learns about a node's inputs, states, depth and LQR sub-scores carries over between
rows), and concatenates the ``m`` row codes, their sum over present rows (an order-free summary of the
tree) and ``obs["globals"]`` (the tree's scores and, with the factored action, the sub-step and the
choices made so far). PPO's policy and value MLPs (``net_arch``) sit on top.

Imports torch: load it only with the ``rl`` extra.
"""

from __future__ import annotations

import torch
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

__all__ = ["NodeTableExtractor"]


class NodeTableExtractor(BaseFeaturesExtractor):
    """Shared per-node MLP over the node table, concatenated with the globals.

    Parameters
    ----------
    observation_space : gymnasium.spaces.Dict
        The env's ``observation="table"`` space (``"nodes"``: ``m * W`` values, ``"globals"``).
    rows : int
        ``m``, the number of rows of the table.
    row_dim : int
        Width of each row's code.
    """

    def __init__(self, observation_space: spaces.Dict, rows: int, row_dim: int = 32) -> None:
        nodes, globals_ = observation_space["nodes"], observation_space["globals"]
        size = int(nodes.shape[0])
        if rows < 1 or size % rows:
            raise ValueError(f"rows must divide the node table's {size} values, got {rows!r}")
        self.rows, self.width = int(rows), size // int(rows)
        super().__init__(observation_space, features_dim=(rows + 1) * row_dim + int(globals_.shape[0]))
        self.row_net = nn.Sequential(nn.Linear(self.width, row_dim), nn.ReLU(), nn.Linear(row_dim, row_dim), nn.ReLU())

    def forward(self, observations: dict[str, torch.Tensor]) -> torch.Tensor:
        table = observations["nodes"].reshape(-1, self.rows, self.width)
        codes = self.row_net(table) * table[..., :1]  # column 0 is "present": empty rows give zero codes
        return torch.cat([codes.flatten(1), codes.sum(dim=1), observations["globals"]], dim=1)
