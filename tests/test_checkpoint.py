from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, ReplayBuffer

from torchrl_statebelief.experiment import CheckpointError, load_checkpoint, save_checkpoint, seed_everything


def _trained_state():
    seed_everything(1)
    net = torch.nn.Sequential(torch.nn.Linear(3, 8), torch.nn.ReLU(), torch.nn.Linear(8, 2))
    optim = torch.optim.Adam(net.parameters(), lr=1e-2)
    for _ in range(3):
        loss = net(torch.randn(5, 3)).pow(2).sum()
        optim.zero_grad()
        loss.backward()
        optim.step()
    buffer = ReplayBuffer(storage=LazyTensorStorage(32), batch_size=4)
    buffer.extend(TensorDict({"obs": torch.randn(10, 3), "action": torch.randint(5, (10,))}, batch_size=[10]))
    generator = torch.Generator().manual_seed(7)
    torch.rand(3, generator=generator)
    np_generator = np.random.default_rng(3)
    np_generator.normal(size=4)
    return net, optim, buffer, generator, np_generator


def _draws(generator, np_generator):
    return (
        random.random(),
        np.random.uniform(size=3).tolist(),
        torch.rand(3).tolist(),
        torch.rand(3, generator=generator).tolist(),
        np_generator.normal(size=3).tolist(),
    )


def test_round_trip_restores_every_tensor_and_rng_state(tmp_path):
    net, optim, buffer, generator, np_generator = _trained_state()
    path = save_checkpoint(
        tmp_path / "ckpt.pt",
        net=net,
        optim=optim,
        buffer=buffer,
        gen=generator,
        np_gen=np_generator,
        frames=1234,
        returns=[1.0, 2.5],
    )
    expected_draws = _draws(generator, np_generator)

    seed_everything(99)
    net2 = torch.nn.Sequential(torch.nn.Linear(3, 8), torch.nn.ReLU(), torch.nn.Linear(8, 2))
    optim2 = torch.optim.Adam(net2.parameters(), lr=1e-2)
    buffer2 = ReplayBuffer(storage=LazyTensorStorage(32), batch_size=4)
    generator2, np_generator2 = torch.Generator().manual_seed(0), np.random.default_rng(0)
    saved = load_checkpoint(
        path, net=net2, optim=optim2, buffer=buffer2, gen=generator2, np_gen=np_generator2
    )

    assert saved["frames"] == 1234 and saved["returns"] == [1.0, 2.5]
    for key, value in net.state_dict().items():
        assert torch.equal(value, net2.state_dict()[key]), key
    for state, state2 in zip(
        optim.state_dict()["state"].values(), optim2.state_dict()["state"].values(), strict=True
    ):
        for name in state:
            assert torch.equal(torch.as_tensor(state[name]), torch.as_tensor(state2[name])), name
    assert len(buffer2) == len(buffer) == 10
    assert (buffer2[:] == buffer[:]).all()
    assert _draws(generator2, np_generator2) == expected_draws


def test_replay_sampling_continues_identically_after_restore(tmp_path):
    _, _, buffer, _, _ = _trained_state()
    save_checkpoint(tmp_path / "ckpt.pt", buffer=buffer)
    expected = buffer.sample()["obs"]
    restored = ReplayBuffer(storage=LazyTensorStorage(32), batch_size=4)
    load_checkpoint(tmp_path / "ckpt.pt", buffer=restored)
    assert torch.equal(restored.sample()["obs"], expected)


def test_crash_mid_write_keeps_previous_checkpoint(tmp_path, monkeypatch):
    path = tmp_path / "ckpt.pt"
    save_checkpoint(path, step=1)

    def crashing_save(obj, file, *args, **kwargs):
        file.write(b"PK\x03\x04 half a zip")
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", crashing_save)
    with pytest.raises(OSError, match="disk full"):
        save_checkpoint(path, step=2)
    monkeypatch.undo()
    assert load_checkpoint(path)["step"] == 1
    assert [p.name for p in tmp_path.iterdir()] == ["ckpt.pt"]


def test_truncated_checkpoint_names_path_and_previous_still_loads(tmp_path):
    previous = save_checkpoint(tmp_path / "ckpt_100.pt", step=100, weights=torch.randn(64, 64))
    latest = save_checkpoint(tmp_path / "ckpt_200.pt", step=200, weights=torch.randn(64, 64))
    data = latest.read_bytes()
    latest.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="ckpt_200.pt"):
        load_checkpoint(latest)
    assert load_checkpoint(previous)["step"] == 100


def test_missing_file_names_path(tmp_path):
    with pytest.raises(FileNotFoundError, match="nothing_here.pt"):
        load_checkpoint(tmp_path / "nothing_here.pt")


def test_missing_entry_is_named(tmp_path):
    save_checkpoint(tmp_path / "ckpt.pt", net=torch.nn.Linear(1, 1))
    with pytest.raises(CheckpointError, match=r"\['optim'\]"):
        load_checkpoint(tmp_path / "ckpt.pt", optim=torch.optim.SGD(torch.nn.Linear(1, 1).parameters(), lr=1))


def test_foreign_file_is_rejected(tmp_path):
    torch.save({"weights": torch.ones(2)}, tmp_path / "other.pt")
    with pytest.raises(CheckpointError, match="not written by"):
        load_checkpoint(tmp_path / "other.pt")


class _Opaque:
    def __init__(self, value):
        self.value = value


def test_pickled_objects_need_allow_pickle(tmp_path):
    save_checkpoint(tmp_path / "ckpt.pt", extra=_Opaque(5))
    with pytest.raises(CheckpointError, match="allow_pickle=True"):
        load_checkpoint(tmp_path / "ckpt.pt")
    assert load_checkpoint(tmp_path / "ckpt.pt", allow_pickle=True)["extra"].value == 5


def test_optional_targets_may_be_missing_from_older_checkpoints(tmp_path):
    class Optional:
        optional_in_checkpoint = True
        loaded = None

        def state_dict(self):
            return {"x": 1}

        def load_state_dict(self, state):
            self.loaded = state

    path = tmp_path / "checkpoint.pt"
    save_checkpoint(path, net=torch.nn.Linear(2, 1))
    late = Optional()
    load_checkpoint(path, net=torch.nn.Linear(2, 1), late=late)  # written before "late" existed
    assert late.loaded is None
    with pytest.raises(CheckpointError, match="no entry"):
        load_checkpoint(path, net=torch.nn.Linear(2, 1), other=torch.nn.Linear(2, 1))
    save_checkpoint(path, net=torch.nn.Linear(2, 1), late=Optional())
    load_checkpoint(path, net=torch.nn.Linear(2, 1), late=late)
    assert late.loaded == {"x": 1}


def test_a_full_disk_during_the_write_keeps_the_last_good_checkpoint(tmp_path, monkeypatch):
    import errno

    path = tmp_path / "checkpoint.pt"
    save_checkpoint(path, frames=1)

    def full_disk(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "fsync", full_disk)
    with pytest.raises(OSError, match="No space left"):
        save_checkpoint(path, frames=2)
    monkeypatch.undo()
    assert load_checkpoint(path)["frames"] == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint.pt"]  # no temporary left


def test_a_writer_killed_mid_write_never_replaces_the_last_good_checkpoint(tmp_path):
    path = tmp_path / "checkpoint.pt"
    save_checkpoint(path, frames=0, blob=torch.zeros(1))
    writer = (
        "import sys, torch\n"
        "from torchrl_statebelief.experiment import save_checkpoint\n"
        "blob = torch.randn(8_000_000)\n"
        "print('writing', flush=True)\n"
        "for frames in range(1, 10_000):\n"
        f"    save_checkpoint({str(path)!r}, frames=frames, blob=blob)\n"
    )
    job = subprocess.Popen([sys.executable, "-c", writer], stdout=subprocess.PIPE, text=True)
    assert job.stdout.readline().strip() == "writing"
    time.sleep(1.0)
    job.send_signal(signal.SIGKILL)
    job.wait(timeout=30)
    saved = load_checkpoint(path)  # a whole checkpoint: the first one or a later complete one
    assert saved["frames"] == 0 or saved["blob"].numel() == 8_000_000
    save_checkpoint(path, frames=-1)  # the next write clears what the killed writer left behind
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint.pt"]
