from __future__ import annotations

import json
import subprocess
import sys

import pytest

import torchrl_statebelief
from torchrl_statebelief import keys

OPTIONAL_PACKAGES = ("popgym", "minatar", "mpe2", "jaxmarl", "jax", "smac", "wandb", "matplotlib", "hydra")


def test_import_is_fast_and_pulls_no_optional_package():
    code = (
        "import json, sys, time; start = time.perf_counter(); import torchrl_statebelief; "
        "elapsed = time.perf_counter() - start; "
        f"print(json.dumps({{'seconds': elapsed, "
        f"'loaded': [m for m in {OPTIONAL_PACKAGES!r} if m in sys.modules]}}))"
    )
    report = json.loads(
        subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    )
    assert report["loaded"] == []
    assert report["seconds"] < 2.0


def test_subpackages_load_on_first_access():
    assert torchrl_statebelief.experiment.make_logger.__module__ == "torchrl_statebelief.experiment.loggers"
    assert "experiment" in dir(torchrl_statebelief)
    with pytest.raises(AttributeError, match="no_such_thing"):
        _ = torchrl_statebelief.no_such_thing


def test_keys_follow_the_design_table():
    assert keys.STATE == "state"
    assert (keys.AGENT_OBSERVATION, keys.AGENT_ACTION, keys.AGENT_ACTION_MASK) == (
        ("agents", "observation"),
        ("agents", "action"),
        ("agents", "action_mask"),
    )
    assert keys.next_key(keys.REWARD) == ("next", "reward")
    assert keys.next_key(keys.AGENT_OBSERVATION) == ("next", "agents", "observation")
    assert [keys.REQUEST_STATE, keys.REVEALED_STATE, keys.STATE_REVEALED, keys.PHASE] == [
        "request_state",
        "revealed_state",
        "state_revealed",
        "phase",
    ]
    assert (keys.STATE_BELIEF, keys.SUB_BELIEF) == ("state_belief", "sub_belief")
