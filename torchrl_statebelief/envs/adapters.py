"""Thin factories for the reference multi-agent benchmarks, through TorchRL's own wrappers.

The library's own :class:`~torchrl_statebelief.envs.POSpreadEnv` and
:class:`~torchrl_statebelief.envs.MicroBattleEnv` run anywhere; these two helpers build the
original benchmarks they stand in for, when their packages are installed, so that a result
can be checked against the real thing:

* :func:`make_mpe2_spread` — MPE's ``simple_spread_v3`` from the ``mpe2`` package (MPE left
  PettingZoo in 1.26), wrapped by TorchRL's
  :class:`~torchrl.envs.libs.pettingzoo.PettingZooWrapper` with ``return_state=True``.
  Install: ``pip install -e ".[mpe]"``.
* :func:`make_smacv2` — TorchRL's :class:`~torchrl.envs.libs.smacv2.SMACv2Env` (SMAC maps and
  SMACv2's procedurally generated ones). Needs the ``smacv2`` package (not on PyPI:
  ``pip install git+https://github.com/oxwhirl/smacv2.git``) **and** the StarCraft II binary
  (``SC2PATH``).

Their packages are imported inside the functions, never when this module is imported; a
missing one raises an :class:`ImportError` that says what to install.

Key differences with the library's own envs: both wrappers put the observations under the
``"agents"`` group with ``"state"`` at the root, as the key table asks, but
``PettingZooWrapper`` writes **per-agent** rewards and dones (``("agents", "reward")``
``[*B, N, 1]``, MPE's ``local_ratio`` mix of the global and the collision reward) next to
root dones, while ``SMACv2Env`` writes a root team reward like the library's envs.
"""

from __future__ import annotations

import importlib
import os
import sys
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING, Any

import torch

from torchrl_statebelief import keys

if TYPE_CHECKING:
    from torchrl.envs.libs.pettingzoo import PettingZooWrapper
    from torchrl.envs.libs.smacv2 import SMACv2Env

__all__ = ["make_mpe2_spread", "make_smacv2"]

MPE_INSTALL_HINT = 'pip install -e ".[mpe]"'
SMACV2_INSTALL_HINT = "pip install git+https://github.com/oxwhirl/smacv2.git"

# where pysc2 (which smacv2 runs on) looks for StarCraft II when SC2PATH is not set
_SC2_DEFAULT_PATHS = {
    "linux": "~/StarCraftII",
    "darwin": "/Applications/StarCraft II",
    "win32": "C:/Program Files (x86)/StarCraft II",
}


def make_mpe2_spread(
    *,
    n_agents: int = 3,
    max_cycles: int = 25,
    local_ratio: float = 0.5,
    continuous_actions: bool = False,
    categorical_actions: bool = True,
    device: torch.device | str = "cpu",
    seed: int | None = None,
    **scenario_kwargs: Any,
) -> PettingZooWrapper:
    """MPE's Simple Spread (``mpe2``) as a TorchRL env with the global ``"state"``.

    The newest scenario version ``mpe2`` ships is used: ``simple_spread_v4`` (``mpe2`` ≥ 1.2; success on the
    final cycle ends the episode as a termination, not a truncation), else ``simple_spread_v3``.

    Keyword Args:
        n_agents: ``N``, the number of agents and landmarks. Defaults to 3.
        max_cycles: the episode length. Defaults to 25.
        local_ratio: MPE's weight of the local (collision) reward against the global
            (coverage) reward in each agent's reward. Defaults to 0.5.
        continuous_actions: MPE's continuous action space instead of ``Discrete(5)``.
        categorical_actions: discrete actions as indices (``True``) or one-hot vectors.
        device: the device of the tensordicts.
        seed: seeds the PettingZoo env (at the wrapper's first reset).
        **scenario_kwargs: passed to ``simple_spread_v3.parallel_env`` (e.g.
            ``num_agent_neighbors``, ``num_landmark_neighbors`` in recent ``mpe2``).

    Returns:
        a :class:`~torchrl.envs.libs.pettingzoo.PettingZooWrapper` with every agent in one
        ``"agents"`` group (``("agents", "observation")`` ``[N, 6N]``, ``("agents", "action")``,
        per-agent ``("agents", "reward")``) and the root ``"state"`` (the agents' observations
        concatenated, ``6N²``), batch size ``[]``.

    Raises:
        ImportError: ``mpe2`` is not installed; the message says ``pip install -e ".[mpe]"``.

    Examples:
        >>> try:
        ...     env = make_mpe2_spread(n_agents=3, seed=0)
        ... except ImportError as error:
        ...     assert '.[mpe]' in str(error)
        ... else:
        ...     assert env.reset()["state"].shape == (54,)
    """
    try:
        import mpe2
    except ImportError as error:
        raise ImportError(
            "make_mpe2_spread needs the `mpe2` package (MPE left PettingZoo in 1.26); install the "
            f"library's MPE extra: {MPE_INSTALL_HINT} (or `pip install mpe2`)."
        ) from error
    from torchrl.envs.libs.pettingzoo import PettingZooWrapper

    simple_spread = _newest_module(mpe2, ("simple_spread_v4", "simple_spread_v3"))
    parallel = simple_spread.parallel_env(
        N=n_agents,
        local_ratio=local_ratio,
        max_cycles=max_cycles,
        continuous_actions=continuous_actions,
        **scenario_kwargs,
    )
    env = PettingZooWrapper(
        parallel,
        return_state=True,
        group_map={keys.AGENTS: list(parallel.possible_agents)},
        categorical_actions=categorical_actions,
        seed=seed,
        device=device,
    )
    return env


def _newest_module(package: ModuleType, names: tuple[str, ...]) -> ModuleType:
    """The first of ``package``'s submodules ``names`` it has (a missing dependency inside one raises)."""
    for name in names:
        if hasattr(package, name):
            return getattr(package, name)
        try:
            return importlib.import_module(f"{package.__name__}.{name}")
        except ModuleNotFoundError as error:
            if error.name not in (package.__name__, f"{package.__name__}.{name}"):
                raise
    raise ImportError(
        f"{package.__name__} {getattr(package, '__version__', '')} has none of {list(names)}; "
        f"install a release that does: {MPE_INSTALL_HINT}."
    )


def _sc2_path() -> Path:
    if "SC2PATH" in os.environ:
        return Path(os.environ["SC2PATH"]).expanduser()
    default = _SC2_DEFAULT_PATHS.get(sys.platform, _SC2_DEFAULT_PATHS["linux"])
    return Path(default).expanduser()


def make_smacv2(
    map_name: str,
    *,
    capability_config: dict | None = None,
    categorical_actions: bool = True,
    seed: int | None = None,
    device: torch.device | str = "cpu",
    **kwargs: Any,
) -> SMACv2Env:
    """A SMAC / SMACv2 map as TorchRL's :class:`~torchrl.envs.libs.smacv2.SMACv2Env`.

    Args:
        map_name: a SMAC map (``"corridor"``, ``"3s5z_vs_3s6z"``, ...) or a SMACv2 one
            (``"10gen_terran"``, ...).

    Keyword Args:
        capability_config: SMACv2's unit and start-position distributions (``None`` for the
            fixed SMAC maps).
        categorical_actions: actions as indices (``True``) or one-hot vectors.
        seed: the StarCraft II seed.
        device: the device of the tensordicts.
        **kwargs: passed to ``smacv2.env.StarCraft2Env`` (e.g. ``difficulty="7"``).

    Returns:
        a :class:`~torchrl.envs.libs.smacv2.SMACv2Env`: ``("agents", "observation")``,
        ``("agents", "action_mask")``, root ``"state"``, root team ``"reward"`` and dones.

    Raises:
        ImportError: ``smacv2`` is not installed (the message says how to install it and that
            the StarCraft II binary is needed too).
        FileNotFoundError: no StarCraft II installation where ``SC2PATH`` (or pysc2's default
            path) points.

    Building a map launches StarCraft II (``env = make_smacv2("corridor")``), so the example
    only shows the error of a machine without ``smacv2``.

    Examples:
        >>> import importlib.util
        >>> if importlib.util.find_spec("smacv2") is None:
        ...     try:
        ...         make_smacv2("corridor")
        ...     except ImportError as error:
        ...         assert "StarCraft II" in str(error)
    """
    try:
        import smacv2  # noqa: F401
    except ImportError as error:
        raise ImportError(
            f"make_smacv2 needs the `smacv2` package ({SMACV2_INSTALL_HINT}; it has no PyPI release) "
            "and the StarCraft II binary (set SC2PATH to its folder)."
        ) from error
    path = _sc2_path()
    if not path.exists():
        raise FileNotFoundError(
            f"make_smacv2: no StarCraft II installation at {path}. Install the StarCraft II binary "
            "(Linux: the Blizzard headless build, with the SMAC maps in its Maps/ folder) and set SC2PATH."
        )
    from torchrl.envs.libs.smacv2 import SMACv2Env

    return SMACv2Env(
        map_name=map_name,
        capability_config=capability_config,
        categorical_actions=categorical_actions,
        seed=seed,
        device=device,
        **kwargs,
    )
