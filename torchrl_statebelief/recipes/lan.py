"""LAN and the IQL / VDN / QMIX / QPLEX / IQL (no fog) baselines on MicroBattle, SMAX, Checkers and Spread.

The recipe of ``trainers/lan_smac_like.py``; :func:`train` runs a composed ``lan_smac_like`` config.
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
updates; greedy evaluation on ``eval.episodes`` episodes every ``eval.every`` frames. Logged:
``train/*`` (episode return, length and win rate, every loss output, the grad norm, ε, the counters),
``eval/*`` and ``time/*`` (elapsed seconds, frames/s, and ``time/collect_ms``, the collection time per batch,
which the shared :class:`~torchrl_statebelief.experiment.run_loop.RunLoop` measures for every recipe).

Resuming restores the networks, targets (and the target-copy counter), optimizer, replay buffer, ε,
counters, logger and RNGs, and on MicroBattle the collection in flight
(:class:`~torchrl_statebelief.experiment.run_loop.InFlight`: the battles, hidden states, the episodes
being assembled) and the evaluation env: a run killed anywhere and resumed from its last checkpoint
ends with the parameters of an uninterrupted run. Envs that cannot save their episodes (Checkers)
restart theirs on a resume. A run ends with ``summary.json``
(what the last line prints); a resume whose frame budget or time limit is already spent returns
that summary and changes nothing. A resume takes the overrides the run was started with: one that
would change any setting but the budget, time limit, threads, device, logging or checkpoint
cadence is refused before anything is built (see :mod:`torchrl_statebelief.experiment.resume`).
"""

from __future__ import annotations

import ctypes
import sys
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torchrl.envs import Compose, InitTracker, TransformedEnv
from torchrl.modules import EGreedyModule
from torchrl.objectives import HardUpdate
from torchrl.objectives.utils import ValueEstimators

from torchrl_statebelief import keys
from torchrl_statebelief.experiment import (
    REPLAY_DIR,
    checked_resume_path,
    make_logger,
    run_directory,
    seed_everything,
)
from torchrl_statebelief.experiment.collection import collector_workers
from torchrl_statebelief.experiment.collection import make_collector as make_run_collector
from torchrl_statebelief.experiment.episodes import (
    EpisodeAssembler,
    EpisodeLayout,
    EpisodeReplayBuffer,
    episode_statistics,
)
from torchrl_statebelief.experiment.evaluation import evaluate_greedy
from torchrl_statebelief.experiment.run_loop import (
    EnvState,
    InFlight,
    RunLoop,
    RunSchedule,
    ScalarMeans,
    finish_preempted_run,
    finish_run,
    initial_counters,
    plot_run_curves,
    restart_seed,
    start_or_resume,
)
from torchrl_statebelief.modules.lan import CentralizedValue, LocalAdvantageNetwork, make_greedy_policy
from torchrl_statebelief.modules.multi_agent_gru import AGENT_HIDDEN
from torchrl_statebelief.objectives.lan import LANLoss
from torchrl_statebelief.objectives.value_decomposition import ValueDecompositionLoss, make_mixer

POLICY_FILENAME = "policy.pt"
"""The weights-only export of a run: the agent network's ``state_dict``, all a decentralized policy needs
(``LocalAdvantageNetwork(...).load_state_dict(torch.load(path))``, then :func:`make_greedy_policy`)."""
ALGORITHMS = ("lan", "lan_mean", "iql", "vdn", "qmix", "qplex", "iql_no_fog")
LAN_ALGORITHMS = ("lan", "lan_mean")
"""LAN, and "LAN mean": LAN with the zero-mean advantage proxy [Thesis §3.6.6, Eq. 3.20, Fig. 3.7]."""
ENVS = ("microbattle", "smax", "checkers", "spread")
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
    agent_state_index: torch.Tensor | None = None
    """Each agent's own features in the state ``[n_agents, F]`` (QPLEX's attention keys), if the env says."""


def make_base_env(cfg: DictConfig, *, num_envs: int, seed: int):
    """The untransformed env of ``cfg.env`` with ``num_envs`` battles / boards."""
    name = cfg.env.name
    battles = {
        "num_envs": num_envs,
        "seed": seed,
        "state_last_action": bool(cfg.env.get("state_last_action", True)),
        "timeout_is_truncation": bool(cfg.env.get("timeout_is_truncation", False)),
    }
    if name == "microbattle":
        from torchrl_statebelief.envs.microbattle import MicroBattleEnv

        enemy_ai = cfg.env.get("enemy_ai")
        return MicroBattleEnv(
            cfg.env.map,
            **battles,
            compile_battles=bool(cfg.env.get("compile_battles", False)),
            dynamics=str(cfg.env.get("dynamics", "microbattle")),
            **({} if enemy_ai is None else {"enemy_ai": str(enemy_ai)}),
        )
    if name == "smax":
        from torchrl_statebelief.envs.smax import SMAXEnv

        return SMAXEnv(
            cfg.env.map,
            **battles,
            reward_scale=float(cfg.env.get("reward_scale", 1.0)),
            normalize_state=bool(cfg.env.get("normalize_state", False)),
            attack_mode=str(cfg.env.get("attack_mode", "closest")),
        )
    if name == "checkers":
        from torchrl_statebelief.envs import CheckersEnv

        return CheckersEnv(num_envs=num_envs, seed=seed, max_steps=int(cfg.env.get("max_steps", 100)))
    if name == "spread":
        from torchrl_statebelief.envs import POSpreadEnv

        radius = cfg.env.get("obs_radius")
        return POSpreadEnv(
            n_agents=int(cfg.env.n_agents),
            obs_radius=None if radius is None else float(radius),
            num_envs=num_envs,
            seed=seed,
            max_steps=int(cfg.env.get("max_steps", 25)),
        )
    raise ValueError(f"env.name={name!r}: choose one of {ENVS} (env=microbattle | smax | checkers | spread).")


def env_info(env) -> EnvInfo:
    """Agent count, action count, observation / state sizes and episode limit of an env."""
    action = env.full_action_spec[keys.AGENT_ACTION]
    obs = env.full_observation_spec[keys.AGENT_OBSERVATION]
    limit = getattr(env, "episode_limit", None) or env.max_steps
    return EnvInfo(
        n_agents=int(obs.shape[-2]),
        n_actions=int(action.space.n),
        observation_size=int(obs.shape[-1]),
        state_size=int(env.full_observation_spec[keys.STATE].shape[-1]),
        episode_limit=int(limit),
        has_battles=keys.BATTLE_WON in env.full_observation_spec.keys(),
        agent_state_index=getattr(env, "agent_state_index", None),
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
        out_key=agent_value_key(cfg),
    )


def agent_value_key(cfg: DictConfig) -> NestedKey:
    """What the agent network writes and the greedy policy reads: LAN's advantages or the Q-values."""
    return keys.AGENT_ADVANTAGE if cfg.algorithm in LAN_ALGORITHMS else AGENT_ACTION_VALUE


def make_loss(cfg: DictConfig, agent: LocalAdvantageNetwork, info: EnvInfo):
    """The loss of ``cfg.algorithm`` around ``agent`` (and LAN's value / the mixer)."""
    if cfg.algorithm in LAN_ALGORITHMS:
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
            mean_advantage=bool(cfg.loss.mean_advantage) or cfg.algorithm == "lan_mean",
            detach_agent_features=bool(cfg.loss.detach_agent_features),
            loss_function=cfg.loss.loss_function,
        )
    else:
        kind = "iql" if cfg.algorithm == "iql_no_fog" else cfg.algorithm
        if kind == "qplex" and info.agent_state_index is None:
            raise ValueError(
                "algorithm=qplex needs an env whose agent_state_index says where each agent's features lie "
                "in the state (MicroBattle, SMAX, Checkers and Spread do)."
            )
        hypernets = cfg.model.get("qmix_hypernet_embed")
        mixer = make_mixer(
            kind,
            info.n_agents,
            info.state_size,
            mixing_embed_dim=int(cfg.model.mixing_embed_dim),
            hypernet_embed=None if hypernets is None else int(hypernets),
            n_actions=info.n_actions,
            agent_features=info.agent_state_index,
            qplex_options=dict(cfg.model.get("qplex", {})),
        )
        loss = ValueDecompositionLoss(
            agent, mixer, double_q=bool(cfg.loss.double_q), loss_function=cfg.loss.loss_function
        )
    td_lambda = cfg.loss.get("td_lambda")
    if td_lambda is None:
        loss.make_value_estimator(gamma=float(cfg.loss.gamma))
    else:
        loss.make_value_estimator(
            ValueEstimators.TDLambda, gamma=float(cfg.loss.gamma), lmbda=float(td_lambda)
        )
    return loss


@dataclass
class LANParts:
    """Everything a LAN / baseline run trains with, built from the config (see :func:`build`)."""

    info: EnvInfo
    agent: LocalAdvantageNetwork
    loss: LANLoss | ValueDecompositionLoss
    env: TransformedEnv
    eval_env: TransformedEnv
    policy: TensorDictModuleBase
    egreedy: EGreedyModule
    assembler: EpisodeAssembler
    buffer: EpisodeReplayBuffer
    optim: torch.optim.Optimizer
    target_updater: HardUpdate

    in_flight: InFlight

    def checkpoint_state(self) -> dict[str, Any]:
        """What a checkpoint holds beside the counters and the logger."""
        return {
            "loss": self.loss,
            "optim": self.optim,
            "buffer": self.buffer,
            "egreedy": self.egreedy,
            "in_flight": self.in_flight,
            "target_updater": _UpdaterCounter(self.target_updater),
            "eval_env": EnvState(self.eval_env),
        }


class _UpdaterCounter:
    """The step counter of TorchRL's ``HardUpdate`` (not in its state): when the next target copy is due."""

    optional_in_checkpoint = True  # checkpoints before it: the count restarts

    def __init__(self, updater: HardUpdate) -> None:
        self.updater = updater

    def state_dict(self) -> dict[str, int]:
        return {"counter": int(self.updater.counter)}

    def load_state_dict(self, state_dict: dict[str, int]) -> None:
        self.updater.counter = int(state_dict["counter"])


def _worker_env(cfg: DictConfig, agent: LocalAdvantageNetwork, seed: int) -> TransformedEnv:
    return transformed(make_base_env(cfg, num_envs=int(cfg.env.num_envs), seed=seed), agent)


def make_collector(cfg: DictConfig, parts: LANParts, *, seed: int):
    """The training collector (:func:`~torchrl_statebelief.experiment.collection.make_collector`).

    TorchRL's ``Collector`` on ``parts.env``, or, with ``collector.workers > 1``, a ``MultiSyncCollector``
    over that many processes, each stepping ``env.num_envs`` battles of its own with a copy of the policy
    whose weights (and ε) follow the trained ones at every batch. Its batches are
    ``[workers, num_envs, frames]``, ``frames_per_batch`` in all. A checkpoint does not hold the workers'
    battles: a resumed run starts them afresh.
    """
    return make_run_collector(
        parts.env,
        parts.policy,
        workers=collector_workers(cfg),
        worker_env=partial(_worker_env, cfg, parts.agent),
        frames_per_batch=int(cfg.collector.frames_per_batch),
        seed=seed,
        num_threads=int(cfg.num_threads),
    )


def build(cfg: DictConfig) -> LANParts:
    """The envs, networks, loss, ε-greedy policy, episode buffer and optimizer of ``cfg``.

    The training envs are seeded with ``cfg.seed``, the evaluation envs with ``cfg.seed + 10000``.
    """
    seed = int(cfg.seed)
    base = make_base_env(cfg, num_envs=int(cfg.env.num_envs), seed=seed)
    info = env_info(base)
    agent = make_agent_network(cfg, info)
    loss = make_loss(cfg, agent, info)
    env = transformed(base, agent)
    policy, egreedy = make_greedy_policy(
        agent,
        env.full_action_spec,
        n_actions=info.n_actions,
        value_key=agent_value_key(cfg),
        eps_init=float(cfg.exploration.eps_init),
        eps_end=float(cfg.exploration.eps_end),
        annealing_num_steps=int(cfg.exploration.annealing_frames),
    )
    eval_env = transformed(make_base_env(cfg, num_envs=int(cfg.eval.num_envs), seed=seed + 10_000), agent)
    layout = EpisodeLayout.from_env(
        env, max_steps=info.episode_limit, exclude=[AGENT_HIDDEN, keys.LEGACY_BATTLE_WON]
    )
    assembler = EpisodeAssembler(layout, num_envs=int(cfg.env.num_envs) * collector_workers(cfg))
    return LANParts(
        info=info,
        agent=agent,
        loss=loss,
        env=env,
        eval_env=eval_env,
        policy=policy,
        egreedy=egreedy,
        assembler=assembler,
        buffer=make_buffer(cfg, layout),
        optim=torch.optim.Adam(loss.parameters(), lr=float(cfg.optim.lr)),
        target_updater=HardUpdate(loss, value_network_update_interval=int(cfg.optim.target_update_interval)),
        in_flight=InFlight(assembler),
    )


def make_buffer(cfg: DictConfig, layout: EpisodeLayout) -> EpisodeReplayBuffer:
    """The episode replay of ``cfg.buffer``: uniform, or prioritized by TD error (``buffer.prioritized``).

    Raises:
        ValueError: ``buffer.prioritized`` is not a bool, or an exponent lies outside ``[0, 1]``.
    """
    buffer = cfg.buffer
    prioritized = buffer.get("prioritized", False)
    if not isinstance(prioritized, bool):
        raise ValueError(f"buffer.prioritized must be true or false, got {prioritized!r}.")
    beta = float(buffer.get("priority_beta", 0.4))
    if not 0.0 <= beta <= 1.0:
        raise ValueError(f"buffer.priority_beta must lie in [0, 1], got {beta!r}.")
    return EpisodeReplayBuffer(
        layout,
        int(buffer.capacity),
        batch_size=int(buffer.batch_size),
        prioritized=prioritized,
        alpha=float(buffer.get("priority_alpha", 0.6)),
        beta=beta,
        priority_eps=float(buffer.get("priority_eps", 1e-6)),
    )


class EpisodeUpdates:
    """Stores a collected batch's finished episodes and makes the updates they buy (PyMARL's protocol).

    Every finished episode earns ``optim.updates_per_episode`` updates once the buffer holds a batch;
    an update is one TD step on ``buffer.batch_size`` sampled episodes, a grad-norm clip, an Adam step
    and the hard target copy's step.
    """

    def __init__(self, cfg: DictConfig, parts: LANParts, counters: dict[str, Any]) -> None:
        self.parts = parts
        self.counters = counters
        self.updates_per_episode = float(cfg.optim.updates_per_episode)
        self.max_grad_norm = float(cfg.optim.max_grad_norm)
        self.params = [p for group in parts.optim.param_groups for p in group["params"]]
        self.total_frames = int(cfg.collector.total_frames)
        self.initial_beta = parts.buffer.beta

    def __call__(self, batch: TensorDictBase, scalars: ScalarMeans) -> None:
        parts, counters = self.parts, self.counters
        parts.egreedy.step(batch.numel())
        episodes = parts.assembler.extend(batch)
        if episodes is not None:
            parts.buffer.extend(episodes)
            stats = episode_statistics(episodes)
            n = episodes.shape[0]
            counters["episodes"] += n
            scalars.add("train/episode_return", stats["return"].mean().item(), n)
            scalars.add("train/episode_length", stats["length"].float().mean().item(), n)
            if "won" in stats:
                scalars.add("train/win_rate", stats["won"].float().mean().item(), n)
            if len(parts.buffer) >= parts.buffer.batch_size:
                counters["credit"] += n * self.updates_per_episode
        while counters["credit"] >= 1.0:
            counters["credit"] -= 1.0
            self._update(scalars)

    def _update(self, scalars: ScalarMeans) -> None:
        parts, buffer = self.parts, self.parts.buffer
        if buffer.priorities is not None:  # β from its initial value to 1 over the frame budget [PER]
            progress = min(1.0, self.counters["frames"] / max(self.total_frames, 1))
            buffer.beta = self.initial_beta + (1.0 - self.initial_beta) * progress
        batch = buffer.sample()
        out, grad_norm = td_update(
            parts.loss,
            parts.optim,
            parts.target_updater,
            self.params,
            batch,
            max_grad_norm=self.max_grad_norm,
        )
        if buffer.priorities is not None:
            buffer.update_priority(batch, key=parts.loss.tensor_keys.priority)
        self.counters["updates"] += 1
        for name, value in out.items():
            scalars.add(f"train/{name}", value.item())
        scalars.add("train/grad_norm", float(grad_norm))


def td_update(
    loss: LANLoss | ValueDecompositionLoss,
    optim: torch.optim.Optimizer,
    target_updater: HardUpdate,
    params: list[torch.nn.Parameter],
    batch: TensorDictBase,
    *,
    max_grad_norm: float,
) -> tuple[TensorDictBase, torch.Tensor]:
    """One gradient update of the protocol: the TD loss on ``batch``, its gradients clipped to
    ``max_grad_norm`` (one global norm over ``params``), an optimizer step and the target updater's step.

    Returns:
        The loss's output and the gradient norm before clipping.
    """
    out = loss(batch)
    optim.zero_grad(set_to_none=True)
    sum(value for name, value in out.items() if name.startswith("loss_")).backward()
    grad_norm = torch.nn.utils.clip_grad_norm_(params, max_grad_norm)
    optim.step()
    target_updater.step()
    return out, grad_norm


def _progress_postfix(last_eval: dict[str, float]) -> dict[str, str]:
    if "win_rate" in last_eval:
        return {"win": f"{last_eval['win_rate']:.2f}", "ret": f"{last_eval['return']:.1f}"}
    return {"ret": f"{last_eval['return']:.2f}"}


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
    checkpoint_path = checked_resume_path(cfg, run_dir)
    seed_everything(int(cfg.seed))

    parts = build(cfg)
    schedule = RunSchedule.from_config(cfg)
    counters = initial_counters(schedule, updates=0, episodes=0, credit=0.0)
    parts.buffer.save_incrementally(
        (run_dir if checkpoint_path is None else checkpoint_path.parent) / REPLAY_DIR
    )
    start = start_or_resume(cfg, run_dir, checkpoint_path, counters, **parts.checkpoint_state())
    if start.spent is not None:
        return start.spent
    run_dir = start.run_dir
    if start.resumed and not parts.in_flight.pending:  # a checkpoint without the battles: they restart
        base = make_base_env(cfg, num_envs=int(cfg.env.num_envs), seed=restart_seed(cfg.seed, counters))
        parts.env = transformed(base, parts.agent)
    logger = make_logger(cfg, log_dir=run_dir, state=start.logger_state)
    collector = make_collector(cfg, parts, seed=restart_seed(cfg.seed, counters))  # the first start: cfg.seed
    parts.in_flight.attach(collector)
    desc = f"{cfg.algorithm} {cfg.env.name}" + (f" {cfg.env.map}" if cfg.env.name == "microbattle" else "")
    loop = RunLoop(
        collector,
        schedule=schedule,
        counters=counters,
        logger=logger,
        run_dir=run_dir,
        process_batch=EpisodeUpdates(cfg, parts, counters),
        evaluate=lambda: evaluate_greedy(parts.eval_env, parts.policy, num_episodes=int(cfg.eval.episodes)),
        checkpoint_state=parts.checkpoint_state(),
        log_extras=lambda: {
            "train/epsilon": float(parts.egreedy.eps),
            "train/updates": counters["updates"],
            "train/episodes": counters["episodes"],
        },
        progress_postfix=_progress_postfix,
        desc=desc,
    )
    stopped_early = loop.run()
    if loop.preempted_by is not None:
        return finish_preempted_run(loop, logger)
    torch.save(parts.loss.state_dict(), run_dir / "final_model.pt")
    torch.save(parts.agent.state_dict(), run_dir / POLICY_FILENAME)
    curves = (
        ["eval/win_rate", "eval/return", "train/loss_td"]
        if parts.info.has_battles
        else ["eval/return", "train/loss_td"]
    )
    plot_run_curves(run_dir, curves, title=f"{cfg.algorithm} on {desc.split(' ', 1)[1]} (seed {cfg.seed})")
    summary = {
        "algorithm": cfg.algorithm,
        "env": cfg.env.name,
        "map": cfg.env.get("map"),
        "seed": int(cfg.seed),
        "frames": counters["frames"],
        "updates": counters["updates"],
        "episodes": counters["episodes"],
        "elapsed_s": round(loop.elapsed(), 1),
        "stopped_early": stopped_early,
        **{f"final_{name}": value for name, value in loop.last_eval.items()},
        "run_dir": str(run_dir),
    }
    return finish_run(run_dir, logger, summary)
