"""TorchRL's stock HardUpdate / SoftUpdate reach every target of every loss (LAN's value and advantage
networks, the baselines' agent networks and mixers)."""

from __future__ import annotations

import pytest
import torch
from torchrl.objectives import HardUpdate, SoftUpdate

from torchrl_statebelief.modules.lan import CentralizedValue, LocalAdvantageNetwork
from torchrl_statebelief.objectives.lan import LANLoss
from torchrl_statebelief.objectives.value_decomposition import ValueDecompositionLoss, make_mixer

OBS, ACTIONS, AGENTS, STATE = 5, 4, 3, 7
TARGETS = {
    "lan": ("advantage_network", "value_network"),
    "iql": ("local_value_network",),
    "vdn": ("local_value_network",),
    "qmix": ("local_value_network", "mixer_network"),
}


def _loss(algorithm: str):
    torch.manual_seed(0)
    if algorithm == "lan":
        agent = LocalAdvantageNetwork(OBS, ACTIONS, AGENTS, hidden_size=8)
        value = CentralizedValue(agent.hidden_size, OBS, ACTIONS, AGENTS, STATE, hidden_size=8)
        return LANLoss(agent, value)
    agent = LocalAdvantageNetwork(OBS, ACTIONS, AGENTS, hidden_size=8, out_key=("agents", "action_value"))
    return ValueDecompositionLoss(agent, make_mixer(algorithm, AGENTS, STATE, mixing_embed_dim=4))


def _pairs(loss, algorithm):
    """(online, target) parameter tensors of every network with a target, with the network's name."""
    pairs = []
    for name in TARGETS[algorithm]:
        online = getattr(loss, f"{name}_params").flatten_keys()
        target = getattr(loss, f"target_{name}_params").flatten_keys()
        assert set(online.keys()) == set(target.keys()) and len(online.keys()) > 0
        pairs += [(f"{name}.{key}", online[key], target[key]) for key in online.keys()]
    return pairs


def _move_online_parameters(loss):
    with torch.no_grad():
        for parameter in loss.parameters():
            parameter.add_(1.0)


@pytest.mark.parametrize("algorithm", sorted(TARGETS))
def test_hard_update_copies_every_target(algorithm):
    loss = _loss(algorithm)
    updater = HardUpdate(loss, value_network_update_interval=2)
    _move_online_parameters(loss)
    updater.step()  # the first of two steps: no copy yet
    assert all(not torch.equal(online, target) for _, online, target in _pairs(loss, algorithm))
    updater.step()
    for name, online, target in _pairs(loss, algorithm):
        assert torch.equal(online, target), name


@pytest.mark.parametrize("algorithm", sorted(TARGETS))
def test_soft_update_moves_every_target_by_tau(algorithm):
    loss = _loss(algorithm)
    updater = SoftUpdate(loss, tau=0.25)
    before = {name: target.detach().clone() for name, _, target in _pairs(loss, algorithm)}
    _move_online_parameters(loss)
    updater.step()
    for name, online, target in _pairs(loss, algorithm):
        # TorchRL's SoftUpdate(tau): target <- (1 - tau) * target + tau * online
        assert torch.allclose(target, 0.75 * before[name] + 0.25 * online.detach(), atol=1e-6), name
        assert not torch.equal(target, before[name]), name
