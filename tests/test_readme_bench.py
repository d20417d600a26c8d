"""bench/: every bench imports, is listed in bench/README.md with its command, and owns its result files."""

from __future__ import annotations

import importlib
import re
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "bench"
HELPERS = {"__init__", "report", "trainer_runs"}
BENCHES = sorted(path.stem for path in BENCH.glob("*.py") if path.stem not in HELPERS)


@pytest.mark.parametrize("name", BENCHES)
def test_every_bench_imports_as_a_module_of_the_package(name):
    module = importlib.import_module(f"bench.{name}")
    assert callable(module.main) and f"python -m bench.{name}" in module.__doc__


def test_the_readme_lists_every_bench_with_its_command_and_result_files():
    rows = [line for line in (BENCH / "README.md").read_text().splitlines() if line.startswith("| `")]
    listed = {re.match(r"\| `(\w+)` \|", row).group(1): row for row in rows}
    assert sorted(listed) == BENCHES
    for name, row in listed.items():
        assert f"`python -m bench.{name}" in row and f"`{name}." in row


RECORD_BENCHES = {"lan_protocol"}
"""Benches that keep finished runs' records (configs, summaries, evaluation CSVs) in ``results/<bench>/``."""


def test_every_result_file_belongs_to_a_bench():
    results = sorted((BENCH / "results").iterdir())
    folders = [path for path in results if path.is_dir()]
    assert {path.name for path in folders} <= RECORD_BENCHES, "bench/results/ holds no other folders"
    for folder in folders:  # small records only: no checkpoint, no replay, no training curves
        kept = [path for path in folder.rglob("*") if path.is_file()]
        assert all(path.name in ("run_config.yaml", "summary.json") or "eval" in path.parts for path in kept)
    assert len(results) <= 40
    orphans = [path.name for path in results if path.name.split(".", 1)[0] not in BENCHES]
    assert not orphans, f"result files of no bench: {orphans}"
