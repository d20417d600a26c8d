"""POPGym envs as batched TorchRL envs with the privileged Markov state (extra ``popgym``).

:class:`POPGymEnv` wraps ``num_envs`` copies of a POPGym env (popgym 1.0.7, ``pip install
"torchrl_statebelief[popgym]"``) in a :class:`~torchrl_statebelief.envs.privileged_gym.PrivilegedGymEnv`:
``"observation"`` is what the agent sees, ``"state"`` what the env's ``get_state()`` returns (the
same data as popgym's ``Markovian(FULL_AND_PARTIAL)`` wrapper), both flattened to float32 features
by :func:`~torchrl_statebelief.envs.privileged_gym.space_features` (``Discrete`` one-hot, ``Box``
as is, ``Tuple`` concatenated).

========================================  ==========================================================
name (:func:`available_popgym_envs`)      what it is
========================================  ==========================================================
``RepeatPrevious``                        ``RepeatPrevious(num_decks=2, k=8)`` (thesis §5.5): observation
                                          one-hot suit (4), action = the suit shown 8 cards ago; state =
                                          the last 8 suits one-hot (32; before 8 cards are dealt the
                                          missing ones read as suit 0) + the fraction of each suit not
                                          yet dealt (4); 103 steps, return in [-1, 1]
``PositionOnlyCartPoleEasy``              the StatelessCartPole of the thesis: observation (x, θ), state
                                          (x, ẋ, θ, θ̇), 2 actions, 200 steps, return in [0, 1]
``NoisyPositionOnlyCartPoleEasy``         the same with Gaussian noise σ = 0.1 on the observation
any class of ``popgym.envs``              built with its default arguments (e.g. ``RepeatFirstEasy``)
========================================  ==========================================================

:func:`register_popgym_env` adds a name (a factory with no arguments).

Examples:
    >>> available_popgym_envs()[:3]
    ('NoisyPositionOnlyCartPoleEasy', 'PositionOnlyCartPoleEasy', 'RepeatPrevious')
    >>> env = POPGymEnv("RepeatPrevious", num_envs=2, seed=0)   # doctest: +SKIP
    >>> env.reset()["state"].shape                              # doctest: +SKIP
    torch.Size([2, 36])
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from torchrl_statebelief.envs.privileged_gym import PrivilegedGymEnv, space_features, space_size

__all__ = ["POPGymEnv", "available_popgym_envs", "import_popgym", "register_popgym_env"]


def import_popgym() -> Any:
    """``import popgym.envs``, or an ImportError that says how to install it."""
    try:
        import popgym.envs
    except ImportError as error:
        raise ImportError(
            'POPGymEnv needs the popgym package: pip install "torchrl_statebelief[popgym]" '
            "(or pip install popgym)."
        ) from error
    import popgym

    return popgym


def _repeat_previous() -> Any:
    from popgym.envs.repeat_previous import RepeatPrevious

    return RepeatPrevious(num_decks=2, k=8)


def _position_only_cartpole_easy() -> Any:
    from popgym.envs.position_only_cartpole import PositionOnlyCartPoleEasy

    return PositionOnlyCartPoleEasy()


def _noisy_position_only_cartpole_easy() -> Any:
    from popgym.envs.noisy_position_only_cartpole import NoisyPositionOnlyCartPoleEasy

    return NoisyPositionOnlyCartPoleEasy()


_REGISTRY: dict[str, Callable[[], Any]] = {
    "RepeatPrevious": _repeat_previous,
    "PositionOnlyCartPoleEasy": _position_only_cartpole_easy,
    "NoisyPositionOnlyCartPoleEasy": _noisy_position_only_cartpole_easy,
}


def available_popgym_envs() -> tuple[str, ...]:
    """The registered names (sorted); any class name of ``popgym.envs`` works as well."""
    return tuple(sorted(_REGISTRY))


def register_popgym_env(name: str, factory: Callable[[], Any], *, overwrite: bool = False) -> None:
    """Registers ``factory`` (no arguments → a POPGym env instance) under ``name``.

    Raises:
        ValueError: ``name`` is taken and ``overwrite`` is false.

    Examples:
        >>> def repeat_previous_1x4():
        ...     from popgym.envs.repeat_previous import RepeatPrevious
        ...     return RepeatPrevious(num_decks=1, k=4)
        >>> register_popgym_env("RepeatPrevious1x4", repeat_previous_1x4)
        >>> "RepeatPrevious1x4" in available_popgym_envs()
        True
    """
    if name in _REGISTRY and not overwrite:
        raise ValueError(f"POPGym env {name!r} is already registered; pass overwrite=True to replace it.")
    _REGISTRY[name] = factory


def _factory(name: str) -> Callable[[], Any]:
    if name in _REGISTRY:
        import_popgym()
        return _REGISTRY[name]
    popgym = import_popgym()
    cls = getattr(popgym.envs, name, None)
    from popgym.core.env import POPGymEnv as _Base

    if isinstance(cls, type) and issubclass(cls, _Base):
        return cls
    raise ValueError(
        f"Unknown POPGym env {name!r}: choose one of {list(available_popgym_envs())}, a class name of "
        "popgym.envs (e.g. 'RepeatFirstEasy'), or register one with register_popgym_env(name, factory)."
    )


class POPGymEnv(PrivilegedGymEnv):
    """``num_envs`` copies of a POPGym env with ``"observation"`` and the privileged ``"state"``.

    Args:
        name: a name of :func:`available_popgym_envs` or a class name of ``popgym.envs``.

    Keyword Args:
        num_envs: copies stepped together. Defaults to 1.
        max_episode_steps: an extra time limit (``None``: the env's own). Defaults to ``None``.
        seed: seed of the first reset (copy ``i`` gets ``seed + i``). Defaults to ``None`` (random).
        device: tensor device. Defaults to CPU.

    Raises:
        ImportError: popgym is not installed (the message says how to install it).
        ValueError: an unknown ``name``, or an env whose action space is not ``Discrete``.

    Examples:
        >>> env = POPGymEnv("PositionOnlyCartPoleEasy", num_envs=2, seed=0)   # doctest: +SKIP
        >>> td = env.rollout(3)                                                # doctest: +SKIP
        >>> td["observation"].shape, td["state"].shape                         # doctest: +SKIP
        (torch.Size([2, 3, 2]), torch.Size([2, 3, 4]))
    """

    def __init__(
        self,
        name: str,
        *,
        num_envs: int = 1,
        max_episode_steps: int | None = None,
        seed: int | None = None,
        device: torch.device | str = "cpu",
    ) -> None:
        from gymnasium import spaces

        factory = _factory(name)
        probe = factory()
        if not isinstance(probe.action_space, spaces.Discrete):
            raise ValueError(
                f"POPGym env {name!r} has action space {probe.action_space}; only Discrete is supported."
            )
        self.name = name
        self._factory_fn = factory
        self._observation_space = probe.observation_space
        self._state_space = probe.state_space
        self.episode_limit = getattr(probe, "max_episode_length", None)
        super().__init__(
            int(probe.action_space.n),
            space_size(probe.observation_space),
            space_size(probe.state_space),
            num_envs=num_envs,
            max_episode_steps=max_episode_steps,
            seed=seed,
            device=device,
        )

    def _make_env(self, index: int) -> Any:
        return self._factory_fn()

    def _features(self, env: Any, observation: Any) -> tuple[np.ndarray, np.ndarray]:
        return space_features(self._observation_space, observation), space_features(
            self._state_space, env.get_state()
        )

    def __repr__(self) -> str:
        return (
            f"POPGymEnv({self.name!r}, num_envs={self.num_envs}, observation_dim={self.observation_dim}, "
            f"state_dim={self.state_dim}, num_actions={self.num_actions})"
        )
