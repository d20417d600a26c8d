"""``MicroBattleEnv``: a batched, pure-torch, SMAC-like TorchRL environment.

``num_envs`` battles of one map run side by side; every :meth:`~torchrl.envs.EnvBase.step`
advances all of them with tensor ops (see :mod:`torchrl_statebelief.envs.microbattle.sim` for
the mechanics and :mod:`~torchrl_statebelief.envs.microbattle.units` for the unit numbers and
their sources). Finished battles are restarted by TorchRL's partial reset (the ``"_reset"``
mask), so collectors and ``env.rollout(..., break_when_any_done=False)`` run continuously.

Keys (``torchrl_statebelief.keys``), for ``B = num_envs``, ``N = n_agents``, ``A = n_actions``:

* ``("agents", "observation")`` float32 ``[B, N, obs_dim]``: what each agent sees (zeros when dead);
* ``("agents", "action_mask")`` bool ``[B, N, A]``: the legal actions (an observation);
* ``("agents", "action")`` ``Categorical(A)`` ``[B, N]``: the agents' actions;
* ``"state"`` float32 ``[B, state_dim]``: the privileged true state;
* ``("info", "battle_won")`` bool ``[B, 1]``: set in the ``"next"`` of the step that wins the battle
  (TorchRL's ``SMACv2Env`` key; the root ``"battle_won"`` is written too for one release, deprecated);
* ``"reward"`` float32 ``[B, 1]`` (under ``"next"``): the team reward, at most 20 per episode;
* ``"done"``, ``"terminated"``, ``"truncated"`` bool ``[B, 1]``: the battle is over; won, lost,
  drawn or timed out; timed out when ``timeout_is_truncation=True`` (then not terminated).

Actions follow SMAC: 0 no-op (dead agents only), 1 stop, 2–5 move north/south/east/west,
``6 + k`` attack enemy ``k`` (heal ally ``k`` for a medivac), legal only if the target is alive and
in range.

**Observation** of agent ``i`` (all zeros when ``i`` is dead), concatenated:
``[move_ok(4) | enemy 0 … enemy n_e-1 | ally j ≠ i … | own hp, own shield, own type one-hot]``,
each observed unit as ``[visible, actionable, distance/sight, dx/sight, dy/sight, hp/max_hp,
shield/max_shield, type one-hot]``, zeros unless the unit is alive and within ``i``'s sight.
The one-hot spans the unit types present on the map (``env.unit_type_names``).

**State**: for every unit (allies then enemies) ``[hp/max_hp, shield/max_shield,
cooldown/max_cooldown, x, y (centred and scaled to [-1, 1]), type one-hot]`` (zeros for dead
units), then, with ``state_last_action``, every agent's previous action one-hot (all zeros right
after a reset, as in SMAC).

**Reward** (SMAC, ``reward_only_positive``): damage dealt to the enemies' hp + shields
(counted only below each enemy's previous low, so healing and shield regeneration cannot be
farmed), + 10 per enemy killed, + 200 for the win, divided by
``(Σ enemies' max hp + shield + 10·n_enemies + 200) / 20``: an episode's return is at most 20 and
never negative. A time-out is a defeat.
"""

from __future__ import annotations

import warnings

import torch
from tensordict import TensorDict, TensorDictBase

from torchrl_statebelief import keys
from torchrl_statebelief.envs.battle_base import BattleEnvBase, checked_num_envs, random_legal_actions
from torchrl_statebelief.envs.common import checked_actions, seed_or_draw
from torchrl_statebelief.envs.microbattle.maps import DYNAMICS, MapSpec, get_map, with_smax_rules
from torchrl_statebelief.envs.microbattle.sim import BattleSim
from torchrl_statebelief.envs.microbattle.tables import BattleTables

__all__ = ["MicroBattleEnv", "random_legal_actions"]


_LEGACY_WARNED = False
_GENERATORS = ("_generator", "_action_generator", "_ai_generator")


def _warn_legacy_battle_won() -> None:
    """Once per process: the root ``"battle_won"`` is deprecated in favour of ``("info", "battle_won")``."""
    global _LEGACY_WARNED
    if not _LEGACY_WARNED:
        _LEGACY_WARNED = True
        warnings.warn(
            'MicroBattleEnv writes the battle flag under ("info", "battle_won") (keys.BATTLE_WON), as '
            'TorchRL\'s SMACv2Env does; the root key "battle_won" it also writes is deprecated and goes in '
            "the next release.",
            DeprecationWarning,
            stacklevel=4,  # the caller of MicroBattleEnv(...), past TorchRL's env metaclass
        )


class MicroBattleEnv(BattleEnvBase):
    """SMAC-like micro-management battles, ``num_envs`` at a time, in pure torch.

    Args:
        map_name: a registered map (see :func:`~torchrl_statebelief.envs.microbattle.available_maps`)
            or a :class:`~torchrl_statebelief.envs.microbattle.MapSpec`.

    Keyword Args:
        num_envs: battles stepped together (the batch size). Defaults to 1.
        device: where the battles live. Defaults to ``"cpu"``.
        seed: seeds the env's generators (spawn jitter, :meth:`rand_action`, the "smax" AI's draws); ``None``
            draws one from torch's global generator.
        strict_actions: raise a ``ValueError`` naming the battle, the agent and the action when an
            action is not legal (default). ``False`` replaces illegal actions with stop (no-op for
            dead agents).
        timeout_is_truncation: a time-out sets ``truncated`` instead of ``terminated`` (SMAC, and
            this env by default, treat it as a terminal defeat).
        state_last_action: append every agent's last action (one-hot) to ``"state"``.
        compile_battles: run the battle step and the observations through ``torch.compile`` (inductor;
            needs a C++ compiler on CPU). Several times faster at small and medium batches; the
            first step and the first reset pay the compilation (seconds, cached on disk by
            inductor for later runs). Results equal the eager ones up to float rounding. (TorchRL's own
            ``compile=`` compiles the whole ``step_and_maybe_reset`` instead.)
        dynamics: ``"microbattle"`` (the map's own rules) or ``"smax"``: JaxMARL SMAX's rules
            (:func:`~torchrl_statebelief.envs.microbattle.maps.with_smax_rules`: spawns, 100-step episodes,
            ticks, units without shields or armor, cooldown jitter, deadly edges, SMAX's enemy AI), before the
            ``overrides``.
        **overrides: fields of the map's :class:`MapSpec` to change, e.g. ``episode_limit=50``.

    Raises:
        ValueError: an unknown map (the message lists the known ones), ``dynamics`` or a bad ``num_envs``.
        TypeError: an override that is not a ``MapSpec`` field.

    Examples:
        >>> from torchrl.envs.utils import check_env_specs
        >>> env = MicroBattleEnv("3m", num_envs=4, seed=0)
        >>> check_env_specs(env)
        >>> env.n_agents, env.n_actions, env.observation_spec["agents", "observation"].shape
        (3, 9, torch.Size([4, 3, 47]))
        >>> rollout = env.rollout(200, break_when_any_done=False)   # random legal actions
        >>> rollout["next", "reward"].shape
        torch.Size([4, 200, 1])
        >>> bool(rollout["next", "reward"].sum(1).max() <= 20.0)
        True
    """

    def __init__(
        self,
        map_name: str | MapSpec = "3m",
        *,
        num_envs: int = 1,
        device: torch.device | str = "cpu",
        seed: int | None = None,
        strict_actions: bool = True,
        timeout_is_truncation: bool = False,
        state_last_action: bool = True,
        compile_battles: bool = False,
        dynamics: str = "microbattle",
        **overrides,
    ) -> None:
        checked_num_envs(num_envs)
        if isinstance(map_name, MapSpec):
            spec, name = map_name, "custom"
        else:
            spec, name = get_map(map_name), map_name
        if dynamics not in DYNAMICS:
            raise ValueError(f"dynamics={dynamics!r}: choose one of {DYNAMICS}.")
        if dynamics == "smax":
            spec = with_smax_rules(spec)
        if overrides:
            spec = spec.replace(**overrides)
        device = torch.device(device)
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        self.map_name = name
        self.map_spec = spec
        self.strict_actions = bool(strict_actions)
        self.timeout_is_truncation = bool(timeout_is_truncation)
        self.state_last_action = bool(state_last_action)
        self._tables = BattleTables(spec, device)
        self._sim = BattleSim(
            self._tables,
            num_envs,
            timeout_is_truncation=self.timeout_is_truncation,
            state_last_action=self.state_last_action,
            compile=compile_battles,
        )
        self._generator = torch.Generator(device=device)
        self._action_generator = torch.Generator(device=device)
        self._ai_generator = torch.Generator(device=device)
        self._make_battle_specs(legacy_battle_won=True)
        _warn_legacy_battle_won()
        self._false = torch.zeros(num_envs, 1, dtype=torch.bool, device=device)
        self._observe()
        self.set_seed(seed_or_draw(seed))

    # ------------------------------------------------------------------ snapshots
    def get_extra_state(self) -> dict[str, dict[str, torch.Tensor]]:
        """The battles in flight: every unit's state, the observations and the random generators.

        ``env.state_dict()`` holds it (``nn.Module``'s extra state), so a checkpoint of a collector's env
        resumes its battles mid-episode, step for step, with ``env.load_state_dict(...)``.
        """
        return {
            "sim": {
                name: value.clone()
                for name, value in vars(self._sim).items()
                if isinstance(value, torch.Tensor)
            },
            "observed": {"obs": self._obs.clone(), "mask": self._mask.clone(), "state": self._state.clone()},
            "generators": {name: getattr(self, name).get_state() for name in _GENERATORS},
        }

    def set_extra_state(self, state: dict[str, dict[str, torch.Tensor]]) -> None:
        """Restores :meth:`get_extra_state` (from an env of the same map and ``num_envs``)."""
        for name, value in state["sim"].items():
            current = getattr(self._sim, name, None)
            if not isinstance(current, torch.Tensor) or current.shape != value.shape:
                raise ValueError(
                    f"MicroBattleEnv.load_state_dict: the saved battles do not fit this env ({name!r}: saved "
                    f"{tuple(value.shape)}, here {None if current is None else tuple(current.shape)}); build "
                    "the env with the map and num_envs the state was saved from."
                )
            setattr(self._sim, name, value.clone().to(current.device))
        observed = state["observed"]
        self._obs, self._mask, self._state = (
            observed["obs"].clone(),
            observed["mask"].clone(),
            observed["state"].clone(),
        )
        for name in _GENERATORS:
            getattr(self, name).set_state(state["generators"][name])

    # ------------------------------------------------------------------ properties
    @property
    def n_agents(self) -> int:
        """Number of controlled agents."""
        return self._tables.n_allies

    @property
    def n_enemies(self) -> int:
        return self._tables.n_enemies

    @property
    def n_actions(self) -> int:
        """``6 + max(n_enemies, n_agents)`` with medivacs, else ``6 + n_enemies``."""
        return self._tables.n_actions

    @property
    def obs_dim(self) -> int:
        return self._tables.obs_dim

    @property
    def _state_unit_size(self) -> int:
        return self._tables.state_unit_dim

    @property
    def state_dim(self) -> int:
        """Width of ``"state"`` (including the last actions when ``state_last_action``)."""
        return self._tables.state_dim + (self.n_agents * self.n_actions if self.state_last_action else 0)

    @property
    def episode_limit(self) -> int:
        return self._tables.episode_limit

    @property
    def unit_type_names(self) -> tuple[str, ...]:
        """The unit types of the type one-hots, in order."""
        return self._tables.type_names

    @property
    def reward_scale(self) -> float:
        """Raw reward (damage + 10/kill + 200/win) divided by this gives the env's reward."""
        return self._tables.reward_scale

    # ------------------------------------------------------------------ specs
    def _action_mask(self) -> torch.Tensor:
        return self._mask

    # ------------------------------------------------------------------ seeding, devices
    def _set_seed(self, seed: int | None) -> None:
        if seed is not None:
            seed = int(seed)
            self._generator.manual_seed(seed)
            self._action_generator.manual_seed((seed * 6364136223846793005 + 1442695040888963407) % (2**63))
            self._ai_generator.manual_seed((seed * 2862933555777941757 + 3037000493) % (2**63))

    def to(self, device: torch.device | str) -> MicroBattleEnv:
        """Moves the env (its battles and generators) to ``device``."""
        target = torch.device(device)
        if target == self.device:
            return self
        seed = int(torch.randint(0, 2**62, (), generator=self._generator, device=self._generator.device))
        super().to(target)
        self._sim = self._sim.to(target)
        self._tables = self._sim.tables
        self._false = self._false.to(target)
        self._generator = torch.Generator(device=target)
        self._action_generator = torch.Generator(device=target)
        self._ai_generator = torch.Generator(device=target)
        self._set_seed(seed)
        self._observe()
        return self

    # ------------------------------------------------------------------ battle state access
    def get_battle_state(self) -> TensorDict:
        """A copy of the internal state of every battle (batch ``[num_envs]``).

        Load it (or a slice of it) into another env of the same map with :meth:`set_battle_state`
        to replay a battle from identical initial conditions.
        """
        return TensorDict(self._sim.state_dict(), batch_size=self.batch_size, device=self.device)

    def set_battle_state(self, state: TensorDictBase, battles: torch.Tensor | None = None) -> TensorDict:
        """Loads battle states and returns the observation they produce (as :meth:`observe`).

        Args:
            state: a :meth:`get_battle_state` output (or slice) of the same map, batch
                ``[len(battles)]``, or ``[num_envs]`` when ``battles`` is ``None``.
            battles: the battle indices (or a bool mask) to overwrite.
        """
        if battles is not None:
            battles = torch.as_tensor(battles, device=self.device)
            if battles.dtype == torch.bool:
                battles = battles.nonzero().squeeze(-1)
        self._sim.load({name: value for name, value in state.items()}, battles)
        self._observe()
        return self.observe()

    def observe(self) -> TensorDict:
        """The current observation entries (agents' observation and mask, state, flags), ``[num_envs]``."""
        sim = self._sim
        return self._output(sim.won.unsqueeze(-1), sim.terminated.unsqueeze(-1), sim.truncated.unsqueeze(-1))

    # ------------------------------------------------------------------ TorchRL hooks
    def _observe(self, observed: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None = None) -> None:
        """Keeps the observations, the mask and the state (``observed``, else recomputed).

        The action spec carries no mask on purpose: a ``TransformedEnv`` compares its (cloned) action
        spec with the base env's to delegate ``rand_action``, and a mask that changes every step
        would break that comparison.
        """
        self._obs, self._mask, self._state = self._sim.observe() if observed is None else observed

    def _output(
        self,
        won: torch.Tensor,
        terminated: torch.Tensor,
        truncated: torch.Tensor,
        reward: torch.Tensor | None = None,
    ) -> TensorDict:
        agents = TensorDict._new_unsafe(
            {"observation": self._obs, "action_mask": self._mask},
            batch_size=(*self.batch_size, self.n_agents),
            device=self.device,
        )
        source = {
            keys.AGENTS: agents,
            keys.STATE: self._state,
            keys.INFO: TensorDict._new_unsafe(
                {keys.BATTLE_WON[-1]: won}, batch_size=self.batch_size, device=self.device
            ),
            keys.LEGACY_BATTLE_WON: won.clone(),
            keys.DONE: terminated | truncated,
            keys.TERMINATED: terminated,
            keys.TRUNCATED: truncated,
        }
        if reward is not None:
            source[keys.REWARD] = reward
        return TensorDict._new_unsafe(source, batch_size=self.batch_size, device=self.device)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        rows = None if tensordict is None else tensordict.get("_reset", None)
        if rows is None:
            rows = torch.ones(self.batch_size, dtype=torch.bool, device=self.device)
        else:
            rows = rows.reshape(self.batch_size[0], -1).any(-1)
        self._observe(self._sim.reset(rows, self._generator))
        false = self._false
        return self._output(false, false, false)

    def _legal(self, action: torch.Tensor, active: torch.Tensor | None) -> torch.Tensor:
        """Illegal actions refused (``strict_actions``) or replaced with stop (no-op for dead agents)."""
        checked = ~self._sim.finished if active is None else active & ~self._sim.finished
        return checked_actions(
            action,
            self._mask,
            fallback=self._mask[..., 1].long(),  # stop when alive, no-op when dead
            checked=checked,
            strict=self.strict_actions,
            env_name=f"MicroBattleEnv({self.map_name})",
        )

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get(keys.AGENT_ACTION)
        if action.dtype != torch.int64:
            action = action.long()
        if action.shape != self._mask.shape[:-1]:
            action = action.reshape(self._mask.shape[:-1])
        partial = tensordict.get("_step", None)
        sim = self._sim
        if partial is not None:
            partial = partial.reshape(self.batch_size)
            if bool(partial.all()):
                partial = None
        action = self._legal(action, partial)
        if partial is None:
            result = sim.step(action, self._ai_generator)
            self._observe((result.observation, result.action_mask, result.state))
            reward = result.reward
        else:
            before = sim.state_dict()
            result = sim.step(action, self._ai_generator)
            sim.blend(~partial, before)
            self._observe()
            reward = result.reward * partial
        return self._output(
            sim.won.unsqueeze(-1),
            sim.terminated.unsqueeze(-1),
            sim.truncated.unsqueeze(-1),
            reward.unsqueeze(-1),
        )
