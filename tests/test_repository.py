"""The README's promises: two Quickstart commands, CI runs the test one, its Python snippets run."""

from __future__ import annotations

import re

from conftest import REPO_ROOT

README = (REPO_ROOT / "README.md").read_text()


def _blocks(language: str, text: str) -> list[str]:
    return re.findall(rf"```{language}\n(.*?)```", text, flags=re.DOTALL)


def test_quickstart_has_exactly_two_commands_and_ci_runs_the_test_one():
    quickstart = README.split("## Quickstart", 1)[1].split("\n## ", 1)[0]
    commands = [block.strip() for block in _blocks("bash", quickstart)]
    assert len(commands) == 2
    main_job, tests = commands
    assert main_job.endswith("python trainers/lan_smac_like.py")
    assert tests.endswith("pytest")
    for command in commands:
        assert "-c constraints.txt" in command
    ci_lines = [line.strip() for line in (REPO_ROOT / ".ci" / "run").read_text().splitlines()]
    assert tests in ci_lines


def test_constraints_pin_the_cpu_torch_wheel():
    pins = [line.strip() for line in (REPO_ROOT / "constraints.txt").read_text().splitlines()]
    assert "torch==2.13.0" in pins


def test_readme_python_snippets_run(tmp_path, monkeypatch, isolated_wandb):
    monkeypatch.chdir(tmp_path)
    snippets = _blocks("python", README)
    assert snippets
    for snippet in snippets:
        exec(compile(snippet, "README.md", "exec"), {})
