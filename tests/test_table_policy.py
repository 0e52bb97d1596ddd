"""The bitmask action head: under the env's mask of a subset's submasks it is a product of independent Bernoullis."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("sb3_contrib")

from decomp_gym.agents.ppo import PpoSettings  # noqa: E402
from decomp_gym.agents.table_policy import BitmaskLogits  # noqa: E402
from decomp_gym.splitting_factored import Partial, choice_mask  # noqa: E402
from decomp_gym.systems import get_system  # noqa: E402
from decomp_gym.tree import parse_tree  # noqa: E402


def test_masked_bitmask_logits_are_independent_bernoullis_per_state():
    torch.manual_seed(0)
    head = BitmaskLogits(5, 64)  # the biped's factored action: 64 choices, 6 bits
    torch.nn.init.zeros_(head.free.weight)
    torch.nn.init.zeros_(head.free.bias)
    latent = torch.randn(1, 5)
    # The states sub-step of the root leaf of a biped tree whose leaf owns states {0, 2, 3, 5}.
    system = get_system("biped")
    tree = parse_tree("[pi_{tau_l, F_r}(l_r, dz, alpha_r, theta), pi_{F_l, tau_r}(dx, dtheta)]", system)
    leaf = tree.node_of_input(0)
    mask = choice_mask(tree, Partial(leaf=0, a_mask=0b0001))
    own = sorted(leaf.states)
    assert set(np.flatnonzero(mask)) == {
        sum(1 << s for s in c) for r in range(5) for c in itertools.combinations(own, r)
    }
    with torch.no_grad():
        logits = head(latent)[0].masked_fill(~torch.from_numpy(mask), -torch.inf)
        probs = torch.softmax(logits, 0).numpy()
        p_bit = torch.sigmoid(head.bits(latent)[0]).numpy()
    for choice in np.flatnonzero(mask):
        expected = np.prod([p_bit[s] if choice >> s & 1 else 1 - p_bit[s] for s in own])
        assert probs[choice] == pytest.approx(expected, rel=1e-5)


def test_head_setting_is_checked():
    with pytest.raises(ValueError, match="head"):
        PpoSettings(head="bits", action="flat")
    with pytest.raises(ValueError, match="head"):
        PpoSettings(head="graph")
