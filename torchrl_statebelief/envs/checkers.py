"""Checkers, the credit-assignment probe of VDN (Sunehag et al., 2018), batched in torch.

Two agents walk a 3 × 8 grid. Columns 0–5 hold a checkerboard of apples and lemons (row ``r``,
column ``c`` is an apple when ``r + c`` is even), columns 6–7 are empty, and the agents start
at ``(0, 6)`` (agent 1) and ``(2, 6)`` (agent 2), so a wall of lemons stands between them and the
apples. Agent 1 is *sensitive*: +10 per apple, −10 per lemon; agent 2 scores +1 / −1. Items
vanish when collected. The team shares one reward, the sum of both agents' item rewards minus
0.01 per step, and the episode **terminates** when the last apple is eaten, or is **truncated**
after ``max_steps`` steps. The optimum (thesis §3.6.4, Fig. 3.6): agent 2 clears the lemons
that block the way and agent 1 eats every apple. This is the layout of the common public
implementation (ma-gym's ``Checkers``), with two documented differences: the step cost is
charged once per team step (ma-gym charges it to each agent, −0.02 in total), and cells
outside the grid are flagged in a wall channel (ma-gym leaves them all-zero).

Actions (both agents, ``Categorical(5)``): 0 stop, 1 north (row − 1), 2 south (row + 1),
3 east (column + 1), 4 west (column − 1) — the move order of SMAC's layout, without its
no-op. A move off the grid, or into the other agent's cell, leaves the agent in place. The
agents move one after the other within a step, agent 1 first (ma-gym's rule): agent 2 cannot
enter the cell agent 1 has just entered, and agent 1 cannot enter the cell agent 2 is about to
leave. ``("agents", "action_mask")`` is all ``True``: every action is always legal (a blocked
move is a stop), as in the original task.

Keys (``torchrl_statebelief.keys``), with ``B = num_envs``:

* ``("agents", "observation")`` float32 ``[B, 2, 38]`` in ``[0, 1]``: the agent's 3 × 3
  neighbourhood, row-major from its north-west cell, 4 channels per cell (apple, lemon, other
  agent, wall / outside the grid) → 36 values, then its own position ``(row / 2, column / 7)``.
* ``("agents", "action_mask")`` bool ``[B, 2, 5]``; ``("agents", "action")`` int64 ``[B, 2]``.
* ``"state"`` float32 ``[B, 52]`` in ``[0, 1]``: the apple grid (24, row-major), the lemon grid
  (24), then both agents' normalised positions ``(row / 2, column / 7)`` (agent 1, agent 2).
* under ``"next"``: team ``"reward"`` float32 ``[B, 1]``, ``"done"`` / ``"terminated"`` /
  ``"truncated"`` bool ``[B, 1]``.

The env is deterministic: its :class:`torch.Generator` (seeded by ``set_seed``) draws nothing,
and is kept for the interface every env of the library shares. A custom board can be loaded
with ``env.reset(TensorDict({"state": s}, [B]), set_state=True)`` (TorchRL's deterministic
reset), ``s`` laid out as the ``"state"`` entry above.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite

from torchrl_statebelief import keys
from torchrl_statebelief.envs.common import GeneratorEnvBase, agent_action_spec, done_spec, team_reward_spec

__all__ = ["CheckersEnv"]


def _positive_int(name: str, value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}.")
    return value


class CheckersEnv(GeneratorEnvBase):
    """VDN's two-agent Checkers task, ``num_envs`` boards at a time, with a privileged ``"state"``.

    Keyword Args:
        num_envs: the batch size. Defaults to 1.
        device: where the boards and the data live. Defaults to ``"cpu"``.
        seed: seeds the env's generator (the env draws nothing from it: the task is
            deterministic). ``None`` draws a seed from torch's global generator.
        max_steps: the step limit after which an episode is truncated. Defaults to 100.

    Raises:
        ValueError: ``num_envs`` or ``max_steps`` is not a positive integer; at a step, an action
            outside ``[0, 5)``; at a ``set_state`` reset, an invalid board.

    Reset: a plain reset lays the standard board; ``_reset`` honours TorchRL's ``"_reset"`` mask
    (only the masked boards are laid again, which is how auto-reset works), and
    ``reset(td, set_state=True)`` loads the boards encoded in ``td["state"]``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.envs.utils import check_env_specs
        >>> env = CheckersEnv(num_envs=2, seed=0)
        >>> check_env_specs(env)
        >>> td = env.reset()
        >>> td["agents", "observation"].shape, td["state"].shape
        (torch.Size([2, 2, 38]), torch.Size([2, 52]))
        >>> # agent 1 steps south, then west onto the apple at (1, 5); agent 2 stops
        >>> for move in (CheckersEnv.SOUTH, CheckersEnv.WEST):
        ...     td["agents", "action"] = torch.tensor([[move, CheckersEnv.STOP]] * 2)
        ...     td = env.step(td)
        ...     print(round(td["next", "reward"][0, 0].item(), 2))
        ...     td = td["next"]
        -0.01
        9.99
    """

    HEIGHT = 3
    WIDTH = 8
    ITEM_COLUMNS = 6
    """Columns ``0 … ITEM_COLUMNS − 1`` hold the apples and lemons."""
    START = ((0, 6), (2, 6))
    """Start cells ``(row, column)`` of agent 1 and agent 2."""
    APPLE_REWARD = (10.0, 1.0)
    """What an apple is worth when agent 1 / agent 2 eats it."""
    LEMON_REWARD = (-10.0, -1.0)
    """What a lemon is worth when agent 1 / agent 2 eats it."""
    STEP_COST = 0.01
    """Subtracted from the team reward at every step."""
    OPTIMAL_RETURN = 86.63
    """The best return of the standard board (exhaustive search, ``tests/test_checkers.py``): in
    :attr:`OPTIMAL_STEPS` steps agent 2 eats the lemons at (1, 4), (1, 2), (1, 0), agent 1 the nine apples."""
    OPTIMAL_STEPS = 37
    """The length of that episode."""
    STOP, NORTH, SOUTH, EAST, WEST = range(5)
    MOVES = ((0, 0), (-1, 0), (1, 0), (0, 1), (0, -1))
    """``(row, column)`` offsets of the actions, indexed by action."""
    NUM_ACTIONS = 5
    N_AGENTS = 2
    CHANNELS = 4
    """Per-cell observation channels: apple, lemon, other agent, wall / outside."""
    OBSERVATION_SIZE = 3 * 3 * CHANNELS + 2
    STATE_SIZE = 2 * HEIGHT * WIDTH + 2 * N_AGENTS

    _supports_set_state = True

    def __init__(
        self,
        *,
        num_envs: int = 1,
        device: torch.device | str = "cpu",
        seed: int | None = None,
        max_steps: int = 100,
    ) -> None:
        _positive_int("num_envs", num_envs)
        self.max_steps = _positive_int("max_steps", max_steps)
        device = torch.device(device)
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        H, W = self.HEIGHT, self.WIDTH
        rows = torch.arange(H, device=device)[:, None]
        cols = torch.arange(W, device=device)[None, :]
        on_board = (cols < self.ITEM_COLUMNS).expand(H, W)
        even = (rows + cols) % 2 == 0
        self.register_buffer("_initial_apples", on_board & even)
        self.register_buffer("_initial_lemons", on_board & ~even)
        self.register_buffer("_start", torch.tensor(self.START, dtype=torch.int64, device=device))
        self.register_buffer("_moves", torch.tensor(self.MOVES, dtype=torch.int64, device=device))
        self.register_buffer("_apple_reward", torch.tensor(self.APPLE_REWARD, device=device))
        self.register_buffer("_lemon_reward", torch.tensor(self.LEMON_REWARD, device=device))
        self.register_buffer("_scale", torch.tensor([H - 1, W - 1], dtype=torch.float32, device=device))
        wall = torch.ones(H + 2, W + 2, device=device)
        wall[1:-1, 1:-1] = 0.0
        self.register_buffer("_wall", wall)
        self.register_buffer("_apples", self._initial_apples.expand(num_envs, H, W).clone())
        self.register_buffer("_lemons", self._initial_lemons.expand(num_envs, H, W).clone())
        self.register_buffer("_pos", self._start.expand(num_envs, 2, 2).clone())
        self.register_buffer("_elapsed", torch.zeros(num_envs, dtype=torch.int64, device=device))
        self._make_specs()
        self._seed_generator(seed)

    @property
    def n_agents(self) -> int:
        """The number of agents (2)."""
        return self.N_AGENTS

    @property
    def agent_state_index(self) -> torch.Tensor:
        """Where each agent's position lies in ``"state"``: int64 ``[2, 2]`` (its last four entries)."""
        return torch.arange(self.STATE_SIZE - 2 * self.N_AGENTS, self.STATE_SIZE).view(self.N_AGENTS, 2)

    @property
    def group_map(self) -> dict[str, list[str]]:
        """TorchRL's group map: one ``"agents"`` group, agent 1 first."""
        return {keys.AGENTS: ["agent_0", "agent_1"]}

    def _make_specs(self) -> None:
        batch, device, n = self.batch_size, self.device, self.N_AGENTS
        agents = Composite(
            {
                keys.OBSERVATION: Bounded(
                    0.0, 1.0, shape=(*batch, n, self.OBSERVATION_SIZE), dtype=torch.float32, device=device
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
                keys.STATE: Bounded(
                    0.0, 1.0, shape=(*batch, self.STATE_SIZE), dtype=torch.float32, device=device
                ),
            },
            shape=batch,
            device=device,
        )
        self.full_action_spec = agent_action_spec(self.NUM_ACTIONS, n, batch, device)
        self.full_reward_spec = team_reward_spec(batch, device)
        self.full_done_spec = done_spec(batch, device)

    # -- encoding ------------------------------------------------------------------------

    def _normalised_positions(self) -> torch.Tensor:
        return self._pos.to(torch.float32) / self._scale

    def _state(self) -> torch.Tensor:
        return torch.cat(
            [
                self._apples.flatten(1).to(torch.float32),
                self._lemons.flatten(1).to(torch.float32),
                self._normalised_positions().flatten(1),
            ],
            dim=-1,
        )

    def _observation(self) -> torch.Tensor:
        num_envs, H, W = self.batch_size[0], self.HEIGHT, self.WIDTH
        padded = torch.zeros(num_envs, H + 2, W + 2, 3, device=self.device)
        padded[..., 2] = self._wall
        padded[:, 1:-1, 1:-1, 0] = self._apples.to(torch.float32)
        padded[:, 1:-1, 1:-1, 1] = self._lemons.to(torch.float32)
        window = torch.arange(3, device=self.device)
        rows = self._pos[..., 0, None] + window  # padded coordinates of the 3 × 3 window: [B, 2, 3]
        cols = self._pos[..., 1, None] + window
        envs = torch.arange(num_envs, device=self.device)[:, None, None, None]
        cells = padded[envs, rows[..., :, None], cols[..., None, :]]  # [B, 2, 3, 3, 3]: apple, lemon, wall
        offset = self._pos.flip(1) - self._pos  # where the other agent stands, relative to me: [B, 2, 2]
        delta = window - 1
        other = (offset[..., 0, None, None] == delta[:, None]) & (
            offset[..., 1, None, None] == delta[None, :]
        )
        cells = torch.cat([cells[..., :2], other.unsqueeze(-1).to(torch.float32), cells[..., 2:]], dim=-1)
        return torch.cat([cells.flatten(2), self._normalised_positions()], dim=-1)

    def _output(self, terminated: torch.Tensor, truncated: torch.Tensor) -> TensorDict:
        num_envs = self.batch_size[0]
        agents = TensorDict(
            {
                keys.OBSERVATION: self._observation(),
                "action_mask": torch.ones(
                    num_envs, self.N_AGENTS, self.NUM_ACTIONS, dtype=torch.bool, device=self.device
                ),
            },
            batch_size=(num_envs, self.N_AGENTS),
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

    def _decode(self, state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Boards ``(apples, lemons, positions)`` from ``"state"`` rows ``[n, 52]``; validates them."""
        H, W, cells = self.HEIGHT, self.WIDTH, self.HEIGHT * self.WIDTH
        state = state.to(device=self.device, dtype=torch.float32).reshape(-1, self.STATE_SIZE)
        apples = (state[:, :cells] > 0.5).reshape(-1, H, W)
        lemons = (state[:, cells : 2 * cells] > 0.5).reshape(-1, H, W)
        pos = torch.round(state[:, 2 * cells :].reshape(-1, 2, 2) * self._scale).to(torch.int64)
        inside = (pos >= 0).all() and (pos[..., 0] < H).all() and (pos[..., 1] < W).all()
        if not inside:
            raise ValueError("set_state: an agent position lies outside the 3 x 8 grid.")
        if bool((pos[:, 0] == pos[:, 1]).all(-1).any()):
            raise ValueError("set_state: both agents stand on the same cell.")
        if bool((apples & lemons).any()):
            raise ValueError("set_state: a cell holds both an apple and a lemon.")
        rows = torch.arange(pos.shape[0], device=self.device)[:, None]
        occupied = apples[rows, pos[..., 0], pos[..., 1]] | lemons[rows, pos[..., 0], pos[..., 1]]
        if bool(occupied.any()):
            raise ValueError("set_state: an agent stands on an item (items are eaten on arrival only).")
        return apples, lemons, pos

    # -- EnvBase -------------------------------------------------------------------------

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        num_envs = self.batch_size[0]
        mask = None if tensordict is None else tensordict.get("_reset", None)
        if mask is None:
            rows = torch.arange(num_envs, device=self.device)
        else:
            rows = mask.reshape(num_envs, -1).any(-1).nonzero().squeeze(-1)
        if rows.numel():
            state = None
            if kwargs.get("set_state") and tensordict is not None:
                state = tensordict.get(keys.STATE, None)
            if state is None:
                self._apples[rows] = self._initial_apples
                self._lemons[rows] = self._initial_lemons
                self._pos[rows] = self._start
            else:
                apples, lemons, pos = self._decode(state.reshape(num_envs, -1)[rows])
                self._apples[rows], self._lemons[rows], self._pos[rows] = apples, lemons, pos
            self._elapsed[rows] = 0
        false = torch.zeros(num_envs, 1, dtype=torch.bool, device=self.device)
        return self._output(false, false.clone())

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        num_envs, H, W = self.batch_size[0], self.HEIGHT, self.WIDTH
        action = tensordict.get(keys.AGENT_ACTION).reshape(num_envs, self.N_AGENTS).to(torch.int64)
        invalid = (action < 0) | (action >= self.NUM_ACTIONS)
        if bool(invalid.any()):
            raise ValueError(f"action {action[invalid][0].item()} is outside [0, {self.NUM_ACTIONS}).")
        envs = torch.arange(num_envs, device=self.device)
        reward = torch.full((num_envs,), -self.STEP_COST, dtype=torch.float32, device=self.device)
        for agent in range(self.N_AGENTS):  # agent 1 moves first, then agent 2 (ma-gym's rule)
            here = self._pos[:, agent]
            target = here + self._moves[action[:, agent]]
            inside = (target[:, 0] >= 0) & (target[:, 0] < H) & (target[:, 1] >= 0) & (target[:, 1] < W)
            free = inside & ~(target == self._pos[:, 1 - agent]).all(-1)
            new = torch.where(free.unsqueeze(-1), target, here)
            self._pos[:, agent] = new
            r, c = new[:, 0], new[:, 1]
            apple, lemon = self._apples[envs, r, c], self._lemons[envs, r, c]
            reward += apple * self._apple_reward[agent] + lemon * self._lemon_reward[agent]
            self._apples[envs, r, c] = False
            self._lemons[envs, r, c] = False
        self._elapsed += 1
        terminated = ~self._apples.flatten(1).any(-1)
        truncated = (self._elapsed >= self.max_steps) & ~terminated
        out = self._output(terminated.unsqueeze(-1), truncated.unsqueeze(-1))
        out.set(keys.REWARD, reward.unsqueeze(-1))
        return out

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(num_envs={self.batch_size[0]}, max_steps={self.max_steps}, "
            f"device={self.device})"
        )
