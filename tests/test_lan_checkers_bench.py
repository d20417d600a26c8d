"""bench.lan_checkers's episode replay: who ate what, the final board, the division-of-labour flag."""

from __future__ import annotations

import pytest
import torch
from torchrl.envs.utils import step_mdp

from bench import lan_checkers
from torchrl_statebelief.envs import CheckersEnv

S, N, E, W, STOP = CheckersEnv.SOUTH, CheckersEnv.NORTH, CheckersEnv.EAST, CheckersEnv.WEST, CheckersEnv.STOP


@pytest.fixture(scope="module")
def bench():
    return lan_checkers


def _episode(moves):
    env = CheckersEnv(num_envs=1, seed=0)
    steps, td = [], env.reset()
    for move in moves:
        td["agents", "action"] = torch.tensor([move])
        td = env.step(td)
        steps.append(td.clone())
        td = step_mdp(td)
    return torch.stack(steps, 0)[:, 0]


def test_replay_credits_each_item_to_the_agent_on_its_cell(bench):
    # agent 1: south, then west onto the apple at (1, 5); agent 2: west onto the lemon at (2, 5), then stops
    result = bench.replay(_episode([(S, W), (W, STOP)]))
    assert (
        result["agent1_apples"],
        result["agent1_lemons"],
        result["agent2_apples"],
        result["agent2_lemons"],
    ) == (1, 0, 0, 1)
    assert result["steps"] == 2 and result["return"] == pytest.approx(10.0 - 1.0 - 2 * 0.01)
    assert result["final_board"][1][5] == "1" and result["final_board"][2][5] == "2"
    assert result["final_board"][0][5] == "L" and result["final_board"][0][4] == "A"
    assert not result["division_of_labour"]
    assert result["return_upper_bound"] == pytest.approx(90 - 3 - 0.02)
    assert result["items_eaten"] == ["1:2L(2,5)", "2:1A(1,5)"] and result["last_item_step"] == 2
    assert (result["agent1_moves"], result["agent2_moves"]) == ("SW", "W.")


def test_a_later_call_adds_its_seeds_to_the_earlier_ones(bench):
    earlier = {
        "overrides": ["collector.total_frames=1200000", "time_limit_minutes=90"],
        "runs": [
            {"algorithm": "lan", "seed": 0, "return": 83.75},
            {"algorithm": "lan", "seed": 1, "return": 72.0},
        ],
    }
    rows = bench.merged_rows(
        earlier,
        [{"algorithm": "lan", "seed": 1, "return": 80.0}, {"algorithm": "iql", "seed": 0, "return": 50.0}],
        ["time_limit_minutes=200", "collector.total_frames=1200000"],
    )
    assert [(row["algorithm"], row["seed"], row["return"]) for row in rows] == [
        ("iql", 0, 50.0),
        ("lan", 0, 83.75),
        ("lan", 1, 80.0),
    ]
    with pytest.raises(ValueError, match="its own --output"):
        bench.merged_rows(earlier, [], ["collector.total_frames=600000"])
    assert bench.merged_rows(None, [{"algorithm": "lan", "seed": 2}], []) == [{"algorithm": "lan", "seed": 2}]


def test_the_report_renders_rows_recorded_before_the_moves_were(bench):
    import json
    from pathlib import Path

    result = json.loads((Path(bench.__file__).parent / "results" / "lan_checkers.json").read_text())
    new = result["runs"][0]
    old = {key: value for key, value in new.items() if key not in ("agent1_moves", "agent2_moves")}
    markdown = bench._markdown({**result, "runs": [{**old, "seed": 9}, new]})
    assert markdown.count("moves (`.` stop") == 1 and "| lan | 9 |" in markdown
