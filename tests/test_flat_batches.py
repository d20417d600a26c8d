"""Flat ``[B*T]`` batches (what TorchRL's ``SliceSampler`` returns) are split into their trajectories by the
recurrent modules and losses — by ``is_init``, ``("collector", "traj_ids")`` or done flags — and give the
numbers of the same data laid out ``[B, T]``; a flat batch that marks no boundary is refused."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torch import nn
from torchrl.data import LazyTensorStorage, SliceSampler, TensorDictReplayBuffer
from torchrl.modules import set_recurrent_mode

from torchrl_statebelief.modules import WAEMDP, BeliefUpdater, RecurrentEncoder
from torchrl_statebelief.modules.common import segment_layout, sequence_starts
from torchrl_statebelief.modules.lan import CentralizedValue, LocalAdvantageNetwork
from torchrl_statebelief.modules.multi_agent_gru import MultiAgentGRU
from torchrl_statebelief.objectives import BeliefLoss
from torchrl_statebelief.objectives.lan import LANLoss
from torchrl_statebelief.objectives.value_decomposition import ValueDecompositionLoss, make_mixer

pytestmark = pytest.mark.filterwarnings("ignore:No target network updater")

N, A, OBS, S, HIDDEN = 2, 3, 4, 5, 8
REFUSED = r"carries no trajectory boundary(.|\n)*\[B, T\](.|\n)*SliceSampler(.|\n)*InitTracker"
BOUNDARIES = ["is_init", "traj_ids", "done", "truncated"]


def _rows(batch=3, steps=4, seed=0, *, mid_episode=False, hidden=False) -> TensorDict:
    """``[batch, steps]`` rows of distinct trajectories, each row one trajectory (``is_init`` at ``t = 0``, or
    with ``mid_episode`` slices that start inside an episode from a stored hidden state)."""
    g = torch.Generator().manual_seed(seed)
    full = {
        ("agents", "observation"): torch.randn(batch, steps + 1, N, OBS, generator=g),
        ("agents", "prev_action"): nn.functional.one_hot(
            torch.randint(A, (batch, steps + 1, N), generator=g), A
        ).float(),
        ("agents", "action_mask"): torch.ones(batch, steps + 1, N, A, dtype=torch.bool),
        "state": torch.randn(batch, steps + 1, S, generator=g),
        "is_init": torch.zeros(batch, steps + 1, 1, dtype=torch.bool),
    }
    if not mid_episode:
        full["is_init"][:, 0] = True
    if hidden:
        full[("agents", "hidden")] = torch.randn(batch, steps + 1, N, HIDDEN, generator=g)
    terminated = torch.zeros(batch, steps, 1, dtype=torch.bool)
    terminated[0, -1] = True
    return TensorDict(
        {
            **{k: v[:, :steps] for k, v in full.items()},
            ("agents", "action"): torch.randint(A, (batch, steps, N), generator=g),
            ("collector", "traj_ids"): torch.arange(batch).mul(7).unsqueeze(-1).expand(batch, steps).clone(),
            "next": TensorDict(
                {
                    **{k: v[:, 1:] for k, v in full.items()},
                    "reward": torch.randn(batch, steps, 1, generator=g),
                    "terminated": terminated,
                    "done": terminated.clone(),
                    "truncated": torch.zeros(batch, steps, 1, dtype=torch.bool),
                },
                [batch, steps],
            ),
        },
        batch_size=[batch, steps],
    ).clone()  # separate memory: root and "next" are not views of one T + 1 sequence


def _flat(rows: TensorDict, keep: str | None) -> TensorDict:
    """``rows`` as a flat ``[B*T]`` batch that marks its trajectory boundaries only by ``keep`` (or none)."""
    flat = rows.reshape(-1).exclude(
        "is_init", ("collector", "traj_ids"), ("next", "done"), ("next", "truncated")
    )
    flat = flat.exclude(("next", "is_init"), ("next", "terminated"))
    if keep == "is_init":
        flat["is_init"] = rows["is_init"].reshape(-1, 1)
    elif keep == "traj_ids":
        flat["collector", "traj_ids"] = rows["collector", "traj_ids"].reshape(-1)
    elif keep in ("done", "truncated"):  # SliceSampler's marks: the last step of every slice
        ends = torch.zeros(rows.batch_size, dtype=torch.bool)
        ends[:, -1] = True
        flat["next", keep] = ends.reshape(-1, 1)
    flat["next", "terminated"] = rows["next", "terminated"].reshape(-1, 1)
    return flat


def _lan_loss() -> LANLoss:
    torch.manual_seed(0)
    adv = LocalAdvantageNetwork(OBS, A, N, hidden_size=HIDDEN)
    return LANLoss(adv, CentralizedValue(HIDDEN, OBS, A, N, S, hidden_size=16))


def _qmix_loss() -> ValueDecompositionLoss:
    torch.manual_seed(0)
    agent = LocalAdvantageNetwork(OBS, A, N, hidden_size=HIDDEN, out_key=("agents", "action_value"))
    return ValueDecompositionLoss(agent, make_mixer("qmix", N, S, mixing_embed_dim=8))


LOSSES = {"lan": _lan_loss, "qmix": _qmix_loss}


# ------------------------------------------------------------------ the boundary rule


def test_a_trajectory_starts_at_is_init_at_a_new_traj_id_and_after_a_done_flag():
    td = TensorDict(
        {
            "is_init": torch.tensor([0, 0, 0, 1, 0, 0, 0, 0], dtype=torch.bool).unsqueeze(-1),
            ("collector", "traj_ids"): torch.tensor([3, 3, 5, 5, 5, 5, 5, 5]),
            ("next", "truncated"): torch.tensor([0, 0, 0, 0, 1, 0, 0, 0], dtype=torch.bool).unsqueeze(-1),
            ("next", "done"): torch.tensor([0, 0, 0, 0, 0, 0, 1, 1], dtype=torch.bool).unsqueeze(-1),
        },
        [8],
    )
    assert sequence_starts(td, "test").tolist() == [True, False, True, True, False, True, False, True]
    # each entry alone
    assert sequence_starts(td.select("is_init"), "test").tolist() == [1, 0, 0, 1, 0, 0, 0, 0]
    assert sequence_starts(td.select(("collector", "traj_ids")), "test").tolist() == [1, 0, 1, 0, 0, 0, 0, 0]
    assert sequence_starts(td.select(("next", "done")), "test").tolist() == [1, 0, 0, 0, 0, 0, 0, 1]
    assert (
        sequence_starts(td.exclude("is_init", ("collector", "traj_ids"), "next"), "t", required=False) is None
    )
    with pytest.raises(ValueError, match=REFUSED):
        sequence_starts(td.exclude("is_init", ("collector", "traj_ids"), "next"), "MyModule")
    segment, position, rows, steps = segment_layout(sequence_starts(td, "test"))
    assert segment.tolist() == [0, 0, 1, 2, 2, 3, 3, 4] and position.tolist() == [0, 1, 0, 0, 1, 0, 1, 0]
    assert (rows, steps) == (5, 2)


def test_slice_sampler_batches_mark_every_slice():
    """The flat batch of a stock ``SliceSampler`` carries the trajectory ids and a done flag per slice end."""
    steps = 40
    data = TensorDict(
        {"x": torch.arange(steps), ("collector", "traj_ids"): torch.arange(steps) // 10}, [steps]
    )
    data["next", "done"] = (torch.arange(steps) % 10 == 9).unsqueeze(-1)
    buffer = TensorDictReplayBuffer(
        storage=LazyTensorStorage(steps),
        sampler=SliceSampler(slice_len=4, traj_key=("collector", "traj_ids")),
        batch_size=16,
    )
    buffer.extend(data)
    torch.manual_seed(0)
    sample = buffer.sample()
    starts = sequence_starts(sample.select(("next", "done"), ("next", "truncated")), "test")
    assert starts.tolist() == [True, False, False, False] * 4


# ------------------------------------------------------------------ MultiAgentGRU


@pytest.mark.parametrize("keep", BOUNDARIES)
def test_multi_agent_gru_unrolls_each_trajectory_of_a_flat_batch_as_its_row(keep):
    torch.manual_seed(0)
    gru = MultiAgentGRU(OBS, HIDDEN, N, in_keys=[("agents", "observation"), ("agents", "hidden")])
    rows = _rows(mid_episode=keep != "is_init", hidden=True)  # mid-episode rows start from the stored state
    flat = _flat(rows, keep)
    flat["agents", "hidden"] = rows["agents", "hidden"].reshape(-1, N, HIDDEN)
    with set_recurrent_mode(True):
        expected = gru(rows.clone())["agents", "history"].reshape(-1, N, HIDDEN)
        got = gru(flat)["agents", "history"]
        assert torch.equal(got, expected)
        with pytest.raises(ValueError, match=REFUSED):
            gru(_flat(rows, None))


# ------------------------------------------------------------------ LANLoss, QMIX


@pytest.mark.parametrize("keep", BOUNDARIES)
@pytest.mark.parametrize("kind", sorted(LOSSES))
def test_a_flat_batch_gives_the_loss_of_its_rows(kind, keep):
    loss = LOSSES[kind]()
    rows = _rows()

    def loss_and_grads(td):
        loss.zero_grad()
        out = loss(td)
        out["loss_td"].backward()
        return out.detach(), [p.grad.clone() for p in loss.parameters() if p.grad is not None]

    expected, expected_grads = loss_and_grads(rows)
    got, grads = loss_and_grads(_flat(rows, keep))
    for key in expected.keys():
        torch.testing.assert_close(got[key], expected[key], rtol=0, atol=1e-6)
    assert len(grads) == len(expected_grads) > 0
    for a, b in zip(grads, expected_grads, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("kind", sorted(LOSSES))
def test_a_flat_batch_from_mid_episode_slices_starts_each_from_its_stored_hidden_state(kind):
    loss = LOSSES[kind]()
    rows = _rows(mid_episode=True, hidden=True)
    expected = loss(rows)["loss_td"]
    flat = _flat(rows, "traj_ids")
    flat["agents", "hidden"] = rows["agents", "hidden"].reshape(-1, N, HIDDEN)
    flat["next", "agents", "hidden"] = rows["next", "agents", "hidden"].reshape(-1, N, HIDDEN)
    torch.testing.assert_close(loss(flat)["loss_td"], expected, rtol=0, atol=1e-6)


@pytest.mark.parametrize("keep", ["is_init", "env_done"])
@pytest.mark.parametrize("kind", sorted(LOSSES))
def test_a_flat_batch_is_also_split_where_next_does_not_continue(kind, keep):
    """A chunk that ends without a done flag (the env's flags only) or a slice that starts inside an episode
    without ``is_init``: the loss splits where the ``"next"`` step differs from the following root step."""
    loss = LOSSES[kind]()
    rows = _rows(mid_episode=True, hidden=True)  # no row starts an episode: each from its stored state
    expected = loss(rows)["loss_td"]
    flat = _flat(rows, "is_init" if keep == "is_init" else None)
    if keep == "env_done":  # a buffer without InitTracker: done only where the env terminated
        flat["next", "done"] = flat["next", "terminated"].clone()
    flat["agents", "hidden"] = rows["agents", "hidden"].reshape(-1, N, HIDDEN)
    flat["next", "agents", "hidden"] = rows["next", "agents", "hidden"].reshape(-1, N, HIDDEN)
    torch.testing.assert_close(loss(flat)["loss_td"], expected, rtol=0, atol=1e-6)
    assert ("collector", "traj_ids") not in flat.keys(True)  # the input is left as it was


@pytest.mark.parametrize("kind", sorted(LOSSES))
def test_a_flat_batch_without_boundaries_is_refused(kind):
    loss = LOSSES[kind]()
    with pytest.raises(ValueError, match=REFUSED):
        loss(_flat(_rows(), None))


@pytest.mark.parametrize("kind", sorted(LOSSES))
def test_a_flat_batch_of_one_trajectory_equals_its_single_row(kind):
    """Marks that say "one trajectory" (no start after t = 0) let the loss take the T + 1 pass."""
    loss = LOSSES[kind]()
    rows = _rows(batch=1, steps=6)
    rows = rows.exclude("next").update({"next": rows["next"]})
    expected = loss(rows)["loss_td"]
    torch.testing.assert_close(loss(_flat(rows, "traj_ids"))["loss_td"], expected, rtol=0, atol=1e-6)


def test_feed_forward_networks_still_take_flat_batches_without_boundaries():
    """Only the recurrent networks need the boundaries."""
    from test_lan_loss import StateValue, TableAdvantage

    rows = _rows()
    rows["agents", "observation"] = rows["agents", "observation"][..., :A]
    rows["next", "agents", "observation"] = rows["next", "agents", "observation"][..., :A]
    loss = LANLoss(TableAdvantage(), StateValue())
    torch.testing.assert_close(loss(_flat(rows, None))["loss_td"], loss(rows)["loss_td"])


# ------------------------------------------------------------------ R-A2C encoder


def _encoder_rows(batch=3, steps=4, seed=0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(batch, steps + 1, OBS, generator=g)
    is_init = torch.zeros(batch, steps, 1, dtype=torch.bool)
    is_init[0, 0] = True  # rows 1 and 2 start inside an episode, from their stored hidden state
    return TensorDict(
        {
            "observation": obs[:, :-1],
            "recurrent_state": torch.randn(batch, steps, HIDDEN, generator=g),
            "is_init": is_init,
            ("collector", "traj_ids"): torch.arange(batch).unsqueeze(-1).expand(batch, steps).clone(),
            "next": {"observation": obs[:, 1:]},
        },
        [batch, steps],
    )


@pytest.mark.parametrize("keep", ["traj_ids", "done"])
def test_recurrent_encoder_unrolls_each_trajectory_of_a_flat_batch_as_its_row(keep):
    torch.manual_seed(0)
    encoder = RecurrentEncoder(OBS, hidden_size=HIDDEN)
    rows = _encoder_rows()
    expected = encoder.unroll(rows.clone())
    flat = rows.reshape(-1)
    if keep == "done":
        flat = flat.exclude(("collector", "traj_ids"))
        flat["next", "done"] = torch.tensor([False, False, False, True] * 3).unsqueeze(-1)
    got = encoder.unroll(flat)
    for key in ["rnn_embedding", ("next", "rnn_embedding")]:
        assert torch.equal(got[key], expected[key].reshape(-1, HIDDEN)), key
    # with is_init alone the mid-episode slice starts are not marked: the state runs on across them
    carried = encoder.unroll(rows.reshape(-1).exclude(("collector", "traj_ids")))
    assert not torch.allclose(carried["rnn_embedding"], expected["rnn_embedding"].reshape(-1, HIDDEN))


# ------------------------------------------------------------------ WBU's BeliefLoss


def _belief_pair():
    torch.manual_seed(0)
    wae = WAEMDP(3, 2, 2, 4, hidden=(16,), encoder_hidden=(16,), fused_hidden=(16,), made_hidden=(16,))
    updater = BeliefUpdater(2, 2, wae.event_dim, sub_belief_dim=8, hidden=(16,), made_hidden=(16,))
    return wae, updater


def _collapsed_rows(batch=3, steps=4) -> TensorDict:
    """A collapsed updater's data: the same β everywhere, so equal values link rows across trajectories."""
    g = torch.Generator().manual_seed(1)
    beta = torch.full((batch, steps, 8), 0.5)
    return TensorDict(
        {
            "sub_belief": beta,
            "observation": torch.randn(batch, steps, 2, generator=g),
            "state": torch.randn(batch, steps, 3, generator=g),
            "action": torch.randint(2, (batch, steps), generator=g),
            ("collector", "traj_ids"): torch.arange(batch).unsqueeze(-1).expand(batch, steps).clone(),
            "next": {
                "sub_belief": beta.clone(),
                "observation": torch.randn(batch, steps, 2, generator=g),
                "state": torch.randn(batch, steps, 3, generator=g),
            },
        },
        [batch, steps],
    )


def test_belief_loss_links_the_rows_of_a_flat_batch_only_inside_a_trajectory():
    wae, updater = _belief_pair()
    loss = BeliefLoss(updater, wae, num_previous_samples=4, critic_hidden=(8,), initial_terms=False)
    rows = _collapsed_rows()

    def terms(td):
        torch.manual_seed(3)
        out = loss(td)
        loss.zero_grad()
        out["loss_reward_regularizer"].backward()
        return out.detach(), [p.grad.clone() for p in updater.update_net.parameters()]

    expected, expected_grads = terms(rows)
    got, grads = terms(rows.reshape(-1))
    for key in expected.keys():
        torch.testing.assert_close(got[key], expected[key], rtol=0, atol=1e-6)
    for a, b in zip(grads, expected_grads, strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-6)
    with pytest.raises(ValueError, match=REFUSED):
        loss(rows.reshape(-1).exclude(("collector", "traj_ids")))


@pytest.mark.parametrize("kind", sorted(LOSSES))
def test_set_keys_done_names_the_flag_that_splits_a_flat_batch(kind):
    """Like TorchRL's losses, ``set_keys(done=...)`` names the end flag under ``"next"``."""
    loss = LOSSES[kind]()
    rows = _rows()
    expected = loss(rows)["loss_td"]
    flat = _flat(rows, "done")
    flat["next", "slice_end"] = flat["next", "done"]
    del flat["next", "done"]
    with pytest.raises(ValueError, match=REFUSED):
        loss(flat)
    loss.set_keys(done="slice_end")
    torch.testing.assert_close(loss(flat)["loss_td"], expected, rtol=0, atol=1e-6)
    assert ("next", "done") not in flat.keys(True)  # the input is left as it was
