"""Where the recipes' Hydra configs live, and the resolvers their search paths use."""

from __future__ import annotations

from pathlib import Path

from omegaconf import OmegaConf

CONFIG_DIR = Path(__file__).resolve().parents[2] / "configs"
"""The repository's ``configs/`` (the trainers' ``config_path``)."""

GROUP_DIR_RESOLVERS = {"lan_config_dir": "lan", "wbu_config_dir": "wbu"}
"""``${<resolver>:}`` → ``configs/<group>``: a trainer config's ``hydra.searchpath`` entry, so that its groups
(``env``, ``preset``) are found wherever the trainer is launched from."""


def register_config_resolvers() -> None:
    """Registers the resolvers of :data:`GROUP_DIR_RESOLVERS` (once; importing the recipes does it)."""
    for resolver, group in GROUP_DIR_RESOLVERS.items():
        if not OmegaConf.has_resolver(resolver):
            OmegaConf.register_new_resolver(resolver, lambda group=group: str(CONFIG_DIR / group))
