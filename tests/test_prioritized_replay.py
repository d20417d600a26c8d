"""Prioritized episode replay [PER]: the priorities, the draw and its weights, the buffer's priority update
from the loss's TD errors, the losses' importance-sampling weights, and the trainer option."""

from __future__ import annotations

import pytest
import torch
from conftest import numbered_episodes
from test_flat_batches import _lan_loss, _qmix_loss, _rows

from torchrl_statebelief.experiment.episodes import EpisodeReplayBuffer
from torchrl_statebelief.experiment.priorities import ProportionalPriorities

pytestmark = pytest.mark.filterwarnings("ignore:No target network updater")

LOSSES = {"lan": _lan_loss, "qmix": _qmix_loss}


def test_priorities_and_weights_follow_the_proportional_rule():
    alpha, beta, eps = 0.5, 0.4, 0.01
    priorities = ProportionalPriorities(8, alpha=alpha, eps=eps)
    priorities.add(torch.arange(4))
    assert priorities.probabilities(4).tolist() == [0.25] * 4  # new items: the largest priority (1)
    errors = torch.tensor([0.0, 1.0, 3.0, 8.0])
    priorities.update(torch.arange(4), errors)
    p = (errors.double() + eps) ** alpha
    torch.testing.assert_close(priorities.probabilities(4), p / p.sum())
    priorities.add(torch.tensor([4]))  # the largest seen so far: (8 + eps)^alpha
    assert priorities.priorities[4].item() == pytest.approx((8 + eps) ** alpha)
    torch.manual_seed(0)
    index, weight = priorities.sample(6, size=5, beta=beta)
    probability = priorities.probabilities(5)
    expected = (5 * probability[index]) ** -beta / (5 * probability.min()) ** -beta
    torch.testing.assert_close(weight, expected.float())
    assert bool((weight <= 1).all()) and bool((weight > 0).all())


def test_the_draw_matches_the_probabilities():
    priorities = ProportionalPriorities(4, alpha=1.0, eps=0.0)
    priorities.add(torch.arange(4))
    priorities.update(torch.arange(4), torch.tensor([1.0, 2.0, 3.0, 4.0]))
    torch.manual_seed(0)
    index, _ = priorities.sample(40_000, size=4, beta=1.0)
    frequency = torch.bincount(index, minlength=4).double() / index.numel()
    torch.testing.assert_close(
        frequency, torch.tensor([0.1, 0.2, 0.3, 0.4], dtype=torch.float64), atol=0.01, rtol=0
    )


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: ProportionalPriorities(4, alpha=1.5), r"alpha must lie in \[0, 1\]"),
        (lambda: ProportionalPriorities(0), "capacity must be a positive integer"),
        (
            lambda: ProportionalPriorities(4).update(torch.arange(2), torch.tensor([1.0, -1.0])),
            "non-negative",
        ),
        (
            lambda: ProportionalPriorities(4).update(torch.arange(2), torch.tensor([1.0])),
            "one per sampled item",
        ),
        (lambda: ProportionalPriorities(4).sample(2, size=4, beta=2.0), r"beta must lie in \[0, 1\]"),
    ],
)
def test_bad_priority_inputs_are_refused(call, match):
    with pytest.raises((ValueError, RuntimeError), match=match):
        call()


def test_a_prioritized_buffer_samples_by_priority_and_takes_the_losss_td_errors():
    layout, episodes = numbered_episodes([2, 5, 3])
    buffer = EpisodeReplayBuffer(layout, 10, batch_size=4, prioritized=True, alpha=1.0, priority_eps=0.0)
    buffer.extend(episodes)
    batch = buffer.sample()
    index, weight = batch["index"], batch["priority_weight"]
    assert batch.shape[0] == 4 and index.shape == weight.shape == batch.shape
    assert bool((batch["obs"][:, 0] == index[:, 0].float()).all())  # the episodes of the slots drawn
    assert torch.equal(weight, torch.ones_like(weight))  # equal priorities: uniform, weight 1
    td_error = torch.zeros(batch.shape)
    td_error[:, :2] = 2.0  # 2 on the first two steps, 0 after: the mean over each episode's real steps
    batch["td_error"] = td_error * batch["collector", "mask"]
    buffer.update_priority(batch)
    lengths = torch.tensor([2.0, 5.0, 3.0])
    expected = (2.0 * 2 / lengths)[index[:, 0]]
    torch.testing.assert_close(buffer.priorities.priorities[index[:, 0]].float(), expected)
    restored = EpisodeReplayBuffer(layout, 10, batch_size=4, prioritized=True, alpha=1.0, priority_eps=0.0)
    restored.load_state_dict(buffer.state_dict())
    assert torch.equal(restored.priorities.priorities, buffer.priorities.priorities)
    with pytest.raises(
        ValueError, match="saved by a prioritized buffer; build this one with prioritized=True"
    ):
        EpisodeReplayBuffer(layout, 10, batch_size=4).load_state_dict(buffer.state_dict())
    with pytest.raises(KeyError, match="no 'td_error'"):
        buffer.update_priority(batch.exclude("td_error"))


@pytest.mark.parametrize("kind", sorted(LOSSES))
def test_the_losses_weigh_each_sequence_by_its_priority_weight(kind):
    loss = LOSSES[kind]()
    rows = _rows()
    plain = loss(rows)["loss_td"]
    ones = rows.clone()
    ones["priority_weight"] = torch.ones(3, 4)
    torch.testing.assert_close(loss(ones)["loss_td"], plain, rtol=0, atol=0)
    first_only = rows.clone()
    first_only["priority_weight"] = torch.tensor([[3.0], [0.0], [0.0]]).expand(3, 4)  # all on row 0 of 3
    torch.testing.assert_close(loss(first_only)["loss_td"], loss(rows[:1])["loss_td"], rtol=1e-6, atol=1e-7)
    bad = rows.clone()
    bad["priority_weight"] = torch.full((3, 4), float("nan"))
    with pytest.raises(ValueError, match="priority weights 'priority_weight' must be finite"):
        loss(bad)
    loss.set_keys(priority_weight=None)
    torch.testing.assert_close(loss(first_only)["loss_td"], plain, rtol=0, atol=0)
