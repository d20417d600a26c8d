"""bench.aems_sr_refinement: AEMS-SR's refinements per episode or kept across episodes."""

from __future__ import annotations

import functools
import json
import sys

from planner_reference import SAFETY_NET_S

from bench import aems_sr_refinement
from torchrl_statebelief.planning.evaluation import make_planner


def test_reports_both_protocols_on_the_same_episodes(tmp_path, monkeypatch):
    # the bench has no expansion limit of its own: its planners get one here (about what 0.01 s gave them
    # unloaded) and a time budget they never reach, so the episodes do not depend on the machine's load
    monkeypatch.setattr(
        aems_sr_refinement, "make_planner", functools.partial(make_planner, max_expansions=500)
    )
    output = tmp_path / "refinement.json"
    monkeypatch.setattr(
        sys,
        "argv",
        [
            "bench.aems_sr_refinement",
            "--corridors",
            "3",
            "--budget",
            str(SAFETY_NET_S),
            "--episodes",
            "2",
            "--max-steps",
            "3",
            "--output",
            str(output),
        ],
    )
    aems_sr_refinement.main()
    report = json.loads(output.read_text())
    assert set(report["rows"]) == {"per_episode", "across_episodes"}
    for row in report["rows"].values():
        assert row["episodes"] == 2 and 1 <= row["steps_mean"] <= 3 and 0 < row["expansions_per_step"] <= 500
    markdown = output.with_suffix(".md").read_text()
    assert "| per episode |" in markdown and "| across episodes |" in markdown
