from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

# One BLAS thread, as the benches and trainers run: on a busy 2-core machine a threaded OpenBLAS solve of a
# 100 x 100 system can stall for tens of milliseconds (the planners' tests make thousands).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))


def run_script(script: Path, cwd: Path, *args: str, expect_rc: int = 0) -> subprocess.CompletedProcess:
    """``python <script> <args>`` in ``cwd`` (with ``CI`` set: no progress bars), its exit status checked."""
    result = subprocess.run(
        [sys.executable, str(script), *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        env={**os.environ, "CI": "true"},
        timeout=300,
    )
    assert result.returncode == expect_rc, result.stderr[-3000:]
    return result


def compose_config(config_name: str, *overrides: str, with_hydra: bool = False):
    """The Hydra config ``configs/<config_name>.yaml`` with ``overrides``, as the trainer would see it
    (``with_hydra``: with its ``hydra`` node, as a launched job's Hydra sees it)."""
    from hydra import compose, initialize_config_dir

    import torchrl_statebelief.recipes  # noqa: F401  (registers the configs' resolvers)

    with initialize_config_dir(
        config_dir=str(REPO_ROOT / "configs"), version_base="1.3", job_name=config_name
    ):
        return compose(config_name, overrides=list(overrides), return_hydra_config=with_hydra)


@pytest.fixture
def isolated_wandb(tmp_path, monkeypatch):
    """W&B with no credentials, no network and its config and cache inside ``tmp_path``."""
    for name in ("WANDB_API_KEY", "WANDB_MODE", "WANDB_DIR", "WANDB_BASE_URL", "WANDB_IDENTITY_TOKEN_FILE"):
        monkeypatch.delenv(name, raising=False)
    home = tmp_path / "home"
    home.mkdir()
    monkeypatch.setenv("HOME", str(home))
    monkeypatch.setenv("NETRC", str(home / ".netrc"))
    monkeypatch.setenv("WANDB_CONFIG_DIR", str(home / "wandb-config"))
    monkeypatch.setenv("WANDB_CACHE_DIR", str(home / "wandb-cache"))
    monkeypatch.setenv("WANDB_DATA_DIR", str(home / "wandb-data"))
    monkeypatch.setenv("WANDB_SILENT", "true")
    return home


def numbered_episodes(lengths, *, first: int = 0, max_steps: int = 5):
    """An ``EpisodeLayout`` and compact episodes of the given ``lengths``; episode ``j``'s observations are
    all ``first + j`` (which episode a sampled row is), its rewards 1."""
    import torch
    from tensordict import TensorDict

    from torchrl_statebelief.experiment.episodes import EpisodeLayout

    layout = EpisodeLayout(("obs",), ("action",), ("reward",), max_steps=max_steps)
    episodes = []
    for j, length in enumerate(lengths):
        value = float(first + j)
        steps = TensorDict(
            {
                "obs": torch.full((length,), value),
                "action": torch.zeros(length),
                "next": {"obs": torch.full((length,), value), "reward": torch.ones(length)},
            },
            [length],
        )
        episodes.append(layout.compact(steps))
    return layout, torch.stack(episodes)
