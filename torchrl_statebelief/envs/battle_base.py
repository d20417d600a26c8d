"""``BattleEnvBase``: what the battle envs (:class:`MicroBattleEnv`, :class:`SMAXEnv`) share.

The ``"agents"`` group and its specs (``("agents", "observation")``, ``("agents", "action_mask")``,
``("agents", "action")``, ``"state"``, ``("info", "battle_won")``, the team reward and the done flags), random
*legal* actions drawn from the env's own generator, and the summary ``repr``. A subclass sets its sizes
(``n_agents``, ``n_enemies``, ``n_actions``, ``obs_dim``, ``state_dim``, ``episode_limit``), ``map_name`` and
``_action_generator``, and returns its current action mask from :meth:`_action_mask`.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from torchrl_statebelief import keys
from torchrl_statebelief.envs.common import agent_action_spec, done_spec, team_reward_spec

__all__ = ["BattleEnvBase", "checked_num_envs", "random_legal_actions"]


def checked_num_envs(num_envs: int) -> int:
    """``num_envs``, refused unless a positive int (``bool`` included).

    Raises:
        ValueError: not a positive integer.
    """
    if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
        raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}.")
    return num_envs


def random_legal_actions(mask: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
    """Draws one action uniformly among the legal ones of every row of ``mask``.

    Args:
        mask: bool ``[..., n_actions]``, at least one ``True`` per row.
        generator: the random source (torch's global one if ``None``).

    Returns:
        int64 ``mask.shape[:-1]``.

    Examples:
        >>> mask = torch.tensor([[True, False, False], [False, True, True]])
        >>> random_legal_actions(mask, torch.Generator().manual_seed(0))[0].item()
        0
    """
    noise = torch.rand(mask.shape, generator=generator, device=mask.device)
    return noise.masked_fill_(~mask, -1.0).argmax(-1)


class BattleEnvBase(EnvBase):
    """Specs, legal random actions and ``repr`` of a battle env (see the module docstring)."""

    map_name: str
    _action_generator: torch.Generator

    @property
    def group_map(self) -> dict[str, list[str]]:
        """TorchRL's multi-agent group map: one group ``"agents"``."""
        return {keys.AGENTS: [f"agent_{i}" for i in range(self.n_agents)]}

    @property
    def agent_state_index(self) -> torch.Tensor:
        """Where each agent's own features lie in ``"state"``: int64 ``[n_agents, F]`` (the state starts with
        the allies' blocks of ``F`` features, agent by agent; QPLEX's attention keys read them)."""
        features = self._state_unit_size
        return torch.arange(self.n_agents * features).view(self.n_agents, features)

    @property
    def _state_unit_size(self) -> int:
        """Features of one unit's block in ``"state"``."""
        raise NotImplementedError

    def _action_mask(self) -> torch.Tensor:
        """The current legal actions, bool ``[B, n_agents, n_actions]``."""
        raise NotImplementedError

    def _make_battle_specs(self, *, legacy_battle_won: bool = False) -> None:
        """Sets the specs; ``legacy_battle_won`` adds the deprecated root ``"battle_won"``."""
        batch, device = self.batch_size, self.device
        n, a = self.n_agents, self.n_actions
        flag = Categorical(2, shape=(*batch, 1), dtype=torch.bool, device=device)
        agents = Composite(
            {
                "observation": Unbounded(shape=(*batch, n, self.obs_dim), dtype=torch.float32, device=device),
                "action_mask": Categorical(2, shape=(*batch, n, a), dtype=torch.bool, device=device),
            },
            shape=(*batch, n),
            device=device,
        )
        observations = {
            keys.AGENTS: agents,
            keys.STATE: Unbounded(shape=(*batch, self.state_dim), dtype=torch.float32, device=device),
            keys.INFO: Composite({keys.BATTLE_WON[-1]: flag.clone()}, shape=batch, device=device),
        }
        if legacy_battle_won:
            observations[keys.LEGACY_BATTLE_WON] = flag.clone()
        self.observation_spec = Composite(observations, shape=batch, device=device)
        self.full_action_spec = agent_action_spec(a, n, batch, device)
        self.full_reward_spec = team_reward_spec(batch, device)
        self.full_done_spec = done_spec(batch, device)

    def rand_action(self, tensordict: TensorDictBase | None = None) -> TensorDictBase:
        """Writes uniformly random *legal* actions to ``("agents", "action")``.

        ``env.rollout(n)`` without a policy uses it. Drawn from the env's own generator, so a seeded
        env gives the same rollout every time.
        """
        action = random_legal_actions(self._action_mask(), self._action_generator)
        if tensordict is None:
            agents = TensorDict(
                {"action": action}, batch_size=(*self.batch_size, self.n_agents), device=self.device
            )
            return TensorDict({keys.AGENTS: agents}, batch_size=self.batch_size, device=self.device)
        tensordict.set(keys.AGENT_ACTION, action)
        return tensordict

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(map={self.map_name!r}, num_envs={self.batch_size[0]}, "
            f"n_agents={self.n_agents}, n_enemies={self.n_enemies}, n_actions={self.n_actions}, "
            f"obs_dim={self.obs_dim}, state_dim={self.state_dim}, episode_limit={self.episode_limit}, "
            f"device={self.device})"
        )
