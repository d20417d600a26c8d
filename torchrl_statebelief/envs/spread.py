"""Partially observable MPE ``simple_spread`` (thesis §3.6.7), batched in torch.

``n_agents`` agents and as many landmarks start uniformly in ``[−W, W]²`` with
``W = √(n_agents / 3)``: the world grows with the team so that the density of the original
3-agent task (``W = 1``) is kept for 6 and 9 agents, as the thesis does. The team must cover
every landmark while avoiding collisions. The physics are MPE's (``mpe2/_mpe_utils/core.py`` and
``simple_env.py``; the values are its defaults and ``simple_spread``'s):

* agents are discs of radius ``AGENT_SIZE = 0.15`` and mass 1; landmarks do not collide;
* action ``k`` (0 no-op, 1 −x, 2 +x, 3 −y, 4 +y, MPE's discrete order) is a force of
  ``SENSITIVITY = 5`` along that direction;
* overlapping agents push each other apart with MPE's soft contact force
  ``contact_force · (p_i − p_j)/|p_i − p_j| · k·softplus(−(|p_i − p_j| − 0.3)/k)``,
  ``contact_force = 100``, ``k = CONTACT_MARGIN = 1e-3``;
* integration with ``DT = 0.1`` and ``DAMPING = 0.25``, in MPE's order:
  ``p ← p + v·dt``, then ``v ← v·(1 − damping) + F·dt`` (so a force moves an agent one step
  later), then ``|v|`` is clipped to ``max_speed`` if given (``simple_spread`` gives none).

Reward (shared, ``[B, 1]``), computed on the positions reached:
``−Σ_landmarks min_agents ‖p_agent − p_landmark‖ − (number of colliding pairs)``, a pair
colliding when the centres are closer than ``2 · AGENT_SIZE``. Each pair counts once; MPE
instead charges −1 to each agent of a pair in its per-agent local reward and mixes global and
local rewards with ``local_ratio``. Episodes are truncated after ``max_steps = 25`` steps and
never terminate.

Keys (``torchrl_statebelief.keys``), with ``B = num_envs``, ``N = n_agents``:

* ``("agents", "observation")`` float32 ``[B, N, 6N + 1]``: own velocity (2) and position (2),
  then one slot ``[visible, dx, dy]`` per landmark (``N`` slots) and per other agent (``N − 1``
  slots, in index order, skipping the agent itself), ``(dx, dy)`` the entity's position relative
  to the agent. An entity farther than ``obs_radius`` (``‖(dx, dy)‖ > obs_radius``) gives an
  all-zero slot; ``obs_radius=None`` sees everything (every flag 1, MPE's observation plus flags).
* ``("agents", "action_mask")`` bool ``[B, N, 5]``, all ``True``; ``("agents", "action")``
  int64 ``[B, N]``.
* ``"state"`` float32 ``[B, 6N]``: all agents' positions ``(N × 2)``, their velocities
  ``(N × 2)``, then the landmarks' positions ``(N × 2)``, each flattened agent-major.
* under ``"next"``: ``"reward"`` float32 ``[B, 1]``, ``"done"`` / ``"terminated"`` /
  ``"truncated"`` bool ``[B, 1]``.

A configuration can be placed with ``env.reset(TensorDict({"state": s}, [B]), set_state=True)``
(TorchRL's deterministic reset), ``s`` laid out as ``"state"``.
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Categorical, Composite, Unbounded

from torchrl_statebelief import keys
from torchrl_statebelief.envs.common import GeneratorEnvBase, agent_action_spec, done_spec, team_reward_spec

__all__ = ["POSpreadEnv"]


def _positive_int(name: str, value: object, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}.")
    return value


def _real(name: str, value: object, *, allow_none: bool, strictly_positive: bool) -> float | None:
    if value is None and allow_none:
        return None
    bad = isinstance(value, bool) or not isinstance(value, (int, float))
    if not bad:
        value = float(value)
        bad = math.isnan(value) or value < 0 or (strictly_positive and value == 0)
    if bad:
        bound = "> 0" if strictly_positive else ">= 0"
        accepted = "None or a number" if allow_none else "a number"
        raise ValueError(f"{name} must be {accepted} {bound}, got {value!r}.")
    return value


class POSpreadEnv(GeneratorEnvBase):
    """MPE's ``simple_spread`` with an observation radius and a world scaled with the team size.

    Keyword Args:
        n_agents: agents (and landmarks); the thesis uses 3, 6 and 9, any ``>= 2`` works.
            Defaults to 3.
        obs_radius: an agent sees the landmarks and the other agents within this distance
            (inclusive); ``None`` (the default) sees them all.
        num_envs: the batch size. Defaults to 1.
        device: where the worlds and the data live. Defaults to ``"cpu"``.
        seed: seeds the env's generator (initial positions). ``None`` draws a seed from torch's
            global generator, so ``torch.manual_seed`` makes the env reproducible too.
        max_steps: the episode length (truncation). Defaults to 25, MPE's ``max_cycles``.
        max_speed: clips the agents' speed; ``None`` (the default, as in ``simple_spread``)
            does not.
        contact_force: the strength of MPE's soft collision push between agents (MPE: 100);
            0 lets agents pass through each other (collisions are still penalised).

    Raises:
        ValueError: ``n_agents < 2``, ``num_envs`` or ``max_steps`` not a positive integer, a
            negative ``obs_radius``, a non-positive ``max_speed``, a negative ``contact_force``;
            at a step, an action outside ``[0, 5)``.

    Examples:
        >>> import torch
        >>> from torchrl.envs.utils import check_env_specs
        >>> env = POSpreadEnv(n_agents=6, obs_radius=0.8, num_envs=4, seed=0)
        >>> check_env_specs(env)
        >>> env.world_half_width == 2 ** 0.5
        True
        >>> rollout = env.rollout(25)
        >>> rollout["agents", "observation"].shape, rollout["state"].shape
        (torch.Size([4, 25, 6, 37]), torch.Size([4, 25, 36]))
        >>> rollout["next", "truncated"][:, -1, 0].tolist()
        [True, True, True, True]
    """

    AGENT_SIZE = 0.15
    DT = 0.1
    DAMPING = 0.25
    SENSITIVITY = 5.0
    CONTACT_MARGIN = 1e-3
    NO_OP, LEFT, RIGHT, DOWN, UP = range(5)
    MOVES = ((0.0, 0.0), (-1.0, 0.0), (1.0, 0.0), (0.0, -1.0), (0.0, 1.0))
    """Unit force directions of the actions (MPE's discrete order)."""
    NUM_ACTIONS = 5

    _supports_set_state = True

    def __init__(
        self,
        *,
        n_agents: int = 3,
        obs_radius: float | None = None,
        num_envs: int = 1,
        device: torch.device | str = "cpu",
        seed: int | None = None,
        max_steps: int = 25,
        max_speed: float | None = None,
        contact_force: float = 100.0,
    ) -> None:
        self._n_agents = _positive_int("n_agents", n_agents, minimum=2)
        _positive_int("num_envs", num_envs)
        self.max_steps = _positive_int("max_steps", max_steps)
        self.obs_radius = _real("obs_radius", obs_radius, allow_none=True, strictly_positive=False)
        self.max_speed = _real("max_speed", max_speed, allow_none=True, strictly_positive=True)
        self.contact_force = _real("contact_force", contact_force, allow_none=False, strictly_positive=False)
        device = torch.device(device)
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        n = self._n_agents
        self.n_landmarks = n
        self.world_half_width = math.sqrt(n / 3)
        self.observation_size = 4 + 3 * self.n_landmarks + 3 * (n - 1)
        self.state_size = 4 * n + 2 * self.n_landmarks
        others = torch.tensor(
            [[j for j in range(n) if j != i] for i in range(n)], dtype=torch.int64, device=device
        )
        self.register_buffer("_others", others)
        self.register_buffer("_moves", torch.tensor(self.MOVES, dtype=torch.float32, device=device))
        self.register_buffer("_pos", torch.zeros(num_envs, n, 2, device=device))
        self.register_buffer("_vel", torch.zeros(num_envs, n, 2, device=device))
        self.register_buffer("_landmarks", torch.zeros(num_envs, self.n_landmarks, 2, device=device))
        self.register_buffer("_elapsed", torch.zeros(num_envs, dtype=torch.int64, device=device))
        self._make_specs()
        self._seed_generator(seed)

    @property
    def n_agents(self) -> int:
        """The number of agents (= the number of landmarks)."""
        return self._n_agents

    @property
    def agent_state_index(self) -> torch.Tensor:
        """Where each agent's position and velocity lie in ``"state"``: int64 ``[N, 4]``."""
        n = torch.arange(self._n_agents).unsqueeze(-1)
        return torch.cat([2 * n, 2 * n + 1, 2 * self._n_agents + 2 * n, 2 * self._n_agents + 2 * n + 1], -1)

    @property
    def group_map(self) -> dict[str, list[str]]:
        """TorchRL's group map: one ``"agents"`` group."""
        return {keys.AGENTS: [f"agent_{i}" for i in range(self._n_agents)]}

    def _make_specs(self) -> None:
        batch, device, n = self.batch_size, self.device, self._n_agents
        agents = Composite(
            {
                keys.OBSERVATION: Unbounded(
                    shape=(*batch, n, self.observation_size), dtype=torch.float32, device=device
                ),
                "action_mask": Categorical(
                    2, shape=(*batch, n, self.NUM_ACTIONS), dtype=torch.bool, device=device
                ),
            },
            shape=(*batch, n),
            device=device,
        )
        self.observation_spec = Composite(
            {
                keys.AGENTS: agents,
                keys.STATE: Unbounded(shape=(*batch, self.state_size), dtype=torch.float32, device=device),
            },
            shape=batch,
            device=device,
        )
        self.full_action_spec = agent_action_spec(self.NUM_ACTIONS, n, batch, device)
        self.full_reward_spec = team_reward_spec(batch, device)
        self.full_done_spec = done_spec(batch, device)

    # -- world ---------------------------------------------------------------------------

    def _state(self) -> torch.Tensor:
        return torch.cat([self._pos.flatten(1), self._vel.flatten(1), self._landmarks.flatten(1)], dim=-1)

    def _slots(self, relative: torch.Tensor) -> torch.Tensor:
        """``[visible, dx, dy]`` slots from relative positions ``[..., 2]``."""
        if self.obs_radius is None:
            visible = torch.ones_like(relative[..., :1])
        else:
            distance = torch.linalg.vector_norm(relative, dim=-1, keepdim=True)
            visible = (distance <= self.obs_radius).to(relative.dtype)
        return torch.cat([visible, relative * visible], dim=-1)

    def _observation(self) -> torch.Tensor:
        num_envs, n = self.batch_size[0], self._n_agents
        to_landmarks = self._landmarks[:, None, :, :] - self._pos[:, :, None, :]  # [B, N, L, 2]
        to_agents = self._pos[:, None, :, :] - self._pos[:, :, None, :]  # [B, N, N, 2]: j relative to i
        to_others = to_agents[:, torch.arange(n, device=self.device)[:, None], self._others]  # [B, N, N-1, 2]
        return torch.cat(
            [
                self._vel,
                self._pos,
                self._slots(to_landmarks).flatten(2),
                self._slots(to_others).flatten(2),
            ],
            dim=-1,
        ).reshape(num_envs, n, self.observation_size)

    def _pairwise(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Agent-to-agent offsets ``p_i − p_j`` ``[B, N, N, 2]`` and distances ``[B, N, N]``."""
        delta = self._pos[:, :, None, :] - self._pos[:, None, :, :]
        return delta, torch.linalg.vector_norm(delta, dim=-1)

    def _reward(self) -> torch.Tensor:
        coverage = torch.linalg.vector_norm(self._landmarks[:, :, None, :] - self._pos[:, None, :, :], dim=-1)
        _, distance = self._pairwise()
        pairs = torch.triu(distance < 2 * self.AGENT_SIZE, diagonal=1)
        return -coverage.min(dim=-1).values.sum(-1) - pairs.flatten(1).sum(-1).to(torch.float32)

    def _output(self, terminated: torch.Tensor, truncated: torch.Tensor) -> TensorDict:
        num_envs, n = self.batch_size[0], self._n_agents
        agents = TensorDict(
            {
                keys.OBSERVATION: self._observation(),
                "action_mask": torch.ones(
                    num_envs, n, self.NUM_ACTIONS, dtype=torch.bool, device=self.device
                ),
            },
            batch_size=(num_envs, n),
            device=self.device,
        )
        return TensorDict(
            {
                keys.AGENTS: agents,
                keys.STATE: self._state(),
                keys.DONE: terminated | truncated,
                keys.TERMINATED: terminated,
                keys.TRUNCATED: truncated,
            },
            batch_size=self.batch_size,
            device=self.device,
        )

    # -- EnvBase -------------------------------------------------------------------------

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        num_envs, n, w = self.batch_size[0], self._n_agents, self.world_half_width
        mask = None if tensordict is None else tensordict.get("_reset", None)
        if mask is None:
            rows = torch.arange(num_envs, device=self.device)
        else:
            rows = mask.reshape(num_envs, -1).any(-1).nonzero().squeeze(-1)
        count = rows.numel()
        if count:
            state = None
            if kwargs.get("set_state") and tensordict is not None:
                state = tensordict.get(keys.STATE, None)
            if state is None:
                uniform = torch.rand(
                    count, n + self.n_landmarks, 2, generator=self._generator, device=self.device
                )
                positions = (2 * uniform - 1) * w
                self._pos[rows] = positions[:, :n]
                self._vel[rows] = 0.0
                self._landmarks[rows] = positions[:, n:]
            else:
                state = state.to(device=self.device, dtype=torch.float32).reshape(num_envs, self.state_size)[
                    rows
                ]
                self._pos[rows] = state[:, : 2 * n].reshape(count, n, 2)
                self._vel[rows] = state[:, 2 * n : 4 * n].reshape(count, n, 2)
                self._landmarks[rows] = state[:, 4 * n :].reshape(count, self.n_landmarks, 2)
            self._elapsed[rows] = 0
        false = torch.zeros(num_envs, 1, dtype=torch.bool, device=self.device)
        return self._output(false, false.clone())

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        num_envs, n = self.batch_size[0], self._n_agents
        action = tensordict.get(keys.AGENT_ACTION).reshape(num_envs, n).to(torch.int64)
        invalid = (action < 0) | (action >= self.NUM_ACTIONS)
        if bool(invalid.any()):
            raise ValueError(f"action {action[invalid][0].item()} is outside [0, {self.NUM_ACTIONS}).")
        force = self._moves[action] * self.SENSITIVITY
        if self.contact_force:
            delta, distance = self._pairwise()  # MPE computes contacts before integrating
            k = self.CONTACT_MARGIN
            penetration = torch.nn.functional.softplus(-(distance - 2 * self.AGENT_SIZE) / k) * k
            direction = delta / distance.clamp_min(1e-12).unsqueeze(-1)  # zero on the diagonal (delta = 0)
            force = force + (self.contact_force * direction * penetration.unsqueeze(-1)).sum(2)
        self._pos += self._vel * self.DT
        self._vel = self._vel * (1 - self.DAMPING) + force * self.DT
        if self.max_speed is not None:
            speed = torch.linalg.vector_norm(self._vel, dim=-1, keepdim=True)
            clipped = self._vel / speed.clamp_min(1e-12) * self.max_speed
            self._vel = torch.where(speed > self.max_speed, clipped, self._vel)
        self._elapsed += 1
        truncated = (self._elapsed >= self.max_steps).unsqueeze(-1)
        terminated = torch.zeros_like(truncated)
        out = self._output(terminated, truncated)
        out.set(keys.REWARD, self._reward().unsqueeze(-1))
        return out

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(n_agents={self._n_agents}, obs_radius={self.obs_radius}, "
            f"num_envs={self.batch_size[0]}, max_steps={self.max_steps}, max_speed={self.max_speed}, "
            f"device={self.device})"
        )
