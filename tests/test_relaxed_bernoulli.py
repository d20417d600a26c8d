"""AutoregressiveRelaxedBernoulli: exact density (normalised, binary concrete), gradients, hard bits."""

from __future__ import annotations

import itertools
import math

import pytest
import torch

from torchrl_statebelief.modules import AutoregressiveRelaxedBernoulli, binary_concrete_log_prob
from torchrl_statebelief.modules.relaxed_bernoulli import logistic_noise


def _made(
    d: int, context_dim: int, *, temperature: float, hidden=(16, 16), seed: int = 0, scale: float = 1.0
):
    torch.manual_seed(seed)
    made = AutoregressiveRelaxedBernoulli(d, context_dim, hidden=hidden, temperature=temperature).double()
    with torch.no_grad():
        for p in made.parameters():
            p.mul_(scale)
    return made


def _hand_density(y: torch.Tensor, logit: float, lam: float) -> torch.Tensor:
    """Maddison et al. (2017), Eq. 2 for n = 2 written for one relaxed bit.

    ``λ α y^{-λ-1}(1-y)^{-λ-1} / (α y^{-λ} + (1-y)^{-λ})²``.
    """
    alpha = math.exp(logit)
    return (
        lam * alpha * y ** (-lam - 1) * (1 - y) ** (-lam - 1) / (alpha * y ** (-lam) + (1 - y) ** (-lam)) ** 2
    )


@pytest.mark.parametrize("lam", [0.3, 0.67, 1.5])
def test_one_bit_density_integrates_to_one(lam):
    made = _made(1, 3, temperature=lam)
    dist = made(torch.randn(3, dtype=torch.float64))
    # in logit space u (y = sigmoid(u)), where the density is smooth: ∫ q(σ(u)) σ'(u) du
    u = torch.linspace(-80.0, 80.0, 40001, dtype=torch.float64)
    jacobian = torch.sigmoid(u) * torch.sigmoid(-u)  # dy/du, exact in the tails too
    integrand = dist.log_prob_logit(u[:, None]).exp() * jacobian
    assert torch.trapezoid(integrand, u).item() == pytest.approx(1.0, abs=1e-6)
    if lam > 1:  # bounded density on (0, 1): a plain midpoint rule on the unit interval
        n = 200000
        mid = (torch.arange(n, dtype=torch.float64) + 0.5) / n
        assert (dist.log_prob(mid[:, None]).exp().mean()).item() == pytest.approx(1.0, abs=1e-4)


@pytest.mark.parametrize("lam", [0.5, 1.0])
def test_two_bit_autoregressive_density_integrates_to_one(lam):
    made = _made(2, 2, temperature=lam, scale=2.0)
    dist = made(torch.tensor([0.3, -1.2], dtype=torch.float64))
    u = torch.linspace(-50.0, 50.0, 701, dtype=torch.float64)
    uu = torch.stack(torch.meshgrid(u, u, indexing="ij"), -1)  # [n, n, 2]
    jacobian = (torch.sigmoid(uu) * torch.sigmoid(-uu)).prod(-1)
    integrand = dist.log_prob_logit(uu).exp() * jacobian
    total = torch.trapezoid(torch.trapezoid(integrand, u, dim=1), u, dim=0).item()
    assert total == pytest.approx(1.0, abs=1e-4)
    # the second bit really depends on the first (else this would be a product of marginals)
    logits = dist.logits(torch.tensor([[0.05, 0.5], [0.95, 0.5]], dtype=torch.float64))
    assert abs(logits[0, 1] - logits[1, 1]).item() > 0.1


def test_log_prob_is_the_binary_concrete_density_for_a_fixed_logit():
    made = _made(1, 0, temperature=0.4)
    with torch.no_grad():
        made.output_layer.weight.zero_()
        made.output_layer.bias.fill_(0.8)  # logit 0.8 whatever the input
    dist = made(torch.zeros(0, dtype=torch.float64))
    y = torch.tensor([0.01, 0.2, 0.5, 0.77, 0.999], dtype=torch.float64)
    expected = _hand_density(y, 0.8, 0.4)
    assert torch.allclose(dist.log_prob(y[:, None]).exp(), expected, rtol=1e-10)
    assert torch.allclose(
        binary_concrete_log_prob(y, torch.tensor(0.8, dtype=torch.float64), 0.4).exp(), expected
    )
    reference = torch.distributions.RelaxedBernoulli(
        torch.tensor(0.4, dtype=torch.float64), logits=torch.tensor(0.8)
    )
    assert torch.allclose(dist.log_prob(y[:, None]), reference.log_prob(y), rtol=1e-8)


def test_joint_density_is_the_product_of_autoregressive_conditionals():
    made = _made(3, 2, temperature=0.6, scale=2.0)
    dist = made(torch.randn(4, 2, dtype=torch.float64))
    y = dist.rsample((5,)).detach()
    by_bit = 0.0
    for i in range(3):
        # the logit of bit i computed from y_<i only (later bits replaced by arbitrary values)
        masked = torch.cat([y[..., :i], torch.rand_like(y[..., i:])], -1)
        by_bit = by_bit + binary_concrete_log_prob(y[..., i], dist.logits(masked)[..., i], 0.6)
    assert torch.allclose(dist.log_prob(y), by_bit)


def test_logits_are_autoregressive():
    made = _made(4, 3, temperature=0.5, scale=3.0)
    dist = made(torch.randn(3, dtype=torch.float64))
    base = torch.rand(4, dtype=torch.float64)
    for j in range(4):
        changed = base.clone()
        changed[j] = 1.0 - changed[j]
        delta = (dist.logits(changed) - dist.logits(base)).abs()
        assert torch.all(delta[: j + 1] == 0), f"logits 0..{j} must not read bit {j}"
        if j < 3:
            assert delta[j + 1 :].max() > 0, "later logits read earlier bits"


def test_rsample_carries_gradients_to_context_and_weights():
    made = AutoregressiveRelaxedBernoulli(3, 4, hidden=(16,), temperature=0.5)
    context = torch.randn(6, 4, requires_grad=True)
    dist = made(context)
    y, log_q = dist.rsample_with_log_prob((2,))
    assert y.shape == (2, 6, 3) and log_q.shape == (2, 6)
    (y * torch.arange(1.0, 4.0)).sum().backward()
    assert context.grad is not None and context.grad.abs().sum() > 0
    assert made.output_layer.weight.grad.abs().sum() > 0
    assert made.context_layer.weight.grad.abs().sum() > 0


def test_detached_parameters_pass_gradients_to_the_context_only():
    made = AutoregressiveRelaxedBernoulli(2, 3, hidden=(8,), temperature=0.5)
    context = torch.randn(5, 3, requires_grad=True)
    dist = made(context, detach_parameters=True)
    value = torch.rand(5, 2, requires_grad=True)
    (dist.rsample().sum() + dist.log_prob(value).sum()).backward()
    assert all(p.grad is None for p in made.parameters())
    assert context.grad.abs().sum() > 0 and value.grad.abs().sum() > 0


def test_log_prob_logit_matches_log_prob_and_stays_finite_where_float32_saturates():
    made = _made(2, 1, temperature=0.2, scale=2.0)
    dist = made(torch.ones(3, 1, dtype=torch.float64))
    u, log_q = dist.rsample_with_log_prob((400,), logit=True)
    representable = (u.abs() < 15).all(-1)  # past ~37, sigmoid(u) rounds to 1 even in float64
    assert representable.sum() > 10 and (~representable).sum() > 10
    assert torch.allclose(log_q[representable], dist.log_prob(torch.sigmoid(u))[representable], atol=1e-6)
    assert torch.isfinite(log_q).all()
    made32 = made.float()
    dist32 = made32(torch.ones(3, 1))
    big = torch.full((3, 2), 40.0)  # sigmoid(40) == 1 in float32
    assert torch.isfinite(dist32.log_prob_logit(big)).all()


def test_hard_samples_have_the_autoregressive_bit_probabilities():
    torch.manual_seed(3)
    made = _made(2, 1, temperature=0.5, hidden=(8,), seed=3, scale=3.0)
    dist = made(torch.ones(1, dtype=torch.float64))
    bits = dist.sample_hard((40000,))
    assert set(bits.unique().tolist()) <= {0.0, 1.0}
    first = torch.sigmoid(dist.logits(torch.zeros(2, dtype=torch.float64))[0]).item()
    second = [
        torch.sigmoid(dist.logits(torch.tensor([v, 0.0], dtype=torch.float64))[1]).item() for v in (0.0, 1.0)
    ]
    assert abs(second[0] - second[1]) > 0.2, "the test needs a real dependence of bit 1 on bit 0"
    tol = 4 * math.sqrt(0.25 / 40000)
    assert bits[:, 0].mean().item() == pytest.approx(first, abs=tol)
    for v in (0, 1):
        rows = bits[:, 0] == v
        assert bits[rows, 1].mean().item() == pytest.approx(
            second[v], abs=4 * math.sqrt(0.25 / int(rows.sum()))
        )
    # and the enumerated zero-temperature distribution sums to one and matches the frequencies
    every = torch.tensor(list(itertools.product([0.0, 1.0], repeat=2)), dtype=torch.float64)
    probs = dist.log_prob_hard(every).exp()
    assert probs.sum().item() == pytest.approx(1.0, abs=1e-12)
    freq = torch.stack([((bits == row).all(-1)).double().mean() for row in every])
    assert torch.allclose(freq, probs, atol=0.015)


def test_relaxed_first_bit_exceeds_one_half_with_probability_sigmoid_logit():
    made = _made(2, 2, temperature=0.67, seed=5, scale=2.0)
    dist = made(torch.tensor([0.5, -0.5], dtype=torch.float64))
    y = dist.sample((40000,))
    p = torch.sigmoid(dist.logits(torch.zeros(2, dtype=torch.float64))[0]).item()
    assert (y[:, 0] > 0.5).double().mean().item() == pytest.approx(p, abs=0.01)


def test_shape_errors_are_clear():
    made = AutoregressiveRelaxedBernoulli(3, 2, hidden=(4,), temperature=0.5)
    with pytest.raises(ValueError, match=r"context of shape \[\*B, 2\]"):
        made(torch.zeros(5, 3))
    with pytest.raises(ValueError, match="event size 3"):
        made(torch.zeros(2)).log_prob(torch.zeros(2))
    with pytest.raises(ValueError, match="temperature"):
        AutoregressiveRelaxedBernoulli(3, 2, temperature=0.0)
    with pytest.raises(ValueError, match="event_dim"):
        AutoregressiveRelaxedBernoulli(0, 2, temperature=1.0)


def test_logit_clip_bounds_every_logit_and_keeps_the_distribution_normalised():
    torch.manual_seed(0)
    made = AutoregressiveRelaxedBernoulli(3, 2, hidden=(8,), temperature=0.5, logit_clip=2.0).double()
    with torch.no_grad():
        made.output_layer.bias.fill_(50.0)  # raw logits far beyond the clip
    dist = made(torch.randn(4, 2, dtype=torch.float64))
    every = torch.tensor(list(itertools.product([0.0, 1.0], repeat=3)), dtype=torch.float64)
    logits = dist.logits(every[:, None].expand(8, 4, 3))
    assert logits.abs().max() <= 2.0 and logits.min() > 1.9  # 2 tanh(~50 / 2): 2 in float64, never past it
    assert torch.allclose(
        dist.log_prob_hard(every[:, None].expand(8, 4, 3)).exp().sum(0), torch.ones(4, dtype=torch.float64)
    )
    y, log_q = dist.rsample_with_log_prob((5,))
    assert torch.allclose(log_q, dist.log_prob(y))
    raw = AutoregressiveRelaxedBernoulli(3, 2, hidden=(8,), temperature=0.5)
    with torch.no_grad():
        raw.output_layer.bias.fill_(50.0)
    assert raw(torch.randn(4, 2)).logits(torch.zeros(4, 3)).min() > 40.0
    with pytest.raises(ValueError, match="logit_clip"):
        AutoregressiveRelaxedBernoulli(3, 2, hidden=(8,), temperature=0.5, logit_clip=0.0)


def _bit_by_bit(dist, sample_shape: torch.Size, hard: bool) -> torch.Tensor:
    """The reference sampler: one full network pass (``logits``) per bit, the same random draws in order."""
    shape = torch.Size(sample_shape) + dist.batch_shape
    bits = []
    for i in range(dist.event_shape[0]):
        value = torch.cat([*bits, dist._context_term.new_zeros(*shape, dist.event_shape[0] - i)], dim=-1)
        logit = dist.logits(value)[..., i : i + 1]
        if hard:
            bits.append(torch.bernoulli(torch.sigmoid(logit)))
        else:
            bits.append(torch.sigmoid((logit + logistic_noise(logit.shape, logit)) / dist.temperature))
    return torch.cat(bits, -1)


@pytest.mark.parametrize(
    "event_dim, hidden, context_dim, clip",
    [(19, (32, 32), 6, None), (5, (16,), 3, 7.0), (7, (4, 6), 0, None), (3, (8, 8, 8), 2, 7.0)],
)
def test_sampling_computes_each_degree_once_and_equals_one_pass_per_bit(event_dim, hidden, context_dim, clip):
    # (7, (4, 6)): fewer hidden units than bits, so some degrees have no unit
    made = AutoregressiveRelaxedBernoulli(
        event_dim, context_dim, hidden=hidden, temperature=0.5, logit_clip=clip
    ).double()
    context = torch.randn(5, context_dim, dtype=torch.float64, requires_grad=True)
    dist = made(context)
    for hard in (False, True):
        torch.manual_seed(3)
        fast = dist.sample_hard((2,)) if hard else dist.rsample((2,))
        torch.manual_seed(3)
        reference = _bit_by_bit(dist, torch.Size([2]), hard)
        torch.testing.assert_close(fast, reference, rtol=0, atol=1e-12)
    weights = torch.randn(2, 5, event_dim, dtype=torch.float64)
    torch.manual_seed(4)
    fast_grads = torch.autograd.grad(
        (dist.rsample((2,)) * weights).sum(),
        [context, *made.parameters()],
        allow_unused=True,
        retain_graph=True,
    )
    torch.manual_seed(4)
    reference_grads = torch.autograd.grad(
        (_bit_by_bit(dist, torch.Size([2]), False) * weights).sum(),
        [context, *made.parameters()],
        allow_unused=True,
    )
    for fast_grad, reference_grad in zip(fast_grads, reference_grads, strict=True):
        if reference_grad is None:
            assert fast_grad is None or not fast_grad.any()
        else:
            torch.testing.assert_close(fast_grad, reference_grad, rtol=1e-9, atol=1e-12)


def test_sampling_buffers_follow_the_module_and_stay_out_of_the_state_dict():
    made = AutoregressiveRelaxedBernoulli(4, 2, hidden=(8, 8), temperature=0.5)
    assert not any("unit_order" in key for key in made.state_dict())
    assert made.double()(torch.zeros(3, 2, dtype=torch.float64)).rsample().dtype == torch.float64
