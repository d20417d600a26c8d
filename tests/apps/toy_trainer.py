"""A tiny Hydra trainer wired like the real ones, used by the tests of the experiment toolkit.

Run from the repository root with its test config directory::

    python tests/apps/toy_trainer.py --config-dir tests/apps/configs steps=20

Every random source a real trainer touches is used: torch's global RNG (noise, replay
sampling), NumPy's and Python's global RNGs, and an env-owned ``numpy.random.Generator``.
"""

from __future__ import annotations

import os
import random

import hydra
import numpy as np
import torch
from omegaconf import DictConfig
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, ReplayBuffer

from torchrl_statebelief.experiment import (
    CHECKPOINT_FILENAME,
    load_checkpoint,
    make_logger,
    progress_bar,
    resolve_resume_path,
    run_directory,
    save_checkpoint,
    seed_everything,
)


@hydra.main(config_path="../../configs", config_name="toy_trainer", version_base="1.3")
def main(cfg: DictConfig) -> None:
    run_dir = run_directory()
    seed_everything(cfg.seed)
    model = torch.nn.Sequential(torch.nn.Linear(4, 16), torch.nn.Tanh(), torch.nn.Linear(16, 1))
    optim = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    buffer = ReplayBuffer(storage=LazyTensorStorage(cfg.buffer_size), batch_size=cfg.batch_size)
    env_rng = np.random.default_rng(cfg.seed)

    step, logger_state = 0, None
    if cfg.resume:
        checkpoint_path = resolve_resume_path(cfg.resume)
        saved = load_checkpoint(checkpoint_path, model=model, optim=optim, buffer=buffer, env_rng=env_rng)
        step, logger_state = saved["step"], saved["logger"]
        run_dir = checkpoint_path.parent
    logger = make_logger(cfg, log_dir=run_dir, state=logger_state)

    with progress_bar(cfg.steps, initial=step, desc="toy") as bar:
        while step < cfg.steps:
            x = torch.from_numpy(env_rng.normal(size=(8, 4))).float()
            y = x.sum(-1, keepdim=True) + 0.1 * torch.randn(8, 1)
            if random.random() < 0.5:
                y = y + float(np.random.uniform())
            buffer.extend(TensorDict({"x": x, "y": y}, batch_size=[8]))
            batch = buffer.sample()
            loss = (model(batch["x"]) - batch["y"]).pow(2).mean()
            optim.zero_grad()
            loss.backward()
            optim.step()
            step += 1
            bar.update(1)
            logger.log_scalar("train/loss", loss.item(), step=step)
            if step % cfg.checkpoint_every == 0:
                save_checkpoint(
                    run_dir / CHECKPOINT_FILENAME,
                    model=model,
                    optim=optim,
                    buffer=buffer,
                    env_rng=env_rng,
                    step=step,
                    logger=logger,
                )
            if step == cfg.crash_at_step:
                os._exit(3)
    torch.save(model.state_dict(), run_dir / "final_model.pt")
    logger.shutdown()
    print(f"RUN_DIR={run_dir}")


if __name__ == "__main__":
    main()
