"""An SB3 features extractor for the node-table observation of the splitting MDP (``observation="table"``).

:class:`NodeTableExtractor` reads ``obs["nodes"]`` as ``m`` rows of ``W`` columns
(:mod:`decomp_gym.node_table`), encodes every row with one shared MLP (the same weights for every
node, so what it learns about a node's inputs, states, depth and LQR sub-scores carries over between
rows), and concatenates the ``m`` row codes, their sum over present rows (an order-free summary of the
tree) and ``obs["globals"]`` (the tree's scores and, with the factored action, the sub-step and the
choices made so far). PPO's policy and value MLPs (``net_arch``) sit on top. :class:`BitmaskPolicy` swaps the policy's
last layer for :class:`BitmaskLogits`, which scores a bitmask choice of the factored action bit by bit.

Imports torch: load it only with the ``rl`` extra.
"""

from __future__ import annotations

from functools import partial

import torch
from gymnasium import spaces
from sb3_contrib.common.maskable.policies import MaskableMultiInputActorCriticPolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

__all__ = ["BitmaskLogits", "BitmaskPolicy", "NodeTableExtractor", "SplitLogits", "SplitPolicy"]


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


class BitmaskLogits(nn.Module):
    """An action head for the factored action: a free logit per choice plus a sum of per-bit scores.

    The factored action's choices at the inputs and states sub-steps are bitmasks (group A's inputs, the
    states that go to A), so a plain ``Linear(latent, choices)`` head learns every subset's logit on its
    own and cannot carry "state 3 belongs with A" from one subset to the next. Here the logit of choice
    ``c`` is ``free(latent)_c + sum_i bit_i(c) * bits(latent)_i``: under the env's mask this makes each bit
    an independent Bernoulli (the free term keeps the leaf and arrangement sub-steps, whose choices are
    not bitmasks, fully general).

    Parameters
    ----------
    latent_dim : int
        Width of the policy's latent code.
    choices : int
        The action space's size (``splitting_factored.factored_size``).
    """

    def __init__(self, latent_dim: int, choices: int) -> None:
        super().__init__()
        width = max(1, (int(choices) - 1).bit_length())
        self.free = nn.Linear(latent_dim, choices)
        self.bits = nn.Linear(latent_dim, width)
        codes = torch.arange(choices)[:, None]
        self.register_buffer("code_bits", ((codes >> torch.arange(width)) & 1).float(), persistent=False)

    def forward(self, latent: torch.Tensor) -> torch.Tensor:
        return self.free(latent) + self.bits(latent) @ self.code_bits.T


class BitmaskPolicy(MaskableMultiInputActorCriticPolicy):
    """MaskablePPO's ``MultiInputPolicy`` with :class:`BitmaskLogits` as its action head (``PpoSettings.head="bits"``)."""

    def _build(self, lr_schedule) -> None:
        super()._build(lr_schedule)
        self.action_net = BitmaskLogits(self.mlp_extractor.latent_dim_pi, int(self.action_space.n))
        if self.ortho_init:
            self.action_net.apply(partial(self.init_weights, gain=0.01))
        self.optimizer = self.optimizer_class(self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)


class SplitLogits(nn.Module):
    """An action head for the flat action: a split's logit from its fields, not one free logit per index.

    A flat index is ``((a_mask - 1) * 2**n + s_mask) * 3 + arrangement`` with the stop action last
    (:mod:`decomp_gym.splitting`). A plain ``Linear(latent, 2**m - 2) * 2**n * 3 + 1)`` head has a weight row
    per index (5.5 million weights on the quadcopter's 43,009 actions, most of a training step's time) and
    learns each split on its own. Here the logit of ``(a_mask, s_mask, arrangement)`` is
    ``g(latent)[a] + sum_i bit_i(s_mask) h(latent)[a, i] + k(latent)[a, arrangement]``: a score of group A's
    inputs (which also names the leaf, as its smallest input), a score per state for going to A with them, and
    a score of each arrangement, ``(2**m - 2) * (n + 4) + 1`` outputs in all. Under the env's mask the states
    of a given group A are independent Bernoullis, as in :class:`BitmaskLogits`.

    Parameters
    ----------
    latent_dim : int
        Width of the policy's latent code.
    n, m : int
        States and inputs of the system.
    """

    def __init__(self, latent_dim: int, n: int, m: int) -> None:
        super().__init__()
        self.n, self.groups = int(n), 2 ** int(m) - 2
        self.group = nn.Linear(latent_dim, self.groups)
        self.states = nn.Linear(latent_dim, self.groups * self.n)
        self.arrangement = nn.Linear(latent_dim, self.groups * 3)
        self.stop = nn.Linear(latent_dim, 1)
        masks = torch.arange(2**self.n)[:, None]
        self.register_buffer("state_bits", ((masks >> torch.arange(self.n)) & 1).float(), persistent=False)

    def forward(self, latent: torch.Tensor) -> torch.Tensor:
        batch = latent.shape[0]
        group = self.group(latent)[:, :, None, None]
        states = (self.states(latent).view(batch, self.groups, self.n) @ self.state_bits.T)[..., None]
        arrangement = self.arrangement(latent).view(batch, self.groups, 1, 3)
        splits = (group + states + arrangement).reshape(batch, -1)
        return torch.cat([splits, self.stop(latent)], dim=1)


class SplitPolicy(MaskableMultiInputActorCriticPolicy):
    """MaskablePPO's ``MultiInputPolicy`` with :class:`SplitLogits` as its action head (``PpoSettings.head="split"``).

    Parameters
    ----------
    *args, **kwargs
        Those of ``MaskableMultiInputActorCriticPolicy``; ``split_sizes=(n, m)`` (a keyword, required) gives the
        system's numbers of states and inputs.
    """

    def __init__(self, *args, split_sizes: tuple[int, int], **kwargs) -> None:
        self.split_sizes = (int(split_sizes[0]), int(split_sizes[1]))
        super().__init__(*args, **kwargs)

    def _build(self, lr_schedule) -> None:
        super()._build(lr_schedule)
        n, m = self.split_sizes
        expected = (2**m - 2) * 2**n * 3 + 1
        if int(self.action_space.n) != expected:
            raise ValueError(f"the split head needs the flat action of {expected} choices, got {self.action_space.n}")
        self.action_net = SplitLogits(self.mlp_extractor.latent_dim_pi, n, m)
        if self.ortho_init:
            self.action_net.apply(partial(self.init_weights, gain=0.01))
        self.optimizer = self.optimizer_class(self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)

    def _get_constructor_parameters(self) -> dict:
        data = super()._get_constructor_parameters()
        data.update(split_sizes=self.split_sizes)
        return data
