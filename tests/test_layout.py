"""The repository's layout rules: thin trainers, short functions and files, no citation of files outside
the repository (bench/'s own rules: tests/test_readme_bench.py)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
from conftest import REPO_ROOT

MAX_FUNCTION_LINES = 100
MAX_PACKAGE_FILE_LINES = 700
MAX_TRAINER_LINES = 80
SKIPPED_DIRS = {".git", ".venv", "runs", "outputs", "__pycache__", "wandb"}


def _files(*patterns: str) -> list[Path]:
    found = []
    for pattern in patterns:
        found += [
            p for p in REPO_ROOT.glob(pattern) if not SKIPPED_DIRS & set(p.relative_to(REPO_ROOT).parts)
        ]
    return sorted(set(found))


def _long_functions(path: Path) -> list[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    return [
        f"{path.relative_to(REPO_ROOT)}:{node.lineno} {node.name} ({node.end_lineno - node.lineno + 1} lines)"
        for node in ast.walk(tree)
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))
        and node.end_lineno - node.lineno + 1 > MAX_FUNCTION_LINES
    ]


def test_no_function_over_100_lines_in_the_package_trainers_or_benches():
    long = [
        row
        for path in _files("torchrl_statebelief/**/*.py", "trainers/*.py", "bench/*.py")
        for row in _long_functions(path)
    ]
    assert long == []


def test_no_package_file_over_700_lines():
    sizes = {path: len(path.read_text().splitlines()) for path in _files("torchrl_statebelief/**/*.py")}
    assert {str(p.relative_to(REPO_ROOT)): n for p, n in sizes.items() if n > MAX_PACKAGE_FILE_LINES} == {}


@pytest.mark.parametrize("trainer", sorted(p.name for p in (REPO_ROOT / "trainers").glob("*.py")))
def test_trainers_are_thin_hydra_scripts_over_a_recipe(trainer):
    text = (REPO_ROOT / "trainers" / trainer).read_text()
    assert len(text.splitlines()) <= MAX_TRAINER_LINES
    assert "@hydra.main" in text and "from torchrl_statebelief.recipes import" in text


def test_nothing_loads_scripts_by_path_or_cites_files_outside_the_repository():
    needles = ("spec_from_" + "file_location", "FACTS" + ".md", "shared/" + "thesis")
    offenders = [
        f"{path.relative_to(REPO_ROOT)}: {needle}"
        for path in _files("**/*.py", "**/*.md", "**/*.yaml", "**/*.json", "**/*.cfg", "**/*.toml")
        for needle in needles
        if needle in path.read_text(errors="replace")
    ]
    assert offenders == []
