"""CheckersEnv: specs, the board, hand-computed rewards, termination, batching, the exact optimum."""

from __future__ import annotations

import heapq
import itertools
import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from torchrl_statebelief import keys
from torchrl_statebelief.envs.checkers import CheckersEnv

MOVE = dict(
    zip(
        ".NSEW",
        (CheckersEnv.STOP, CheckersEnv.NORTH, CheckersEnv.SOUTH, CheckersEnv.EAST, CheckersEnv.WEST),
        strict=True,
    )
)

# A division-of-labour plan as Fig. 3.6 draws it, one "<agent 1><agent 2>" move pair per step: agent 2
# clears the four lemons (2,5), (1,4), (1,2), (1,0) that open row 1 and steps aside into a cleared pocket;
# agent 1 walks row 1 and eats the nine apples, never a lemon. Not the optimum (CheckersEnv.OPTIMAL_RETURN).
FOUR_LEMON_PLAN = (
    "SW W. EN .W .E .S W. W. N. S. S. N. W. "  # agent 2 opens (1,4); agent 1 eats (1,5) (0,4) (2,4) (1,3)
    "EW NN .W .W .E .E .S S. W. W. N. S. S. N. W. "  # agent 2 opens (1,2); agent 1 eats (0,2) (2,2) (1,1)
    "EN NW .W .W .W .E .E .S S. W. W. N. S. S."  # agent 2 opens (1,0); agent 1 eats (0,0) (2,0)
).split()
FOUR_LEMON_RETURN = 9 * 10 - 4 * 1 - 0.01 * len(FOUR_LEMON_PLAN)

# Agent 1 opens its own way through the lemons (-10 each); agent 2 waits.
AGENT1_ALONE = ["S.", "W."] + ["W.", "N.", "S.", "S.", "N.", "W."] * 2 + ["W.", "N.", "S.", "S."]


def actions(plan: list[str], num_envs: int = 1) -> list[torch.Tensor]:
    return [torch.tensor([[MOVE[a], MOVE[b]]] * num_envs) for a, b in plan]


def play(env: CheckersEnv, plan: list[str]) -> tuple[list[float], TensorDict]:
    """Steps the plan from a reset; returns env 0's rewards and the last step's output."""
    td = env.reset()
    rewards = []
    for action in actions(plan, env.batch_size[0]):
        td[keys.AGENT_ACTION] = action
        td = env.step(td)
        rewards.append(td["next", keys.REWARD][0, 0].item())
        td = td["next"]
    return rewards, td


def grids(td: TensorDict) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(apples [B,3,8], lemons [B,3,8], positions [B,2,2]) decoded from ``"state"``."""
    state = td[keys.STATE]
    apples = state[:, :24].reshape(-1, 3, 8).bool()
    lemons = state[:, 24:48].reshape(-1, 3, 8).bool()
    pos = torch.round(state[:, 48:].reshape(-1, 2, 2) * torch.tensor([2.0, 7.0])).long()
    return apples, lemons, pos


@pytest.mark.parametrize("num_envs", [1, 4])
def test_check_env_specs(num_envs):
    env = CheckersEnv(num_envs=num_envs, max_steps=5, seed=0)
    check_env_specs(env)
    td = env.reset()
    assert td[keys.AGENT_OBSERVATION].shape == (num_envs, 2, 38)
    assert td[keys.AGENT_ACTION_MASK].shape == (num_envs, 2, 5) and td[keys.AGENT_ACTION_MASK].all()
    assert td[keys.STATE].shape == (num_envs, 52)
    assert env.full_reward_spec[keys.REWARD].shape == (num_envs, 1)
    assert env.full_action_spec[keys.AGENT_ACTION].shape == (num_envs, 2)
    assert env.n_agents == 2 and list(env.group_map) == [keys.AGENTS]


def test_bad_arguments():
    for kwargs in ({"num_envs": 0}, {"max_steps": 0}, {"num_envs": 1.5}, {"max_steps": True}):
        with pytest.raises(ValueError):
            CheckersEnv(**kwargs)
    env = CheckersEnv()
    td = env.reset()
    td[keys.AGENT_ACTION] = torch.tensor([[5, 0]])
    with pytest.raises(ValueError, match="outside"):
        env.step(td)


def test_initial_board():
    td = CheckersEnv().reset()
    apples, lemons, pos = grids(td)
    # rows 0 and 2: A L A L A L . . ; row 1: L A L A L A . .
    assert apples[0, 0].tolist() == [True, False, True, False, True, False, False, False]
    assert apples[0, 1].tolist() == [False, True, False, True, False, True, False, False]
    assert torch.equal(apples[0, 2], apples[0, 0])
    assert int(apples.sum()) == 9 and int(lemons.sum()) == 9
    assert not (apples & lemons).any() and not (apples | lemons)[0, :, 6:].any()
    assert pos[0].tolist() == [[0, 6], [2, 6]]


def test_neighbourhood_observation_by_hand():
    env = CheckersEnv()
    obs = env.reset()[keys.AGENT_OBSERVATION][0]
    cells = obs[0, :36].reshape(3, 3, 4)  # agent 1 at (0, 6); channels: apple, lemon, other, wall
    assert cells[0].tolist() == [[0, 0, 0, 1]] * 3  # the row above the grid is wall
    assert cells[1].tolist() == [[0, 1, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0]]  # (0,5) lemon, self, (0,7)
    assert cells[2].tolist() == [[1, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0]]  # (1,5) apple, (1,6), (1,7)
    assert obs[0, 36:].tolist() == pytest.approx([0.0, 6 / 7])
    assert obs[1, 36:].tolist() == pytest.approx([1.0, 6 / 7])
    td = env.reset()
    td[keys.AGENT_ACTION] = torch.tensor([[MOVE["S"], MOVE["E"]]])  # agent 1 to (1, 6), agent 2 to (2, 7)
    obs = env.step(td)["next", keys.AGENT_OBSERVATION][0]
    other = obs[:, :36].reshape(2, 3, 3, 4)[..., 2]
    assert other[0].tolist() == [[0, 0, 0], [0, 0, 0], [0, 0, 1]]  # agent 2 south-east of agent 1
    assert other[1].tolist() == [[1, 0, 0], [0, 0, 0], [0, 0, 0]]  # agent 1 north-west of agent 2
    wall = obs[1, :36].reshape(3, 3, 4)[..., 3]
    assert wall.tolist() == [[0, 0, 1], [0, 0, 1], [1, 1, 1]]  # the corner (2, 7)


def test_hand_computed_rewards_and_items_vanish():
    env = CheckersEnv()
    # agent 2 eats the lemon (2,5) while agent 1 steps south: -1 - 0.01
    # agent 1 eats the apple (1,5): +10 - 0.01; agent 2 eats the apple (2,4): +1 - 0.01
    # agent 1 eats the lemon (1,4) while agent 2 eats the lemon (2,3): -10 - 1 - 0.01
    rewards, td = play(env, ["SW", "W.", ".W", "WW"])
    assert rewards == pytest.approx([-1.01, 9.99, 0.99, -11.01])
    apples, lemons, pos = grids(td)
    assert pos[0].tolist() == [[1, 4], [2, 3]]
    assert not apples[0, 1, 5] and not apples[0, 2, 4] and not lemons[0, 2, 5] and not lemons[0, 1, 4]
    assert int(apples.sum()) == 7 and int(lemons.sum()) == 6
    # going back over eaten cells earns nothing but the step cost
    td[keys.AGENT_ACTION] = torch.tensor([[MOVE["E"], MOVE["E"]]])
    assert env.step(td)["next", keys.REWARD].item() == pytest.approx(-0.01)


def test_blocked_moves_and_agent_1_moves_first():
    env = CheckersEnv()
    rewards, td = play(env, ["N.", "EE", "EE"])  # off the grid: north of row 0, east of column 7
    _, _, pos = grids(td)
    assert pos[0].tolist() == [[0, 7], [2, 7]] and rewards == pytest.approx([-0.01] * 3)
    _, td = play(env, ["SN"])  # both aim at (1, 6): agent 1 moves first, agent 2 is blocked
    assert grids(td)[2][0].tolist() == [[1, 6], [2, 6]]
    _, td = play(env, ["SN", "SN"])  # agent 1 cannot enter the cell agent 2 is leaving
    assert grids(td)[2][0].tolist() == [[1, 6], [2, 6]]
    _, td = play(env, ["S.", "NN"])  # agent 2 may enter the cell agent 1 has just left
    assert grids(td)[2][0].tolist() == [[0, 6], [1, 6]]


def test_episode_terminates_when_the_last_apple_is_eaten():
    env = CheckersEnv()
    rewards, td = play(env, FOUR_LEMON_PLAN)
    assert td[keys.TERMINATED].item() and td[keys.DONE].item() and not td[keys.TRUNCATED].item()
    assert not grids(td)[0].any()
    # not one step earlier
    _, td = play(env, FOUR_LEMON_PLAN[:-1])
    assert not td[keys.DONE].item() and int(grids(td)[0].sum()) == 1
    # a board with one apple left (loaded through set_state) ends on the step that eats it
    state = torch.zeros(1, 52)
    state[0, 1 * 8 + 5] = 1.0  # apple at (1, 5)
    state[0, 48:] = torch.tensor([1 / 2, 6 / 7, 2 / 2, 7 / 7])  # agents at (1, 6) and (2, 7)
    td = env.reset(TensorDict({keys.STATE: state}, [1]), set_state=True)
    assert torch.equal(td[keys.STATE], state)
    td[keys.AGENT_ACTION] = torch.tensor([[MOVE["W"], MOVE["."]]])
    out = env.step(td)["next"]
    assert out[keys.TERMINATED].item() and out[keys.REWARD].item() == pytest.approx(9.99)


def test_truncation_at_the_step_limit_and_auto_reset():
    env = CheckersEnv(num_envs=2, max_steps=3)
    rollout = env.rollout(7, break_when_any_done=False)  # random actions
    truncated = rollout["next", keys.TRUNCATED][..., 0]
    assert truncated[:, 2].all() and truncated[:, 5].all() and int(truncated.sum()) == 4
    assert not rollout["next", keys.TERMINATED].any()
    # after an auto-reset the board is the initial one again
    initial = CheckersEnv().reset()[keys.STATE][0]
    assert torch.equal(rollout[keys.STATE][0, 3], initial) and torch.equal(rollout[keys.STATE][1, 6], initial)


def test_invalid_boards_are_refused():
    env = CheckersEnv()
    good = env.reset()[keys.STATE].clone()
    same_cell = good.clone()
    same_cell[0, 50:] = same_cell[0, 48:50]
    on_item = good.clone()
    on_item[0, 48:50] = torch.tensor([0.0, 0.0])  # agent 1 on the apple at (0, 0)
    outside = good.clone()
    outside[0, 48] = 1.5
    for state, message in ((same_cell, "same cell"), (on_item, "item"), (outside, "outside")):
        with pytest.raises(ValueError, match=message):
            env.reset(TensorDict({keys.STATE: state}, [1]), set_state=True)


def test_same_seed_same_rollout():
    def run(seed):
        env = CheckersEnv(num_envs=3, max_steps=10, seed=seed)
        torch.manual_seed(seed)  # the random policy (env.rand_action) draws from torch's generator
        return env.rollout(25, break_when_any_done=False)

    first, second, other = run(1), run(1), run(2)
    assert torch.equal(first["next", keys.STATE], second["next", keys.STATE])
    assert torch.equal(first["next", keys.REWARD], second["next", keys.REWARD])
    assert not torch.equal(first[keys.AGENT_ACTION], other[keys.AGENT_ACTION])


def test_batched_equals_single_env_stepping():
    generator = torch.Generator().manual_seed(0)
    num_envs, steps = 4, 30
    plan = torch.randint(0, 5, (steps, num_envs, 2), generator=generator)

    def replay(env, columns):
        calls = iter(plan[:, columns])

        def policy(td):
            td[keys.AGENT_ACTION] = next(calls)
            return td

        return env.rollout(steps, policy, break_when_any_done=False)

    batched = replay(CheckersEnv(num_envs=num_envs, max_steps=12), slice(None))
    for i in range(num_envs):
        single = replay(CheckersEnv(num_envs=1, max_steps=12), slice(i, i + 1))
        for key in (keys.STATE, keys.AGENT_OBSERVATION, ("next", keys.REWARD), ("next", keys.DONE)):
            assert torch.equal(batched[key][i], single[key][0]), key
    assert batched["next", keys.REWARD].abs().sum() > 0.5  # the random walks did eat something


def greedy_actions(state: torch.Tensor) -> torch.Tensor:
    """Each agent takes the move with the best immediate reward for itself, ties broken towards
    the nearest apple (so it never eats a lemon on purpose): the myopic alternative."""
    apples = state[:, :24].reshape(-1, 3, 8).bool()
    lemons = state[:, 24:48].reshape(-1, 3, 8).bool()
    pos = torch.round(state[:, 48:].reshape(-1, 2, 2) * torch.tensor([2.0, 7.0])).long()
    out = torch.zeros(state.shape[0], 2, dtype=torch.int64)
    cells = apples[0].nonzero()
    for agent in range(2):
        best = None
        for action, (dr, dc) in enumerate(CheckersEnv.MOVES):
            r, c = pos[0, agent, 0].item() + dr, pos[0, agent, 1].item() + dc
            if not (0 <= r < 3 and 0 <= c < 8) or [r, c] == pos[0, 1 - agent].tolist():
                r, c = pos[0, agent].tolist()
            gain = (
                CheckersEnv.APPLE_REWARD[agent] * apples[0, r, c]
                + CheckersEnv.LEMON_REWARD[agent] * lemons[0, r, c]
            )
            distance = (cells - torch.tensor([r, c])).abs().sum(-1).min().item() if len(cells) else 0
            score = float(gain) - 1e-3 * distance
            if best is None or score > best[0]:
                best = (score, action)
        out[0, agent] = best[1]
    return out


def episode_return(plan: list[str] | None) -> float:
    """The return of a scripted plan (then stops), or of the greedy policy when ``plan`` is None."""
    env = CheckersEnv()
    td = env.reset()
    total = 0.0
    for t in range(env.max_steps):
        if plan is None:
            td[keys.AGENT_ACTION] = greedy_actions(td[keys.STATE])
        else:
            a, b = plan[t] if t < len(plan) else ".."
            td[keys.AGENT_ACTION] = torch.tensor([[MOVE[a], MOVE[b]]])
        td = env.step(td)
        total += td["next", keys.REWARD].item()
        if td["next", keys.DONE].item():
            break
        td = td["next"]
    return total


def exhaustive_optimum(max_steps: int = 100) -> tuple[float, list[tuple[int, int]]]:
    """The best return of the standard board and a joint-action plan that reaches it, by Dijkstra.

    An independent model of the rules (from the env's constants only): agent 1 moves first, a move off
    the grid or onto the other agent stays put, the item under an agent is eaten. Cost per step =
    the step cost plus what the eaten items fall short of their best value (apple: 10 − its value to the
    eater; lemon: minus its value), so costs are ≥ 0 and the return is ``90 − cost``. Nodes: (apples
    left, lemons left, positions); the search stops at the first node with no apple.
    """
    H, W, C = CheckersEnv.HEIGHT, CheckersEnv.WIDTH, CheckersEnv.ITEM_COLUMNS
    cells = [(r, c) for r in range(H) for c in range(C)]
    apple_bit = {rc: i for i, rc in enumerate(rc for rc in cells if sum(rc) % 2 == 0)}
    lemon_bit = {rc: i for i, rc in enumerate(rc for rc in cells if sum(rc) % 2 == 1)}
    best_apple = max(CheckersEnv.APPLE_REWARD)
    start = ((1 << len(apple_bit)) - 1, (1 << len(lemon_bit)) - 1, *CheckersEnv.START)
    frontier, cost_of, parent, tie = [(0.0, 0, 0, start)], {start: 0.0}, {start: None}, 0
    while frontier:
        cost, _, steps, node = heapq.heappop(frontier)
        if cost > cost_of[node] + 1e-9:
            continue
        if node[0] == 0:
            plan = []
            while parent[node] is not None:
                node, joint = parent[node]
                plan.append(joint)
            return round(len(apple_bit) * best_apple - cost, 6), plan[::-1]
        if steps == max_steps:
            continue
        for joint in itertools.product(range(len(CheckersEnv.MOVES)), repeat=2):
            apples, lemons, *pos = node
            step_cost = CheckersEnv.STEP_COST
            for agent, move in enumerate(joint):
                (r, c), (dr, dc) = pos[agent], CheckersEnv.MOVES[move]
                if 0 <= r + dr < H and 0 <= c + dc < W and (r + dr, c + dc) != pos[1 - agent]:
                    pos[agent] = (r + dr, c + dc)
                if pos[agent] in apple_bit and apples >> apple_bit[pos[agent]] & 1:
                    apples &= ~(1 << apple_bit[pos[agent]])
                    step_cost += best_apple - CheckersEnv.APPLE_REWARD[agent]
                elif pos[agent] in lemon_bit and lemons >> lemon_bit[pos[agent]] & 1:
                    lemons &= ~(1 << lemon_bit[pos[agent]])
                    step_cost -= CheckersEnv.LEMON_REWARD[agent]
            child = (apples, lemons, *pos)
            if cost + step_cost < cost_of.get(child, math.inf) - 1e-9:
                cost_of[child], parent[child], tie = cost + step_cost, (node, joint), tie + 1
                heapq.heappush(frontier, (cost + step_cost, tie, steps + 1, child))
    raise AssertionError("no plan eats every apple")


def test_the_exact_optimum_by_exhaustive_search_replays_in_the_env():
    best, plan = exhaustive_optimum()
    assert (
        best == pytest.approx(CheckersEnv.OPTIMAL_RETURN, abs=1e-6) and len(plan) == CheckersEnv.OPTIMAL_STEPS
    )
    assert best == pytest.approx(90 - 3 * 1 - 0.01 * len(plan))  # 9 apples to agent 1, 3 lemons to agent 2
    env = CheckersEnv()
    td = env.reset()
    total = 0.0
    for joint in plan:
        td[keys.AGENT_ACTION] = torch.tensor([joint])
        td = env.step(td)
        total += td["next", keys.REWARD].item()
        td = td["next"]
    assert total == pytest.approx(CheckersEnv.OPTIMAL_RETURN, abs=1e-4)
    assert td[keys.TERMINATED].item()
    apples, lemons, _ = grids(td)
    eaten = (~lemons[0, :, : CheckersEnv.ITEM_COLUMNS]).nonzero().tolist()
    eaten = [cell for cell in eaten if sum(cell) % 2 == 1]
    assert eaten == [[1, 0], [1, 2], [1, 4]]  # the middle row's lemons at columns 0, 2, 4
    assert (
        episode_return(FOUR_LEMON_PLAN) < CheckersEnv.OPTIMAL_RETURN
    )  # Fig. 3.6's four lemons are one too many


def test_division_of_labour_beats_the_greedy_alternatives():
    rewards, _ = play(CheckersEnv(), FOUR_LEMON_PLAN)
    # agent 1 never eats a lemon (no reward below -1.01), agent 2 never an apple (no reward of 0.99)
    assert min(rewards) == pytest.approx(-1.01)
    assert sorted({round(r, 2) for r in rewards}) == [-1.01, -0.01, 9.99]
    optimal = episode_return(FOUR_LEMON_PLAN)
    assert optimal == pytest.approx(FOUR_LEMON_RETURN, abs=1e-4)  # 90 - 4 - 0.42 = 85.58
    alone = episode_return(AGENT1_ALONE)  # all nine apples, three lemons at -10
    assert alone == pytest.approx(90 - 30 - 0.01 * len(AGENT1_ALONE), abs=1e-4)
    greedy = episode_return(None)
    idle = episode_return([])
    assert idle == pytest.approx(-1.0, abs=1e-4)  # 100 steps of -0.01, truncated
    assert optimal > alone > greedy and optimal > idle
