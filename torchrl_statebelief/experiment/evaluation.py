"""The greedy evaluation protocol of SMAC papers: N greedy episodes, win rate and return.

:func:`evaluate_greedy` runs a policy under ``ExplorationType.DETERMINISTIC`` (ε-greedy modules act
greedily) on a batched env and reports the mean over exactly ``num_episodes`` episodes: the first
episode of every env in a round of resets, as many rounds as needed. The thesis (Table 3.2)
evaluates 32 episodes every 10k steps and reports the win rate.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_statebelief import keys

__all__ = ["evaluate_greedy"]


@torch.no_grad()
def evaluate_greedy(
    env: EnvBase,
    policy: Callable[[TensorDictBase], TensorDictBase],
    *,
    num_episodes: int = 32,
    max_steps: int | None = None,
    reward_key: NestedKey = keys.REWARD,
    done_key: NestedKey = keys.DONE,
    won_key: NestedKey | None = keys.BATTLE_WON,
) -> dict[str, float]:
    """Runs ``num_episodes`` greedy episodes and returns their mean statistics.

    Args:
        env: a batched env (``batch_size = [num_envs]``) with the transforms the policy needs
            (``InitTracker``, primers).
        policy: the collection policy; it acts greedily under deterministic exploration.

    Keyword Args:
        num_episodes: episodes to average. Defaults to 32.
        max_steps: safety cap on the steps of a round (an episode still running is counted as it is,
            and not won). Defaults to ``None``: no cap (the env's episode limit ends every episode).
        reward_key, done_key: read under ``"next"``.
        won_key: a flag under ``"next"`` set on a won episode (``None`` or absent: no win rate).

    Returns:
        ``return`` (mean undiscounted episode return), ``return_std``, ``episode_length`` and, when the
        env reports wins, ``win_rate``; all plain floats.

    Examples:
        >>> from torchrl.envs import InitTracker, TransformedEnv
        >>> from torchrl_statebelief.envs.microbattle import MicroBattleEnv
        >>> env = TransformedEnv(MicroBattleEnv("3m", num_envs=4, seed=0), InitTracker())
        >>> stats = evaluate_greedy(env, env.rand_action, num_episodes=6)
        >>> sorted(stats), stats["win_rate"] <= 1.0
        (['episode_length', 'return', 'return_std', 'win_rate'], True)
    """
    if isinstance(num_episodes, bool) or not isinstance(num_episodes, int) or num_episodes < 1:
        raise ValueError(f"num_episodes must be a positive integer; got {num_episodes!r}.")
    if env.batch_dims != 1:
        raise ValueError(
            f"evaluate_greedy expects a batched env with batch_size [num_envs]; got {tuple(env.batch_size)}."
        )
    num_envs = env.batch_size[0]
    returns, lengths, wins = [], [], []
    has_win = won_key is not None
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        for _ in range(math.ceil(num_episodes / num_envs)):
            wanted = min(num_envs, num_episodes - len(returns))
            td = env.reset()
            running = torch.ones(num_envs, dtype=torch.bool)
            total = torch.zeros(num_envs)
            length = torch.zeros(num_envs, dtype=torch.int64)
            won = torch.zeros(num_envs, dtype=torch.bool)
            steps = 0
            while bool(running[:wanted].any()) and (max_steps is None or steps < max_steps):
                td = policy(td)
                td, next_td = env.step_and_maybe_reset(td)
                nxt = td.get(keys.NEXT)
                reward = nxt.get(reward_key).reshape(num_envs, -1).sum(-1).cpu()
                done = nxt.get(done_key).reshape(num_envs, -1).any(-1).cpu()
                total += torch.where(running, reward, torch.zeros_like(reward))
                length += running.long()
                if has_win:
                    flag = nxt.get(won_key, None)
                    if flag is None:
                        has_win = False
                    else:
                        won |= running & done & flag.reshape(num_envs, -1).any(-1).cpu()
                running &= ~done
                td = next_td
                steps += 1
            returns += total[:wanted].tolist()
            lengths += length[:wanted].tolist()
            wins += won[:wanted].tolist()
    returns_t = torch.tensor(returns, dtype=torch.float64)
    stats = {
        "return": float(returns_t.mean()),
        "return_std": float(returns_t.std(unbiased=False)),
        "episode_length": float(torch.tensor(lengths, dtype=torch.float64).mean()),
    }
    if has_win:
        stats["win_rate"] = float(torch.tensor(wins, dtype=torch.float64).mean())
    return stats
