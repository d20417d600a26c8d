"""Incremental replay checkpoints: chunk files hold what is new, superseded chunks go only after a checkpoint
that no longer lists them is in place, and a resumed buffer is the saved one, row for row."""

from __future__ import annotations

import pytest
import torch
from conftest import numbered_episodes
from tensordict import TensorDict

from torchrl_statebelief.experiment import load_checkpoint, save_checkpoint
from torchrl_statebelief.experiment.episodes import EpisodeReplayBuffer
from torchrl_statebelief.experiment.replay_store import ChunkStore


def _rows(values):
    values = torch.as_tensor(values, dtype=torch.float32)
    return TensorDict({"obs": values, ("nested", "flag"): values > 1}, [len(values)])


def _chunk_names(directory):
    return sorted(path.name for path in directory.glob("chunk-*.pt"))


def test_a_chunk_is_deleted_once_every_slot_it_held_was_rewritten_and_a_checkpoint_landed(tmp_path):
    store = ChunkStore(tmp_path)
    store.write(torch.arange(4), _rows([0, 1, 2, 3]))
    store.committed()
    store.write(torch.tensor([0, 1]), _rows([10, 11]))  # chunk 0 still holds slots 2 and 3
    store.committed()
    assert [c["name"] for c in store.manifest()["chunks"]] == ["chunk-000000.pt", "chunk-000001.pt"]
    store.write(torch.tensor([2, 3]), _rows([12, 13]))  # now chunk 0 holds nothing live
    assert [c["name"] for c in store.manifest()["chunks"]] == ["chunk-000001.pt", "chunk-000002.pt"]
    assert _chunk_names(tmp_path) == ["chunk-000000.pt", "chunk-000001.pt", "chunk-000002.pt"]  # not yet
    store.committed()
    assert _chunk_names(tmp_path) == ["chunk-000001.pt", "chunk-000002.pt"]
    rows = _rows([0, 0, 0, 0])
    ChunkStore(tmp_path).load(store.manifest(), rows)
    assert rows["obs"].tolist() == [10.0, 11.0, 12.0, 13.0]
    assert rows["nested", "flag"].tolist() == [True] * 4


def test_loading_removes_chunks_of_a_checkpoint_that_never_landed_and_names_a_missing_one(tmp_path):
    store = ChunkStore(tmp_path)
    store.write(torch.arange(2), _rows([1, 2]))
    manifest = store.manifest()  # the last good checkpoint lists chunk 0
    store.write(torch.arange(2), _rows([3, 4]))  # written, then the process died before its checkpoint
    rows = _rows([0, 0])
    ChunkStore(tmp_path).load(manifest, rows)
    assert _chunk_names(tmp_path) == ["chunk-000000.pt"]
    assert rows["obs"].tolist() == [1.0, 2.0]
    (tmp_path / "chunk-000000.pt").unlink()
    with pytest.raises(FileNotFoundError, match="lists chunk-000000.pt but"):
        ChunkStore(tmp_path).load(manifest, rows)


def _layout_and_episodes(count, start=0):
    return numbered_episodes([1 + i % 4 for i in range(start, start + count)], first=start, max_steps=4)


def test_periodic_checkpoints_of_an_incremental_buffer_write_only_new_episodes_and_resume_it(tmp_path):
    layout, first = _layout_and_episodes(6)
    buffer = EpisodeReplayBuffer(layout, 8, batch_size=2)
    buffer.save_incrementally(tmp_path / "replay")
    buffer.extend(first)
    save_checkpoint(tmp_path / "checkpoint.pt", buffer=buffer)
    first_chunk = (tmp_path / "replay" / "chunk-000000.pt").stat().st_size
    _, second = _layout_and_episodes(3, start=6)  # slots 6, 7, then 0 (FIFO)
    buffer.extend(second)
    save_checkpoint(tmp_path / "checkpoint.pt", buffer=buffer)
    second_chunk = torch.load(tmp_path / "replay" / "chunk-000001.pt", weights_only=True)
    assert second_chunk["slots"].tolist() == [0, 6, 7]  # only what is new
    assert (tmp_path / "replay" / "chunk-000001.pt").stat().st_size < first_chunk
    restored = EpisodeReplayBuffer(layout, 8, batch_size=2)
    restored.save_incrementally(tmp_path / "replay")
    load_checkpoint(tmp_path / "checkpoint.pt", buffer=restored)
    everything = torch.arange(8)
    assert (restored.buffer.storage.get(everything) == buffer.buffer.storage.get(everything)).all()
    assert len(restored) == len(buffer) == 8
    half = EpisodeReplayBuffer(layout, 16, batch_size=2)  # a buffer not full keeps its length
    half.save_incrementally(tmp_path / "half")
    half.extend(first)
    save_checkpoint(tmp_path / "half.pt", buffer=half)
    again = EpisodeReplayBuffer(layout, 16, batch_size=2)
    again.save_incrementally(tmp_path / "half")
    load_checkpoint(tmp_path / "half.pt", buffer=again)
    assert len(again) == 6
    torch.manual_seed(0)
    expected = buffer.sample()
    torch.manual_seed(0)
    assert (restored.sample() == expected).all()
    with pytest.raises(ValueError, match=r"saved in chunk files; call save_incrementally"):
        load_checkpoint(tmp_path / "checkpoint.pt", buffer=EpisodeReplayBuffer(layout, 8, batch_size=2))


def test_a_buffer_saved_whole_resumes_into_an_incremental_one_which_then_writes_it_all(tmp_path):
    layout, episodes = _layout_and_episodes(5)
    whole = EpisodeReplayBuffer(layout, 8, batch_size=2)
    whole.extend(episodes)
    save_checkpoint(tmp_path / "old.pt", buffer=whole)
    incremental = EpisodeReplayBuffer(layout, 8, batch_size=2)
    incremental.save_incrementally(tmp_path / "replay")
    load_checkpoint(tmp_path / "old.pt", buffer=incremental)
    save_checkpoint(tmp_path / "new.pt", buffer=incremental)
    chunk = torch.load(tmp_path / "replay" / "chunk-000000.pt", weights_only=True)
    assert chunk["slots"].tolist() == [0, 1, 2, 3, 4]
