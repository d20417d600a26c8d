"""POMinAtar: a partially observable MinAtar SpaceInvaders with the full MinAtar state (extra ``minatar``).

The thesis's POMinAtar SpaceInvaders ([Thesis §5.5]) hides what a single [MinAtar] frame gives away:

* the two alien-direction channels (``alien_left``, ``alien_right``) are dropped, so the direction
  of the swarm must be remembered;
* the two bullet channels are merged into one, so friendly and enemy fire look alike;
* episodes are cut at 1,000 steps (truncation).

The observation is the ``10 × 10 × 3`` frame ``(cannon, alien, bullet)`` flattened to 300 floats; the
privileged ``"state"`` is the full ``10 × 10 × 6`` MinAtar state (cannon, alien, alien_left,
alien_right, friendly_bullet, enemy_bullet) flattened to 600 floats. Flattening follows numpy's
``(row, column, channel)`` order, so ``observation.reshape(10, 10, 3)`` recovers the frame.

**Noise** (``noisy=True``, the thesis's "binary masking noise"): at every step, each alien cell inside
rows 0–3 × columns 2–7 of the screen (the block where a wave spawns) is shown with probability
``alien_keep_prob`` = 0.8 and each enemy bullet with probability ``enemy_bullet_keep_prob`` = 2/3,
independently; alien cells outside that block, the cannon and friendly bullets are always shown.
This is the thesis's description ([Thesis §5.5]) read literally (the authors' code was not available to check
whether the block moves with the swarm); ``alien_noise_rows`` / ``alien_noise_columns`` change it.
The masks are drawn from the env's own generator (seeded with the env), not from MinAtar's.

MinAtar's own settings are kept: sticky actions with probability 0.1, difficulty ramping, the full
action set of 6 actions (``minimal_action_set=True`` for MinAtar's 4).

Examples:
    >>> env = POMinAtarEnv(num_envs=2, seed=0)                 # doctest: +SKIP
    >>> td = env.reset()                                        # doctest: +SKIP
    >>> td["observation"].shape, td["state"].shape              # doctest: +SKIP
    (torch.Size([2, 300]), torch.Size([2, 600]))
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from torchrl_statebelief.envs.privileged_gym import PrivilegedGymEnv

__all__ = ["POMinAtarEnv", "SPACE_INVADERS_CHANNELS", "import_minatar", "space_invaders_observation"]

SPACE_INVADERS_CHANNELS = ("cannon", "alien", "alien_left", "alien_right", "friendly_bullet", "enemy_bullet")
"""MinAtar SpaceInvaders' state channels, in order (the layout of ``"state"``)."""
_GRID = 10


def import_minatar() -> Any:
    """``import minatar``, or an ImportError that says how to install it."""
    try:
        import minatar
    except ImportError as error:
        raise ImportError(
            'POMinAtarEnv needs the MinAtar package: pip install "torchrl_statebelief[minatar]" '
            "(or pip install minatar)."
        ) from error
    return minatar


def space_invaders_observation(
    state: np.ndarray,
    *,
    alien_mask: np.ndarray | None = None,
    enemy_bullet_mask: np.ndarray | None = None,
) -> np.ndarray:
    """The POMinAtar frame ``(cannon, alien, bullet)`` ``[10, 10, 3]`` of a MinAtar state ``[10, 10, 6]``.

    Args:
        state: a SpaceInvaders state (bool or float), channels as :data:`SPACE_INVADERS_CHANNELS`.

    Keyword Args:
        alien_mask: ``[10, 10]`` bool, the alien cells shown (``None``: all).
        enemy_bullet_mask: ``[10, 10]`` bool, the enemy bullets shown (``None``: all).

    Examples:
        >>> s = np.zeros((10, 10, 6), bool)
        >>> s[9, 5, 0] = s[0, 2, 1] = s[0, 2, 2] = s[3, 4, 4] = s[6, 4, 5] = True
        >>> frame = space_invaders_observation(s)
        >>> frame.shape, int(frame[..., 2].sum()), bool(frame[0, 2, 1])
        ((10, 10, 3), 2, True)
    """
    state = np.asarray(state, dtype=bool)
    alien = state[..., 1] if alien_mask is None else state[..., 1] & alien_mask
    enemy = state[..., 5] if enemy_bullet_mask is None else state[..., 5] & enemy_bullet_mask
    return np.stack([state[..., 0], alien, state[..., 4] | enemy], -1).astype(np.float32)


class POMinAtarEnv(PrivilegedGymEnv):
    """``num_envs`` POMinAtar SpaceInvaders games: the reduced frame and the full MinAtar state (``"state"``).

    Keyword Args:
        num_envs: games stepped together. Defaults to 1.
        noisy: apply the masking noise of the module docstring. Defaults to ``False``.
        alien_keep_prob: probability that an alien cell of the noise block is shown. Defaults to 0.8.
        enemy_bullet_keep_prob: probability that an enemy bullet is shown. Defaults to 2/3.
        alien_noise_rows: ``(first, last)`` rows of the noise block, inclusive. Defaults to ``(0, 3)``.
        alien_noise_columns: ``(first, last)`` columns of the noise block, inclusive. Defaults to ``(2, 7)``.
        max_episode_steps: the time limit. Defaults to 1,000.
        sticky_action_prob: MinAtar's sticky-action probability. Defaults to 0.1.
        difficulty_ramping: MinAtar's difficulty ramping. Defaults to ``True``.
        minimal_action_set: MinAtar's 4 useful actions instead of all 6. Defaults to ``False``.
        seed: seed of the first reset (game ``i`` gets ``seed + i``; the noise generator gets ``seed``).
        device: tensor device. Defaults to CPU.

    Raises:
        ImportError: minatar is not installed.
        ValueError: a probability outside ``[0, 1]`` or a block outside the 10 × 10 screen.
    """

    episode_attributes = (*PrivilegedGymEnv.episode_attributes, "_noise_rng")

    def __init__(
        self,
        *,
        num_envs: int = 1,
        noisy: bool = False,
        alien_keep_prob: float = 0.8,
        enemy_bullet_keep_prob: float = 2.0 / 3.0,
        alien_noise_rows: tuple[int, int] = (0, 3),
        alien_noise_columns: tuple[int, int] = (2, 7),
        max_episode_steps: int | None = 1000,
        sticky_action_prob: float = 0.1,
        difficulty_ramping: bool = True,
        minimal_action_set: bool = False,
        seed: int | None = None,
        device: torch.device | str = "cpu",
    ) -> None:
        import_minatar()
        for name, p in [
            ("alien_keep_prob", alien_keep_prob),
            ("enemy_bullet_keep_prob", enemy_bullet_keep_prob),
            ("sticky_action_prob", sticky_action_prob),
        ]:
            if not 0.0 <= float(p) <= 1.0:
                raise ValueError(f"{name} must lie in [0, 1], got {p!r}.")
        for name, (lo, hi) in [
            ("alien_noise_rows", alien_noise_rows),
            ("alien_noise_columns", alien_noise_columns),
        ]:
            if not 0 <= int(lo) <= int(hi) < _GRID:
                raise ValueError(
                    f"{name} must be (first, last) with 0 <= first <= last < {_GRID}, got {(lo, hi)!r}."
                )
        self.noisy = bool(noisy)
        self.alien_keep_prob = float(alien_keep_prob)
        self.enemy_bullet_keep_prob = float(enemy_bullet_keep_prob)
        block = np.zeros((_GRID, _GRID), bool)
        block[
            alien_noise_rows[0] : alien_noise_rows[1] + 1, alien_noise_columns[0] : alien_noise_columns[1] + 1
        ] = True
        self._noise_block = block
        self.sticky_action_prob = float(sticky_action_prob)
        self.difficulty_ramping = bool(difficulty_ramping)
        self.minimal_action_set = bool(minimal_action_set)
        self._noise_rng = np.random.default_rng(seed)
        from minatar.environments.space_invaders import Env as _SpaceInvaders

        actions = len(_SpaceInvaders(ramping=True).minimal_action_set()) if minimal_action_set else 6
        super().__init__(
            actions,
            _GRID * _GRID * 3,
            _GRID * _GRID * len(SPACE_INVADERS_CHANNELS),
            num_envs=num_envs,
            max_episode_steps=max_episode_steps,
            seed=seed,
            device=device,
        )
        self.episode_limit = self.max_episode_steps

    def _set_seed(self, seed: int | None) -> None:
        super()._set_seed(seed)
        if seed is not None:
            self._noise_rng = np.random.default_rng(int(seed))

    def _make_env(self, index: int) -> Any:
        from minatar.gym import BaseEnv

        return BaseEnv(
            "space_invaders",
            use_minimal_action_set=self.minimal_action_set,
            sticky_action_prob=self.sticky_action_prob,
            difficulty_ramping=self.difficulty_ramping,
        )

    def masks(self) -> tuple[np.ndarray, np.ndarray] | tuple[None, None]:
        """A draw of ``(alien_mask, enemy_bullet_mask)`` ``[10, 10]``; ``(None, None)`` if not noisy."""
        if not self.noisy:
            return None, None
        alien = ~self._noise_block | (self._noise_rng.random((_GRID, _GRID)) < self.alien_keep_prob)
        bullet = self._noise_rng.random((_GRID, _GRID)) < self.enemy_bullet_keep_prob
        return alien, bullet

    def _features(self, env: Any, observation: Any) -> tuple[np.ndarray, np.ndarray]:
        state = np.asarray(observation, dtype=bool)
        alien_mask, bullet_mask = self.masks()
        frame = space_invaders_observation(state, alien_mask=alien_mask, enemy_bullet_mask=bullet_mask)
        return frame.reshape(-1), state.astype(np.float32).reshape(-1)

    def __repr__(self) -> str:
        return (
            f"POMinAtarEnv(num_envs={self.num_envs}, noisy={self.noisy}, "
            f"max_episode_steps={self.max_episode_steps})"
        )
