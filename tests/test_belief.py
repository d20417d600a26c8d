"""BeliefUpdater and BeliefLoss: stop-gradients, gradient routing, keys, learning the exact belief update."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from wbu_reference import FixedLatentModel, default_tables, rollout_tensordict, train_belief_on_latent_model

from torchrl_statebelief.modules import WAEMDP, BeliefUpdater
from torchrl_statebelief.objectives import BeliefLoss

SMALL = {"hidden": (16,), "encoder_hidden": (16,), "fused_hidden": (16,), "made_hidden": (16,)}


@pytest.fixture
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _pair(observation_dim=2, num_actions=2, bits=4, state_dim=3):
    torch.manual_seed(0)
    wae = WAEMDP(state_dim, observation_dim, num_actions, bits, **SMALL)
    updater = BeliefUpdater(
        observation_dim, num_actions, wae.event_dim, sub_belief_dim=8, hidden=(16,), made_hidden=(16,)
    )
    return wae, updater


def _rollout(updater: BeliefUpdater, num_envs=4, steps=5, state_dim=3) -> TensorDict:
    observations = torch.randn(num_envs, steps + 1, updater.observation_dim)
    actions = torch.randint(updater.num_actions, (num_envs, steps))
    td = rollout_tensordict(updater, observations, actions)
    states = torch.randn(num_envs, steps + 1, state_dim)
    td["state"] = states[:, :-1]
    td["next", "state"] = states[:, 1:]
    return td


def _grads(module: torch.nn.Module) -> float:
    return sum(float(p.grad.abs().sum()) for p in module.parameters() if p.grad is not None)


# ----------------------------------------------------------------- updater
def test_updater_stops_the_gradient_at_the_previous_sub_belief():
    _, updater = _pair()
    beta = torch.randn(3, 8, requires_grad=True)
    nxt = updater(beta, torch.tensor([0, 1, 1]), torch.randn(3, 2))
    nxt.pow(2).sum().backward()
    assert beta.grad is None
    assert _grads(updater.update_net) > 0
    assert nxt.abs().max() <= 1.0  # tanh


def test_updater_reset_folds_the_first_observation_with_zero_action():
    _, updater = _pair()
    obs = torch.randn(5, 2)
    expected = updater(torch.zeros(5, 8), torch.zeros(5, 2), obs)
    assert torch.allclose(updater.reset(obs), expected)
    assert torch.equal(updater.initial_sub_belief(torch.Size([2])), torch.zeros(2, 8))
    with pytest.raises(ValueError, match="sub_belief"):
        updater(torch.zeros(5, 7), torch.zeros(5, dtype=torch.long), obs)
    with pytest.raises(ValueError, match="action"):
        updater(torch.zeros(5, 8), torch.full((5,), 2), obs)
    with pytest.raises(ValueError, match="next_observation"):
        updater(torch.zeros(5, 8), torch.zeros(5, dtype=torch.long), torch.randn(5, 3))


# -------------------------------------------------------------------- loss
def test_belief_loss_never_updates_the_wae_mdp():
    wae, updater = _pair()
    loss = BeliefLoss(updater, wae, num_previous_samples=4, critic_hidden=(16,))
    out = loss(_rollout(updater))
    total = sum(out[k] for k in out.keys() if k.startswith("loss_"))
    total.backward()
    assert all(p.grad is None for p in wae.parameters())
    assert _grads(updater.update_net) > 0 and _grads(updater.belief_head) > 0
    assert _grads(loss.transition_critic) > 0


def test_minimiser_and_critic_gradients_are_separate():
    wae, updater = _pair()
    loss = BeliefLoss(updater, wae, num_previous_samples=4, critic_hidden=(16,))
    out = loss(_rollout(updater))
    BeliefLoss.minimizer_objective(out).backward(retain_graph=True)
    assert all(p.grad is None for p in loss.maximizer_parameters())
    assert _grads(updater) > 0
    for p in updater.parameters():
        p.grad = None
    out["loss_critic"].backward()
    assert all(p.grad is None for p in updater.parameters())
    assert all(p.grad is None for p in wae.parameters())
    assert {id(p) for p in loss.minimizer_parameters()} == {id(p) for p in updater.parameters()}
    # the latent model is held, not registered: an optimizer on loss.parameters() cannot step it
    assert {id(p) for p in loss.parameters()}.isdisjoint({id(p) for p in wae.parameters()})
    assert not any(k.startswith("wae_mdp") for k in loss.state_dict())


def test_kl_gradient_reaches_phi_only_through_the_recomputed_next_sub_belief():
    wae, updater = _pair()
    loss = BeliefLoss(updater, wae, num_previous_samples=4, reward_coef=0.0, transition_coef=0.0)
    td = _rollout(updater)
    td["sub_belief"] = td["sub_belief"].clone().requires_grad_(True)  # a stored β_t that still had a graph
    loss(td)["loss_belief"].backward()
    assert td["sub_belief"].grad is None
    assert _grads(updater.update_net) > 0
    assert loss.transition_critic is None and loss.maximizer_parameters() == []


def test_regularizers_train_phi_through_rows_linked_in_time():
    wae, updater = _pair()
    loss = BeliefLoss(updater, wae, num_previous_samples=4, critic_hidden=(16,), transition_coef=0.0)
    td = _rollout(updater)
    td["is_init"] = torch.zeros_like(td["is_init"])  # no reset term: only the time links give β_t a gradient
    loss(td)["loss_reward_regularizer"].backward()
    linked = _grads(updater.update_net)
    assert linked > 0 and _grads(updater.belief_head) > 0
    for p in updater.parameters():
        p.grad = None
    loss(td.reshape(-1).flip(0))["loss_reward_regularizer"].backward()  # no row follows its predecessor
    assert _grads(updater.update_net) == 0
    assert _grads(updater.belief_head) > 0


def test_normalizing_term_has_no_gradient_and_shifts_the_value():
    wae, updater = _pair()
    td = _rollout(updater)
    with_term = BeliefLoss(updater, wae, num_previous_samples=8, reward_coef=0.0, transition_coef=0.0)
    without = BeliefLoss(
        updater, wae, num_previous_samples=8, reward_coef=0.0, transition_coef=0.0, normalizing_term=False
    )
    torch.manual_seed(0)
    a = with_term(td)
    torch.manual_seed(0)
    b = without(td)
    assert a["belief_normalizer"] != 0 and b["belief_normalizer"] == 0
    assert a["loss_belief"].item() == pytest.approx(
        (b["loss_belief"] + a["belief_normalizer"]).item(), rel=1e-4
    )


def test_keys_missing_and_renamed():
    wae, updater = _pair()
    loss = BeliefLoss(updater, wae, num_previous_samples=4, critic_hidden=(8,))
    td = _rollout(updater)
    for key in ["sub_belief", ("next", "observation"), "is_init", "state"]:
        with pytest.raises(KeyError) as info:
            loss(td.exclude(key))
        assert repr(key) in info.value.args[0]
    renamed = td.clone().rename_key_("sub_belief", "beta")
    renamed.rename_key_(("next", "sub_belief"), ("next", "beta"))
    loss.set_keys(sub_belief="beta")
    assert "beta" in loss.in_keys
    assert torch.isfinite(loss(renamed)["loss_belief"])
    no_init = BeliefLoss(
        updater, wae, num_previous_samples=4, reward_coef=0.0, transition_coef=0.0, initial_terms=False
    )
    assert torch.isfinite(no_init(td.exclude("is_init", "state", ("next", "state")))["loss_belief"])


def test_size_mismatches_are_reported():
    wae, _ = _pair()
    with pytest.raises(ValueError, match="event_dim"):
        BeliefLoss(
            BeliefUpdater(2, 2, wae.event_dim + 1, sub_belief_dim=4, hidden=(4,), made_hidden=(4,)), wae
        )
    _, updater = _pair()
    td = _rollout(updater)
    td["sub_belief"] = torch.zeros(4, 5, 3)
    with pytest.raises(ValueError, match="sub_belief"):
        BeliefLoss(updater, wae, num_previous_samples=2)(td)


# ------------------------------------------------------------ learning check
# Tiny latent POMDPs (FixedLatentModel: P̄ an AR relaxed Bernoulli fitted to a ring table, λ_P = 0.2,
# Ō = N(2z - 1, 0.8² I)), belief temperature 0.5. Total variation between the zero-temperature belief
# b̄(β_t) and the exact posterior, held-out episodes, t = 0..4 (measured, 2-core CPU):
#   2 bits, 200 steps: 0.086 / 0.087 (seeds 0, 1); 600 steps: 0.061. Untrained 0.64, prior predictive 0.62.
#   3 bits, 1000 steps: 0.118; 2000 steps: 0.107. Untrained 0.77, prior predictive 0.75.
def test_belief_learns_the_exact_latent_belief_update_two_bits(one_thread):
    model = FixedLatentModel(*default_tables(4), temperature=0.2, sigma=0.8)
    result = train_belief_on_latent_model(model, 200, belief_temperature=0.5, seed=0)
    assert result["tv_untrained"] > 0.5 and result["tv_prior"] > 0.5
    assert result["tv"] < 0.13, result
    assert max(result["tv_by_step"]) < 0.16, result


@pytest.mark.slow
def test_belief_learns_the_exact_latent_belief_update_three_bits(one_thread):
    model = FixedLatentModel(*default_tables(8), temperature=0.2, sigma=0.8)
    result = train_belief_on_latent_model(model, 2000, belief_temperature=0.5, seed=0)
    assert result["tv_prior"] > 0.6
    assert result["tv"] < 0.15, result


def _matching_belief(wae: WAEMDP, updater: BeliefUpdater) -> None:
    """Makes P̄ ignore its context, Ō ignore the latent state, and b̄ = P̄ for every β."""
    with torch.no_grad():
        wae.transition.context_layer.weight.zero_()
        for net in (wae.observation_decoder, wae.observation_variance):
            net[-1].weight.zero_()
        head, source = updater.belief_head, wae.transition
        head.context_layer.weight.zero_()
        head.context_layer.bias.copy_(source.context_layer.bias)
        head.event_layer.weight.copy_(source.event_layer.weight)
        for mine, theirs in zip(
            [*head.hidden_layers, head.output_layer],
            [*source.hidden_layers, source.output_layer],
            strict=True,
        ):
            mine.weight.copy_(theirs.weight)
            mine.bias.copy_(theirs.bias)


def test_the_kl_of_eq_5_13_is_zero_when_the_belief_is_the_exact_update_and_positive_otherwise():
    # P̄(· | z, a) = D for every (z, a) and Ō(o | z) independent of z: the exact update is D itself
    torch.manual_seed(0)
    wae = WAEMDP(3, 2, 2, 4, **SMALL, transition_temperature=0.5)
    updater = BeliefUpdater(
        2, 2, wae.event_dim, sub_belief_dim=8, hidden=(16,), made_hidden=(16,), temperature=0.5
    )
    _matching_belief(wae, updater)
    loss = BeliefLoss(
        updater, wae, num_belief_samples=64, num_previous_samples=4, reward_coef=0.0, transition_coef=0.0
    )
    td = _rollout(updater)
    out = loss(td)
    assert abs(out["loss_belief"].item()) < 1e-4
    # the normalising term is then log Ō(o'), averaged over the step rows and the reset rows
    model_obs = wae.observation_distribution(wae.reset_latent())
    first = td["observation"][td["is_init"][..., 0]]
    expected = torch.cat(
        [model_obs.log_prob(td["next", "observation"].reshape(-1, 2)), model_obs.log_prob(first)]
    )
    assert out["belief_normalizer"].item() == pytest.approx(expected.mean().item(), rel=1e-5)
    # shift b̄'s logits: the estimate is the MC KL(b̄ || D) > 0
    with torch.no_grad():
        updater.belief_head.output_layer.bias.add_(1.5)
    loss.num_belief_samples = 512
    estimate = loss(td)["loss_belief"].item()
    q = updater.belief(torch.zeros(8))
    z = q.sample((20000,))
    reference = (
        (q.log_prob(z) - wae.transition_distribution(wae.reset_latent(), torch.zeros(2)).log_prob(z))
        .mean()
        .item()
    )
    assert reference > 0.3
    assert estimate == pytest.approx(reference, rel=0.1)


# ------------------------------------------------------- observation term
class _VagueWhereBitsAreOne(torch.nn.Module):
    """Ō(o | z) = N(0, (0.1 + 3 z_0)² I): the mean ignores z, the variance grows with the first bit."""

    observation_dim = 2

    def observation_distribution(self, latent, *, detach_parameters=False):
        from torch.distributions import Independent, Normal

        scale = (0.1 + 3.0 * latent[..., :1]).expand(*latent.shape[:-1], self.observation_dim)
        mean = (0.0 * latent[..., 1:2]).expand_as(scale)  # on the graph of z, with a zero derivative
        return Independent(Normal(mean, scale), 1)


def test_the_observation_term_stops_the_gradient_at_the_variance():
    # the authors' observation filter: N(o; Ō_μ(z), sg Ō_σ²(z)). With a z-independent mean the term's gradient
    # w.r.t. z is then exactly 0; with the variance's gradient it pulls z to where Ō is vague (the failure on
    # RepeatPrevious, docs/wbu.md). The value is the same either way: log N by hand.
    wae, updater = _pair()
    loss = BeliefLoss(updater, wae, reward_coef=0.0, transition_coef=0.0)
    loss.__dict__["wae_mdp"] = _VagueWhereBitsAreOne()
    z = torch.tensor([[0.2, 0.7, 0.0], [0.9, 0.1, 0.0]], requires_grad=True)
    o = torch.tensor([[1.0, -2.0], [0.5, 0.0]])
    sigma = 0.1 + 3.0 * z.detach()[:, :1]
    by_hand = (-0.5 * (o / sigma) ** 2 - sigma.log() - 0.5 * torch.log(torch.tensor(2 * torch.pi))).sum(-1)
    stopped = loss._log_observation(z, o)
    assert torch.allclose(stopped, by_hand)
    stopped.sum().backward()
    assert torch.equal(z.grad, torch.zeros_like(z))
    loss.observation_variance_gradient = True
    z.grad = None
    with_variance = loss._log_observation(z, o)
    assert torch.allclose(with_variance, by_hand)
    with_variance.sum().backward()
    # d/dσ log N = Σ_i (o_i² / σ³ - 1 / σ), dσ/dz_0 = 3
    expected = 3.0 * ((o**2).sum(-1) / sigma[:, 0] ** 3 - 2.0 / sigma[:, 0])
    assert torch.allclose(z.grad[:, 0], expected)
    # normalised by the observation size (the authors' normalize_log_obs_filter)
    loss.normalize_observation_log_prob = True
    assert torch.allclose(loss._log_observation(z, o), by_hand / 2)


def test_the_kl_estimate_is_not_negative_on_average_for_a_known_pair(one_thread):
    # A real latent POMDP (FixedLatentModel: 2 bits, P̄ fitted to a ring, Ō(o | z) = N(2z - 1, 0.8² I)) and a
    # belief trained close to its posterior (TV ≈ 0.09). The estimate of Eq. 5.13 is KL(b̄_{t+1} || posterior)
    # >= 0 plus the MC errors of the two log-mean-exps; with many samples its mean must not be negative.
    # Measured: 0.98 (log Ō), 1.18 (log Ō / d, the tempered posterior); -0.14 when the likelihood is scaled in
    # the KL term and not in the normalising term -- the kind of inconsistency that lets a belief score below
    # the posterior.
    model = FixedLatentModel(*default_tables(4), temperature=0.2, sigma=0.8)
    updater = train_belief_on_latent_model(model, 200, belief_temperature=0.5, seed=0)["updater"]
    observations, actions, _ = model.sample_episodes(16, 3, torch.Generator().manual_seed(1))
    td = rollout_tensordict(updater, observations, actions)
    for normalize in (False, True):
        loss = BeliefLoss(
            updater,
            model,
            num_belief_samples=64,
            num_previous_samples=128,
            reward_coef=0.0,
            transition_coef=0.0,
            normalize_observation_log_prob=normalize,
        )
        with torch.no_grad():
            estimates = torch.stack([loss(td)["belief_kl"] for _ in range(4)])
        assert estimates.mean() > 0.3, (normalize, estimates)
