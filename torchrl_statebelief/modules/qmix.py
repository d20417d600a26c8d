"""QMIX's mixer with two-layer hyper-networks, as PyMARL runs QMIX on SMAC [PyMARL; QMIX].

TorchRL's :class:`~torchrl.modules.models.multiagent.QMixer` generates the mixing weights from the state with
one linear layer each; PyMARL's SMAC configuration (``hypernet_layers: 2``, ``hypernet_embed: 64``) puts a
ReLU layer of ``hypernet_embed`` units before the first-layer weights ``W_1(s)`` and the final weights
``W_2(s)``. The mixing itself (``Q_tot = |W_2(s)|ᵀ ELU(|W_1(s)|ᵀ Q + b_1(s)) + V(s)``, monotonic in every
``Q_i``) is TorchRL's. This is the QMIX of [Thesis Table 3.3]: on SMAC's sizes its parameter counts are the
thesis's (``python -m bench.lan_learning --params-only``), and it grows with the number of agents far less
than the one-layer mixer (283k instead of 1,124k on 27m_vs_30m).
"""

from __future__ import annotations

import torch
from torch import nn
from torchrl.modules.models.multiagent import QMixer

from torchrl_statebelief.modules.common import positive_int

__all__ = ["HypernetQMixer"]


class HypernetQMixer(QMixer):
    """TorchRL's ``QMixer`` whose weight hyper-networks have a hidden ReLU layer of ``hypernet_embed`` units.

    Args:
        state_shape: the shape of the state (without batch dimensions).
        mixing_embed_dim: the mixing network's width. PyMARL: 32.
        n_agents: number of agents.

    Keyword Args:
        hypernet_embed: the hyper-networks' hidden width. Defaults to 64 (PyMARL's).
        device: where the parameters live.

    Examples:
        >>> from torchrl_statebelief.modules.lan import count_parameters
        >>> mixer = HypernetQMixer((98,), 32, 5)  # SMAC 5m_vs_6m's state, with the last actions
        >>> count_parameters(mixer)  # [Thesis Table 3.3]: 32k
        31521
        >>> mixer(torch.zeros(7, 5, 1), torch.zeros(7, 98)).shape
        torch.Size([7, 1])
    """

    def __init__(
        self,
        state_shape: tuple[int, ...] | torch.Size,
        mixing_embed_dim: int,
        n_agents: int,
        *,
        hypernet_embed: int = 64,
        device: torch.device | str = "cpu",
    ) -> None:
        super().__init__(state_shape, mixing_embed_dim, n_agents, device)
        hidden = positive_int("hypernet_embed", hypernet_embed)

        def hypernet(out_features: int) -> nn.Sequential:
            return nn.Sequential(
                nn.Linear(self.state_dim, hidden, device=self.device),
                nn.ReLU(),
                nn.Linear(hidden, out_features, device=self.device),
            )

        self.hyper_w_1 = hypernet(self.embed_dim * self.n_agents)
        self.hyper_w_final = hypernet(self.embed_dim)
