"""bench.aems_sr_refinement: AEMS-SR's refinements per episode or kept across episodes."""

from __future__ import annotations

import json
import sys

from bench import aems_sr_refinement


def test_reports_both_protocols_on_the_same_episodes(tmp_path, monkeypatch):
    output = tmp_path / "refinement.json"
    monkeypatch.setattr(
        sys,
        "argv",
        [
            "bench.aems_sr_refinement",
            "--corridors",
            "3",
            "--budget",
            "0.01",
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
        assert row["episodes"] == 2 and 1 <= row["steps_mean"] <= 3 and row["expansions_per_step"] > 0
    markdown = output.with_suffix(".md").read_text()
    assert "| per episode |" in markdown and "| across episodes |" in markdown
