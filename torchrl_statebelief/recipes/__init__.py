"""The training recipes behind ``trainers/*.py``, importable: LAN, WBU and the planners' evaluation.

Each recipe takes a composed Hydra config (``configs/<trainer>.yaml``) and runs it end to end; the
LAN and WBU recipes share :class:`~torchrl_statebelief.experiment.run_loop.RunLoop`. The configs live in
the repository's ``configs/`` (:data:`CONFIG_DIR`), not in the package: use the recipes from a clone
installed with ``pip install -e .``.

* :mod:`torchrl_statebelief.recipes.lan`: LAN and the IQL / VDN / QMIX / IQL (no fog) baselines
  (``trainers/lan_smac_like.py``).
* :mod:`torchrl_statebelief.recipes.wbu`: WBU and R-A2C (``trainers/wbu_popgym.py``).
* :mod:`torchrl_statebelief.recipes.planning`: AEMS-SR, AEMS and POMCP episodes
  (``trainers/plan_state_requests.py``).

Examples:
    >>> from hydra import compose, initialize_config_dir
    >>> from torchrl_statebelief.recipes import CONFIG_DIR
    >>> with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
    ...     cfg = compose("lan_smac_like", overrides=["preset=smoke"])
    >>> cfg.algorithm, cfg.env.map
    ('lan', '3m')
"""

from torchrl_statebelief.recipes._configs import CONFIG_DIR, register_config_resolvers

register_config_resolvers()

__all__ = ["CONFIG_DIR", "register_config_resolvers"]
