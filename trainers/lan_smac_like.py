"""LAN and the IQL / VDN / QMIX / IQL (no fog) baselines on MicroBattle (SMAC-like) or Checkers.

Run from anywhere (runs go to ``runs/lan_smac_like/<timestamp>/`` under the working directory)::

    python trainers/lan_smac_like.py                        # LAN on MicroBattle 3m, < 15 min on 2 CPU cores
    python trainers/lan_smac_like.py preset=paper env.map=5m_vs_6m algorithm=qmix seed=3 logger=wandb
    python trainers/lan_smac_like.py env=checkers algorithm=vdn
    python trainers/lan_smac_like.py <the run's overrides> resume=runs/lan_smac_like/<timestamp>

The protocol is PyMARL's (thesis Table 3.2): a TorchRL ``Collector`` steps ``env.num_envs``
battles with an ε-greedy policy over the legal actions; an
:class:`~torchrl_statebelief.experiment.episodes.EpisodeAssembler` turns its batches into whole
episodes, kept padded in an episode replay buffer; every collected episode buys
``optim.updates_per_episode`` gradient updates on 32-episode batches, the recurrent networks
unrolled from a zero hidden state; a hard target copy every ``optim.target_update_interval``
updates; greedy evaluation on ``eval.episodes`` episodes every ``eval.every`` frames.

Resuming restores the networks, targets, optimizer, replay buffer, ε, counters, logger and RNGs;
the episodes that were running when the checkpoint was written are dropped and the battles start
afresh (a collector's in-flight env state is not checkpointed). A run ends with ``summary.json`` (what the last line
prints); a resume whose frame budget or time limit is already spent returns that summary and changes nothing.
A resume takes the overrides the run was started with: one that would change any setting but the budget, time limit,
threads, device, logging or checkpoint cadence is refused before anything is built (see
:mod:`torchrl_statebelief.experiment.resume`).
"""

from __future__ import annotations

import ctypes
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import hydra
import torch
from omegaconf import DictConfig, OmegaConf
from torchrl.collectors import Collector
from torchrl.envs import Compose, InitTracker, TransformedEnv
from torchrl.objectives import HardUpdate

from torchrl_statebelief import keys
from torchrl_statebelief.experiment import (
    CHECKPOINT_FILENAME,
    checked_resume_path,
    make_logger,
    plot_learning_curves,
    progress_bar,
    restore_run,
    run_directory,
    save_checkpoint,
    save_run_config,
    seed_everything,
    write_run_summary,
)
from torchrl_statebelief.experiment.episodes import (
    EpisodeAssembler,
    EpisodeLayout,
    EpisodeReplayBuffer,
    episode_statistics,
)
from torchrl_statebelief.experiment.evaluation import evaluate_greedy
from torchrl_statebelief.modules.lan import CentralizedValue, LocalAdvantageNetwork, make_greedy_policy
from torchrl_statebelief.modules.multi_agent_gru import AGENT_HIDDEN
from torchrl_statebelief.objectives.lan import LANLoss
from torchrl_statebelief.objectives.value_decomposition import ValueDecompositionLoss, make_mixer

CONFIG_DIR = Path(__file__).resolve().parents[1] / "configs"
if not OmegaConf.has_resolver("lan_config_dir"):
    OmegaConf.register_new_resolver("lan_config_dir", lambda: str(CONFIG_DIR / "lan"))

ALGORITHMS = ("lan", "iql", "vdn", "qmix", "iql_no_fog")
ENVS = ("microbattle", "checkers")
AGENT_ACTION_VALUE = (keys.AGENTS, "action_value")


def reuse_freed_memory() -> bool:
    """Lets glibc keep freed memory for reuse instead of unmapping it at every free (Linux only).

    PyTorch on CPU allocates and frees the same multi-megabyte buffers at every update; by default
    glibc serves them with fresh ``mmap`` calls whose pages fault in again each time. Raising the
    mmap and trim thresholds makes a LAN update on 5m_vs_6m-sized batches ~15-20% faster
    (``bench/lan_speed.py``). Returns whether the setting took effect.
    """
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL("libc.so.6")
    except OSError:
        return False
    m_trim_threshold, m_mmap_threshold = -1, -3
    return bool(libc.mallopt(m_mmap_threshold, 256 << 20)) and bool(libc.mallopt(m_trim_threshold, 1 << 30))


@dataclass(frozen=True)
class EnvInfo:
    """Sizes the networks need, read from the env."""

    n_agents: int
    n_actions: int
    observation_size: int
    state_size: int
    episode_limit: int
    has_battles: bool


def make_base_env(cfg: DictConfig, *, num_envs: int, seed: int):
    """The untransformed env of ``cfg.env`` with ``num_envs`` battles / boards."""
    name = cfg.env.name
    if name == "microbattle":
        from torchrl_statebelief.envs.microbattle import MicroBattleEnv

        enemy_ai = cfg.env.get("enemy_ai")
        return MicroBattleEnv(
            cfg.env.map,
            num_envs=num_envs,
            seed=seed,
            state_last_action=bool(cfg.env.get("state_last_action", True)),
            timeout_is_truncation=bool(cfg.env.get("timeout_is_truncation", False)),
            **({} if enemy_ai is None else {"enemy_ai": str(enemy_ai)}),
        )
    if name == "checkers":
        from torchrl_statebelief.envs import CheckersEnv

        return CheckersEnv(num_envs=num_envs, seed=seed, max_steps=int(cfg.env.get("max_steps", 100)))
    raise ValueError(f"env.name={name!r}: choose one of {ENVS} (env=microbattle | env=checkers).")


def env_info(env) -> EnvInfo:
    """Agent count, action count, observation / state sizes and episode limit of an env."""
    action = env.full_action_spec[keys.AGENT_ACTION]
    obs = env.full_observation_spec[keys.AGENT_OBSERVATION]
    limit = getattr(env, "episode_limit", None) or getattr(env, "max_steps")
    return EnvInfo(
        n_agents=int(obs.shape[-2]),
        n_actions=int(action.space.n),
        observation_size=int(obs.shape[-1]),
        state_size=int(env.full_observation_spec[keys.STATE].shape[-1]),
        episode_limit=int(limit),
        has_battles=keys.BATTLE_WON in env.full_observation_spec.keys(),
    )


def transformed(base, network: LocalAdvantageNetwork) -> TransformedEnv:
    """``InitTracker`` (resets the GRU) + the primer of the carried hidden state and previous action."""
    return TransformedEnv(base, Compose(InitTracker(), network.make_tensordict_primer()))


def make_agent_network(cfg: DictConfig, info: EnvInfo) -> LocalAdvantageNetwork:
    """The per-agent recurrent network: LAN's advantages, or the baselines' Q-values."""
    if cfg.algorithm not in ALGORITHMS:
        raise ValueError(f"algorithm={cfg.algorithm!r}: choose one of {ALGORITHMS}.")
    return LocalAdvantageNetwork(
        info.observation_size,
        info.n_actions,
        info.n_agents,
        hidden_size=int(cfg.model.hidden_size),
        share_params=bool(cfg.model.share_params),
        state_size=info.state_size if cfg.algorithm == "iql_no_fog" else None,
        out_key=keys.AGENT_ADVANTAGE if cfg.algorithm == "lan" else AGENT_ACTION_VALUE,
    )


def make_loss(cfg: DictConfig, agent: LocalAdvantageNetwork, info: EnvInfo):
    """The loss of ``cfg.algorithm`` around ``agent`` (and LAN's value / the mixer)."""
    if cfg.algorithm == "lan":
        value = CentralizedValue(
            agent.hidden_size,
            info.observation_size,
            info.n_actions,
            info.n_agents,
            info.state_size,
            hidden_size=int(cfg.model.value_hidden_size),
        )
        loss = LANLoss(
            agent,
            value,
            double_q=bool(cfg.loss.double_q),
            mean_advantage=bool(cfg.loss.mean_advantage),
            detach_agent_features=bool(cfg.loss.detach_agent_features),
            loss_function=cfg.loss.loss_function,
        )
    else:
        kind = {"iql": "iql", "iql_no_fog": "iql", "vdn": "vdn", "qmix": "qmix"}[cfg.algorithm]
        mixer = make_mixer(kind, info.n_agents, info.state_size, mixing_embed_dim=int(cfg.model.mixing_embed_dim))
        loss = ValueDecompositionLoss(
            agent, mixer, double_q=bool(cfg.loss.double_q), loss_function=cfg.loss.loss_function
        )
    loss.make_value_estimator(gamma=float(cfg.loss.gamma))
    return loss


class _Metrics:
    """Averages training metrics between two log rows."""

    def __init__(self) -> None:
        self.sums: dict[str, float] = {}
        self.counts: dict[str, int] = {}

    def add(self, name: str, value: float, count: int = 1) -> None:
        self.sums[name] = self.sums.get(name, 0.0) + float(value) * count
        self.counts[name] = self.counts.get(name, 0) + count

    def pop(self) -> dict[str, float]:
        out = {name: self.sums[name] / self.counts[name] for name in self.sums if self.counts[name]}
        self.sums, self.counts = {}, {}
        return out


def train(cfg: DictConfig, run_dir: Path | None = None) -> dict[str, Any]:
    """Trains ``cfg.algorithm`` and returns the final summary (also printed).

    Args:
        cfg: the composed ``lan_smac_like`` config.
        run_dir: the run directory; defaults to Hydra's (or a fresh ``runs/lan_smac_like/<stamp>``).
    """
    torch.set_num_threads(int(cfg.num_threads))
    if cfg.get("reuse_freed_memory", True):
        reuse_freed_memory()
    run_dir = Path(run_dir) if run_dir is not None else run_directory("lan_smac_like")
    checkpoint_path = checked_resume_path(cfg)
    seed_everything(int(cfg.seed))

    base = make_base_env(cfg, num_envs=int(cfg.env.num_envs), seed=int(cfg.seed))
    info = env_info(base)
    agent = make_agent_network(cfg, info)
    loss = make_loss(cfg, agent, info)
    env = transformed(base, agent)
    value_key = keys.AGENT_ADVANTAGE if cfg.algorithm == "lan" else AGENT_ACTION_VALUE
    policy, egreedy = make_greedy_policy(
        agent,
        env.full_action_spec,
        n_actions=info.n_actions,
        value_key=value_key,
        eps_init=float(cfg.exploration.eps_init),
        eps_end=float(cfg.exploration.eps_end),
        annealing_num_steps=int(cfg.exploration.annealing_frames),
    )
    eval_env = transformed(
        make_base_env(cfg, num_envs=int(cfg.eval.num_envs), seed=int(cfg.seed) + 10_000), agent
    )
    layout = EpisodeLayout.from_env(env, max_steps=info.episode_limit, exclude=[AGENT_HIDDEN])
    assembler = EpisodeAssembler(layout, num_envs=int(cfg.env.num_envs))
    buffer = EpisodeReplayBuffer(layout, int(cfg.buffer.capacity), batch_size=int(cfg.buffer.batch_size))
    optim = torch.optim.Adam(loss.parameters(), lr=float(cfg.optim.lr))
    updater = HardUpdate(loss, value_network_update_interval=int(cfg.optim.target_update_interval))
    params = [p for group in optim.param_groups for p in group["params"]]

    counters = {"frames": 0, "updates": 0, "episodes": 0, "credit": 0.0, "next_eval": 0, "next_log": 0,
                "next_checkpoint": int(cfg.checkpoint_every), "elapsed": 0.0, "starts": 0}
    logger_state = None
    if checkpoint_path is not None:
        logger_state, spent = restore_run(cfg, checkpoint_path, counters, loss=loss, optim=optim, buffer=buffer,
                                          egreedy=egreedy)
        run_dir = checkpoint_path.parent
        if spent is not None:
            print(f"RUN_DIR={run_dir}")
            return spent
        # the battles restart: fresh envs, seeded apart from the first start
        seed = int(cfg.seed) + 7919 * counters["starts"]
        base = make_base_env(cfg, num_envs=int(cfg.env.num_envs), seed=seed)
        env = transformed(base, agent)
    else:
        save_run_config(cfg, run_dir)
    logger = make_logger(cfg, log_dir=run_dir, state=logger_state)
    total = int(cfg.collector.total_frames)
    crash_at = cfg.get("crash_at_frames")

    collector = Collector(
        env,
        policy,
        frames_per_batch=int(cfg.collector.frames_per_batch),
        total_frames=-1,
    )
    metrics = _Metrics()
    last_eval: dict[str, float] = {}
    desc = f"{cfg.algorithm} {cfg.env.name}" + (f" {cfg.env.map}" if cfg.env.name == "microbattle" else "")
    segment_start = time.perf_counter()

    def elapsed() -> float:
        return counters["elapsed"] + time.perf_counter() - segment_start

    def evaluate() -> None:
        nonlocal last_eval
        last_eval = evaluate_greedy(eval_env, policy, num_episodes=int(cfg.eval.episodes))
        logger.log_metrics({f"eval/{name}": value for name, value in last_eval.items()}, step=counters["frames"])
        counters["next_eval"] = counters["frames"] + int(cfg.eval.every)

    def checkpoint() -> None:
        save_checkpoint(run_dir / CHECKPOINT_FILENAME, loss=loss, optim=optim, buffer=buffer, egreedy=egreedy,
                        counters={**counters, "elapsed": elapsed()}, logger=logger)

    updates_per_episode = float(cfg.optim.updates_per_episode)
    time_limit = cfg.get("time_limit_minutes")
    stopped_early = False
    with progress_bar(total, initial=min(counters["frames"], total), desc=desc, unit="frames") as bar:
        if counters["frames"] >= counters["next_eval"] and counters["frames"] < total:
            evaluate()
        for batch in collector:
            if counters["frames"] >= total:
                break
            frames = batch.numel()
            counters["frames"] += frames
            bar.update(min(frames, total - bar.n))
            egreedy.step(frames)
            episodes = assembler.extend(batch)
            if episodes is not None:
                buffer.extend(episodes)
                stats = episode_statistics(episodes)
                n = episodes.shape[0]
                counters["episodes"] += n
                metrics.add("train/episode_return", stats["return"].mean().item(), n)
                metrics.add("train/episode_length", stats["length"].float().mean().item(), n)
                if "won" in stats:
                    metrics.add("train/win_rate", stats["won"].float().mean().item(), n)
                if len(buffer) >= buffer.batch_size:
                    counters["credit"] += n * updates_per_episode
            while counters["credit"] >= 1.0:
                counters["credit"] -= 1.0
                out = loss(buffer.sample())
                optim.zero_grad(set_to_none=True)
                out["loss_td"].backward()
                grad_norm = torch.nn.utils.clip_grad_norm_(params, float(cfg.optim.max_grad_norm))
                optim.step()
                updater.step()
                counters["updates"] += 1
                for name, value in out.items():
                    metrics.add(f"train/{name}", value.item())
                metrics.add("train/grad_norm", float(grad_norm))
            if counters["frames"] >= counters["next_log"]:
                row = metrics.pop()
                row.update({"train/epsilon": float(egreedy.eps), "train/updates": counters["updates"],
                            "train/episodes": counters["episodes"], "time/elapsed_s": elapsed(),
                            "time/frames_per_s": counters["frames"] / max(elapsed(), 1e-9)})
                logger.log_metrics(row, step=counters["frames"])
                counters["next_log"] = counters["frames"] + int(cfg.log_every)
            if counters["frames"] >= counters["next_eval"]:
                evaluate()
                if "win_rate" in last_eval:
                    bar.set_postfix(win=f"{last_eval['win_rate']:.2f}", ret=f"{last_eval['return']:.1f}")
                else:
                    bar.set_postfix(ret=f"{last_eval['return']:.2f}")
            if counters["frames"] >= counters["next_checkpoint"]:
                checkpoint()
                counters["next_checkpoint"] = counters["frames"] + int(cfg.checkpoint_every)
                if crash_at is not None and counters["frames"] >= int(crash_at):
                    collector.shutdown()
                    os._exit(3)  # testing hook: a crash right after a checkpoint
            if time_limit is not None and elapsed() > 60.0 * float(time_limit):
                stopped_early = True
                break
    collector.shutdown()
    evaluate()
    checkpoint()
    torch.save(loss.state_dict(), run_dir / "final_model.pt")
    curves = ["eval/win_rate", "eval/return", "train/loss_td"] if info.has_battles else ["eval/return", "train/loss_td"]
    try:
        plot_learning_curves(run_dir / "logs", curves, run_dir / "learning_curves.png",
                             title=f"{cfg.algorithm} on {desc.split(' ', 1)[1]} (seed {cfg.seed})")
    except KeyError as error:  # e.g. a run too short for a single update
        print(f"learning curves skipped: {error}", file=sys.stderr)
    logger.shutdown()
    summary = {
        "algorithm": cfg.algorithm,
        "env": cfg.env.name,
        "map": cfg.env.get("map"),
        "seed": int(cfg.seed),
        "frames": counters["frames"],
        "updates": counters["updates"],
        "episodes": counters["episodes"],
        "elapsed_s": round(elapsed(), 1),
        "stopped_early": stopped_early,
        **{f"final_{name}": value for name, value in last_eval.items()},
        "run_dir": str(run_dir),
    }
    write_run_summary(run_dir, summary)
    print("SUMMARY " + " ".join(f"{name}={value}" for name, value in summary.items()))
    print(f"RUN_DIR={run_dir}")
    return summary


@hydra.main(config_path="../configs", config_name="lan_smac_like", version_base="1.3")
def main(cfg: DictConfig) -> None:
    train(cfg, run_directory())


if __name__ == "__main__":
    main()
