"""``SMAXEnv``: JaxMARL's SMAX battles as a TorchRL env, with :class:`MicroBattleEnv`'s keys and specs.

SMAX [SMAX] is the public SMAC-like benchmark without StarCraft II, written in jax. ``num_envs`` battles of
one map run side by side: every step is one jitted, vmapped call of SMAX's ``HeuristicEnemySMAX.step_env``
(its scripted enemies, JaxMARL's training setting: enemies attack the closest unit, agents see the enemies'
last moves, a unit touching the map's edge dies), and its outputs reach torch through DLPack without copies.
The jax functions (the step and the partial reset) are compiled ahead of time when the env is built, once:
``env.compile_seconds`` says how long it took. Finished battles restart through TorchRL's partial reset (the
``"_reset"`` mask), partial steps (``"_step"``) leave the other battles untouched, and ``state_dict()`` holds
the battles in flight (every leaf of SMAX's state, the jax key), so a checkpoint resumes them.

Keys: those of :class:`~torchrl_statebelief.envs.microbattle.MicroBattleEnv`, so every loss, network,
transform and trainer of the library takes it unchanged: ``("agents", "observation")`` float32
``[B, N, obs_dim]`` (SMAX's ``unit_list`` observation), ``("agents", "action_mask")`` bool ``[B, N, A]``,
``("agents", "action")`` ``Categorical(A)``, ``"state"`` float32 ``[B, state_dim]`` (SMAX's world state, then,
with ``state_last_action``, every agent's last action one-hot, zeros after a reset), ``("info",
"battle_won")``, the team ``"reward"`` and the ``done`` / ``terminated`` / ``truncated`` flags ``[B, 1]``.

The layout is SMAX's, not SMAC's: ``A = 5 + n_enemies``; actions 0–3 move, 4 stops (the only legal action of a
dead agent), ``5 + k`` attacks enemy ``k`` (legal when alive and in range). SMAX's reward (the enemies' health
lost, as a fraction of their full health, averaged over the enemies, + 1 for a win) is multiplied by
``reward_scale``: with 10, an episode's return is at most 20, SMAC's scale. An episode lasts at most
``max_steps`` (SMAX: 100) steps; a time-out is a defeat, terminal unless ``timeout_is_truncation``.

Needs the ``smax`` extra (``pip install -e ".[smax]"``: ``jaxmarl`` and jax). jax runs where ``device`` is
(``"cpu"``, or ``"cuda:i"``: jax's i-th GPU), without preallocating the GPU's memory.

Examples:
    >>> from torchrl.envs.utils import check_env_specs
    >>> env = SMAXEnv("3m", num_envs=4, seed=0)  # doctest: +SKIP
    >>> check_env_specs(env)  # doctest: +SKIP
    >>> env.n_agents, env.n_actions  # doctest: +SKIP
    (3, 8)
"""

from __future__ import annotations

import os
import time
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase

from torchrl_statebelief import keys
from torchrl_statebelief.envs.battle_base import BattleEnvBase, checked_num_envs
from torchrl_statebelief.envs.common import checked_actions, seed_or_draw

__all__ = ["SMAXEnv", "smax_maps"]

STOP_ACTION = 4
"""SMAX's stop: always legal, the only legal action of a dead agent."""


def _jax() -> Any:
    """jax, imported with GPU memory preallocation off (it must be set before jax starts a backend)."""
    os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
    try:
        import jax
        from jaxmarl.environments import smax  # noqa: F401
    except ImportError as error:
        raise ImportError(
            'SMAXEnv needs JaxMARL and jax: pip install -e ".[smax]" (from the repository root).'
        ) from error
    return jax


def smax_maps() -> tuple[str, ...]:
    """The SMAX map names (``jaxmarl``'s registered scenarios).

    Raises:
        ImportError: without the ``smax`` extra.
    """
    _jax()
    from jaxmarl.environments.smax.smax_env import MAP_NAME_TO_SCENARIO

    return tuple(MAP_NAME_TO_SCENARIO)


def _jax_device(jax: Any, device: torch.device) -> Any:
    if device.type == "cpu":
        return jax.devices("cpu")[0]
    if device.type == "cuda":
        return jax.devices("gpu")[device.index or 0]
    raise ValueError(f"SMAXEnv runs on 'cpu' or 'cuda[:i]', not {device}.")


class SMAXEnv(BattleEnvBase):
    """JaxMARL's SMAX battles against its scripted enemies, ``num_envs`` at a time.

    Args:
        map_name: a SMAX map (:func:`smax_maps`: ``3m``, ``2s3z``, ``5m_vs_6m``, ``3s5z_vs_3s6z``, ...).

    Keyword Args:
        num_envs: battles stepped together (the batch size). Defaults to 1.
        device: ``"cpu"`` or ``"cuda[:i]"``; jax computes there. Defaults to ``"cpu"``.
        seed: seeds the battles' jax key and :meth:`rand_action`; ``None`` draws one from torch's global
            generator.
        strict_actions: raise a ``ValueError`` naming the battle, the agent and the action when an action is
            not legal (default). ``False`` replaces illegal actions with stop.
        timeout_is_truncation: a time-out sets ``truncated`` instead of ``terminated``.
        state_last_action: append every agent's last action (one-hot) to ``"state"``.
        reward_scale: multiplies SMAX's reward (10: SMAC's scale, returns at most 20). Defaults to 1.
        normalize_state: ``"state"`` with the positions centred and scaled to ``[-1, 1]`` by the map's size,
            the weapon cooldowns as fractions of the unit's cooldown (negative ones as 0) and the unit types
            divided by the largest type index, as SMAC and MicroBattle scale their states; ``False``
            (default): SMAX's world state as it is (positions in map units, up to 32).
        attack_mode: the scripted enemies' target choice (``"closest"``, JaxMARL's training setting, or
            ``"random"``).
        **smax_kwargs: more arguments of SMAX (``max_steps``, ``walls_cause_death``, ``see_enemy_actions``,
            ``won_battle_bonus``, ...).

    Raises:
        ValueError: an unknown map (the message lists SMAX's), a bad ``num_envs`` or ``reward_scale``.
        ImportError: without the ``smax`` extra.
    """

    def __init__(
        self,
        map_name: str = "3m",
        *,
        num_envs: int = 1,
        device: torch.device | str = "cpu",
        seed: int | None = None,
        strict_actions: bool = True,
        timeout_is_truncation: bool = False,
        state_last_action: bool = True,
        reward_scale: float = 1.0,
        normalize_state: bool = False,
        attack_mode: str = "closest",
        **smax_kwargs: Any,
    ) -> None:
        checked_num_envs(num_envs)
        if not reward_scale > 0:
            raise ValueError(f"reward_scale={reward_scale!r} must be positive.")
        jax = _jax()
        from jaxmarl.environments.smax import HeuristicEnemySMAX
        from jaxmarl.environments.smax.smax_env import MAP_NAME_TO_SCENARIO

        if map_name not in MAP_NAME_TO_SCENARIO:
            raise ValueError(
                f"SMAXEnv: unknown map {map_name!r}; SMAX has {', '.join(MAP_NAME_TO_SCENARIO)}."
            )
        device = torch.device(device)
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        settings = {"see_enemy_actions": True, "walls_cause_death": True, **smax_kwargs}
        self._smax = HeuristicEnemySMAX(
            scenario=MAP_NAME_TO_SCENARIO[map_name], attack_mode=attack_mode, **settings
        )
        self.map_name = map_name
        self.strict_actions = bool(strict_actions)
        self.timeout_is_truncation = bool(timeout_is_truncation)
        self.state_last_action = bool(state_last_action)
        self.reward_scale = float(reward_scale)
        self.normalize_state = bool(normalize_state)
        self._jax_device = _jax_device(jax, device)
        self._from_dlpack = jax.dlpack.from_dlpack
        self._action_generator = torch.Generator(device=device)
        self._make_battle_specs()
        seed = seed_or_draw(seed)
        self._key = jax.device_put(jax.random.PRNGKey(0), self._jax_device)
        self._state = self._initial_state(jax)
        self._compile(jax)
        self._observed: tuple[torch.Tensor, ...] | None = None
        self._last_action = torch.zeros(num_envs, self.n_agents, self.n_actions, device=device)
        self.set_seed(seed)

    # ------------------------------------------------------------------ sizes
    @property
    def n_agents(self) -> int:
        """Number of controlled agents (SMAX's allies)."""
        return int(self._smax.num_allies)

    @property
    def n_enemies(self) -> int:
        return int(self._smax.num_enemies)

    @property
    def n_actions(self) -> int:
        """``5 + n_enemies``: four moves, stop, one attack per enemy."""
        return int(self._smax.num_ally_actions)

    @property
    def obs_dim(self) -> int:
        return int(self._smax.obs_size)

    @property
    def _state_unit_size(self) -> int:
        return len(self._smax.own_features)  # the scaled state keeps SMAX's per-unit layout

    @property
    def state_dim(self) -> int:
        """Width of ``"state"`` (including the last actions when ``state_last_action``)."""
        last_actions = self.n_agents * self.n_actions if self.state_last_action else 0
        return int(self._smax.state_size) + last_actions

    @property
    def episode_limit(self) -> int:
        return int(self._smax.max_steps)

    # ------------------------------------------------------------------ jax functions
    def _initial_state(self, jax: Any) -> Any:
        keys_ = jax.random.split(jax.random.PRNGKey(0), self.batch_size[0])
        return jax.vmap(self._smax.reset)(jax.device_put(keys_, self._jax_device))[1]

    def _compile(self, jax: Any) -> None:
        """Compiles the step and the partial reset for this batch (once: their shapes never change)."""
        jnp, smax, num_envs = jax.numpy, self._smax, self.batch_size[0]
        n_allies = self.n_agents

        size = jnp.array([smax.map_width, smax.map_height], dtype=jnp.float32)

        def world_state(battle: Any) -> Any:
            if not self.normalize_state:
                return smax.get_world_state(battle)
            units, types = battle.state, battle.state.unit_types
            cooldown = jnp.maximum(units.unit_weapon_cooldowns, 0.0) / smax.unit_type_weapon_cooldowns[types]
            features = (
                jnp.concatenate(
                    [
                        (units.unit_health / smax.unit_type_health[types])[:, None],
                        (units.unit_positions - size / 2) / (size / 2),
                        cooldown[:, None],
                        jax.nn.one_hot(types, smax.unit_type_bits),
                    ],
                    -1,
                )
                * units.unit_alive[:, None]
            )
            largest_type = max(smax.unit_type_bits - 1, 1)
            return jnp.concatenate([features.reshape(-1), units.unit_teams, types / largest_type])

        def observe(state: Any) -> tuple[Any, ...]:
            def one(battle: Any) -> tuple[Any, Any, Any]:
                obs = smax.get_obs(battle)
                avail = smax.get_avail_actions(battle)
                return (
                    jnp.stack([obs[agent] for agent in smax.agents]).astype(jnp.float32),
                    jnp.stack([avail[agent] for agent in smax.agents]).astype(bool),
                    world_state(battle).astype(jnp.float32),
                )

            return jax.vmap(one)(state)

        def outcome(state: Any) -> tuple[Any, Any, Any]:
            alive = state.state.unit_alive
            allies_alive, enemies_alive = alive[:, :n_allies].any(-1), alive[:, n_allies:].any(-1)
            won = ~enemies_alive & allies_alive
            fought_out = ~enemies_alive | ~allies_alive
            timed_out = (state.state.step >= smax.max_steps) & ~fought_out
            return won, fought_out, timed_out

        def select(rows: Any, new: Any, old: Any) -> Any:
            return jax.tree.map(
                lambda n, o: jnp.where(rows.reshape((-1,) + (1,) * (n.ndim - 1)), n, o), new, old
            )

        def reset(key: Any, state: Any, rows: Any) -> tuple[Any, ...]:
            key, sub = jax.random.split(key)
            fresh = jax.vmap(smax.reset)(jax.random.split(sub, num_envs))[1]
            state = select(rows, fresh, state)
            return (key, state, *observe(state))

        def step(key: Any, state: Any, actions: Any, active: Any) -> tuple[Any, ...]:
            key, sub = jax.random.split(key)
            named = {agent: actions[:, i] for i, agent in enumerate(smax.agents)}
            _, new, rewards, _, _ = jax.vmap(smax.step_env)(jax.random.split(sub, num_envs), state, named)
            state = select(active, new, state)
            reward = jnp.where(active, rewards[smax.agents[0]], 0.0).astype(jnp.float32)
            return (key, state, *observe(state), reward, *outcome(state))

        rows = jax.device_put(jnp.ones(num_envs, dtype=bool), self._jax_device)
        actions = jax.device_put(
            jnp.full((num_envs, n_allies), STOP_ACTION, dtype=jnp.int32), self._jax_device
        )
        start = time.perf_counter()
        self._reset_fn = jax.jit(reset).lower(self._key, self._state, rows).compile()
        self._step_fn = jax.jit(step).lower(self._key, self._state, actions, rows).compile()
        self.compile_seconds = time.perf_counter() - start
        self._jnp = jnp

    def _to_jax(self, tensor: torch.Tensor) -> Any:
        return self._from_dlpack(tensor.contiguous())

    def _to_torch(self, array: Any) -> torch.Tensor:
        return torch.from_dlpack(array)

    def get_battle_state(self) -> TensorDict:
        """Every unit's (allies, then enemies) ``"hp"``, ``"x"``, ``"y"``, ``"shield"`` (zeros in SMAX).

        Batch ``[num_envs]``; the names of :meth:`MicroBattleEnv.get_battle_state` (for scripted policies).
        """
        battles = self._state.state
        hp = self._to_torch(battles.unit_health).to(torch.float32)
        position = self._to_torch(battles.unit_positions).to(torch.float32)
        return TensorDict(
            {
                "hp": hp.clone(),
                "shield": torch.zeros_like(hp),
                "x": position[..., 0].clone(),
                "y": position[..., 1].clone(),
            },
            batch_size=self.batch_size,
            device=self.device,
        )

    # ------------------------------------------------------------------ seeding, snapshots
    def _set_seed(self, seed: int | None) -> None:
        if seed is not None:
            import jax

            self._key = jax.device_put(jax.random.PRNGKey(int(seed) % 2**32), self._jax_device)
            self._action_generator.manual_seed(
                (int(seed) * 6364136223846793005 + 1442695040888963407) % 2**63
            )

    def get_extra_state(self) -> dict[str, Any]:
        """The battles in flight: SMAX's state (every leaf), the jax key, the observations, the last actions.

        ``env.state_dict()`` holds it (with the action generator), so a checkpoint of a collector's env
        resumes its battles.
        """
        import jax

        leaves = jax.tree.leaves((self._key, self._state))
        return {
            "leaves": {f"{i}": torch.from_numpy(_storable(np.array(leaf))) for i, leaf in enumerate(leaves)},
            "last_action": self._last_action.clone(),
            "observed": [] if self._observed is None else [x.clone() for x in self._observed],
            "action_generator": self._action_generator.get_state(),
        }

    def set_extra_state(self, state: dict[str, Any]) -> None:
        """Restores :meth:`get_extra_state` (from an env of the same map and ``num_envs``)."""
        import jax

        current, treedef = jax.tree.flatten((self._key, self._state))
        saved = state["leaves"]
        if len(saved) != len(current) or any(
            tuple(saved[f"{i}"].shape) != tuple(leaf.shape) for i, leaf in enumerate(current)
        ):
            raise ValueError(
                f"SMAXEnv.load_state_dict: the saved battles do not fit this env ({self.map_name}, "
                f"num_envs={self.batch_size[0]}); build it with the map and num_envs they were saved from."
            )
        leaves = [
            jax.device_put(saved[f"{i}"].numpy().view(np.asarray(leaf).dtype), self._jax_device)
            for i, leaf in enumerate(current)
        ]
        self._key, self._state = jax.tree.unflatten(treedef, leaves)
        self._last_action = state["last_action"].clone().to(self.device)
        self._action_generator.set_state(state["action_generator"])
        observed = [x.clone().to(self.device) for x in state["observed"]]
        self._observed = tuple(observed) if observed else None

    # ------------------------------------------------------------------ TorchRL hooks
    def _output(
        self,
        observed: tuple[Any, ...],
        won: torch.Tensor,
        terminated: torch.Tensor,
        truncated: torch.Tensor,
        reward: torch.Tensor | None = None,
    ) -> TensorDict:
        obs, mask, world = (self._to_torch(x) for x in observed)
        state = torch.cat([world, self._last_action.flatten(1)], -1) if self.state_last_action else world
        self._observed = (obs, mask)
        batch = self.batch_size
        source = {
            keys.AGENTS: TensorDict._new_unsafe(
                {"observation": obs, "action_mask": mask},
                batch_size=(*batch, self.n_agents),
                device=self.device,
            ),
            keys.STATE: state,
            keys.INFO: TensorDict._new_unsafe(
                {keys.BATTLE_WON[-1]: won}, batch_size=batch, device=self.device
            ),
            keys.DONE: terminated | truncated,
            keys.TERMINATED: terminated,
            keys.TRUNCATED: truncated,
        }
        if reward is not None:
            source[keys.REWARD] = reward
        return TensorDict._new_unsafe(source, batch_size=batch, device=self.device)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDictBase:
        rows = None if tensordict is None else tensordict.get("_reset", None)
        if rows is None:
            rows = torch.ones(self.batch_size, dtype=torch.bool, device=self.device)
        else:
            rows = rows.reshape(self.batch_size[0], -1).any(-1)
        self._key, self._state, *observed = self._reset_fn(self._key, self._state, self._to_jax(rows))
        self._last_action[rows] = 0.0
        false = torch.zeros(*self.batch_size, 1, dtype=torch.bool, device=self.device)
        return self._output(observed, false, false, false)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self._observed is None:
            raise RuntimeError("SMAXEnv: reset the env before stepping it (env.reset()).")
        obs, mask = self._observed
        action = tensordict.get(keys.AGENT_ACTION).long().reshape(mask.shape[:-1])
        active = tensordict.get("_step", None)
        active = (
            torch.ones(self.batch_size, dtype=torch.bool, device=self.device)
            if active is None
            else active.reshape(self.batch_size)
        )
        action = checked_actions(
            action,
            mask,
            fallback=torch.full_like(action, STOP_ACTION),
            checked=active,
            strict=self.strict_actions,
            env_name=f"SMAXEnv({self.map_name})",
        )
        self._key, self._state, *out = self._step_fn(
            self._key, self._state, self._to_jax(action.to(torch.int32)), self._to_jax(active)
        )
        observed, (reward, won, fought_out, timed_out) = out[:3], (self._to_torch(x) for x in out[3:])
        one_hot = torch.nn.functional.one_hot(action, self.n_actions).to(self._last_action.dtype)
        self._last_action = torch.where(active[:, None, None], one_hot, self._last_action)
        if self.timeout_is_truncation:
            terminated, truncated = fought_out, timed_out
        else:
            terminated, truncated = fought_out | timed_out, torch.zeros_like(timed_out)
        return self._output(
            observed,
            won.unsqueeze(-1),
            terminated.unsqueeze(-1),
            truncated.unsqueeze(-1),
            (self.reward_scale * reward).unsqueeze(-1),
        )

    def _action_mask(self) -> torch.Tensor:
        if self._observed is None:
            raise RuntimeError("SMAXEnv: reset the env before drawing actions (env.reset()).")
        return self._observed[1]


def _storable(array: np.ndarray) -> np.ndarray:
    """``array`` in a dtype torch stores (jax keys are uint32: viewed as int32, bit for bit)."""
    return array.view(np.int32) if array.dtype == np.uint32 else np.ascontiguousarray(array)
