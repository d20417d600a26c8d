"""The Python blocks of the docs pages that no method test runs: each page's blocks run in order."""

from __future__ import annotations

import re

import pytest
from conftest import REPO_ROOT

# Pages whose snippets are run by the method tests (test_lan_trainer, test_wbu_trainer, test_state_request,
# test_microbattle / test_spread / test_belief*, test_repository for the README).
RUN_ELSEWHERE = {"lan.md", "wbu.md", "state_requests.md", "envs.md", "torchrl_integration.md"}
PAGES = sorted(
    path.name
    for path in (REPO_ROOT / "docs").glob("*.md")
    if path.name not in RUN_ELSEWHERE and "```python\n" in path.read_text()
)


@pytest.mark.parametrize("page", PAGES)
def test_docs_page_python_blocks_run(page, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    blocks = re.findall(r"```python\n(.*?)```", (REPO_ROOT / "docs" / page).read_text(), flags=re.DOTALL)
    namespace: dict = {}
    for number, block in enumerate(blocks):  # later blocks build on earlier ones, as a reader runs them
        exec(compile(block, f"docs/{page}, python block {number}", "exec"), namespace)
