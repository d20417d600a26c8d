"""WAE-MDP components and WAEMDPLoss: gradient penalty and routing, keys, n_critic, a short learning run."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import InitTracker, TransformedEnv

from torchrl_statebelief.envs import TabularPOMDPEnv
from torchrl_statebelief.modules import WAEMDP, LipschitzCritic
from torchrl_statebelief.objectives import WAEMDPLoss, gradient_penalty
from torchrl_statebelief.pomdp import TabularPOMDP


@pytest.fixture
def one_thread():
    """Learning checks run on one torch thread (the machine is shared); restored afterwards."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


SMALL = {"hidden": (16,), "encoder_hidden": (16,), "fused_hidden": (16,), "made_hidden": (16,)}


def _wae(state_dim=3, observation_dim=4, num_actions=2, bits=5, **kwargs) -> WAEMDP:
    return WAEMDP(state_dim, observation_dim, num_actions, bits, **{**SMALL, **kwargs})


def _batch(n=12, state_dim=3, observation_dim=4, num_actions=2, *, init=True) -> TensorDict:
    data = {
        "state": torch.randn(n, state_dim),
        "observation": torch.randn(n, observation_dim),
        "action": torch.randint(num_actions, (n,)),
        "next": {
            "state": torch.randn(n, state_dim),
            "observation": torch.randn(n, observation_dim),
            "reward": torch.randn(n, 1),
        },
    }
    if init:
        flags = torch.zeros(n, 1, dtype=torch.bool)
        flags[::3] = True
        data["is_init"] = flags
    return TensorDict(data, [n])


# ---------------------------------------------------------------- the penalty
def test_gradient_penalty_is_zero_for_a_unit_norm_linear_critic_and_positive_otherwise():
    torch.manual_seed(0)
    real, fake = torch.randn(64, 3), torch.randn(64, 3)
    critic = torch.nn.Linear(3, 1)
    with torch.no_grad():
        critic.weight.copy_(torch.tensor([[2.0, -1.0, 2.0]]) / 3.0)  # unit norm: 1-Lipschitz, gradient norm 1
    assert gradient_penalty(critic, real, fake).item() == pytest.approx(0.0, abs=1e-12)
    with torch.no_grad():
        critic.weight.mul_(0.5)  # gradient norm 0.5 everywhere: penalty (0.5 - 1)^2
    assert gradient_penalty(critic, real, fake).item() == pytest.approx(0.25, rel=1e-6)
    with torch.no_grad():
        critic.weight.mul_(6.0)  # norm 3
    assert gradient_penalty(critic, real, fake).item() == pytest.approx(4.0, rel=1e-6)
    mlp_critic = LipschitzCritic(3, hidden=(8,))
    assert gradient_penalty(mlp_critic, real, fake).item() > 0


def test_gradient_penalty_trains_the_critic_only_and_works_under_no_grad():
    critic = LipschitzCritic(2, context_dim=1, hidden=(8,))
    real = torch.randn(10, 2, requires_grad=True)
    fake = torch.randn(10, 2, requires_grad=True)
    gp = gradient_penalty(critic, real, fake, torch.ones(10, 1))
    gp.backward()
    assert real.grad is None and fake.grad is None
    assert sum(p.grad is not None and bool(p.grad.abs().sum() > 0) for p in critic.parameters()) >= 2
    with torch.no_grad():
        assert gradient_penalty(critic, real, fake, torch.ones(10, 1)).item() >= 0


# --------------------------------------------------------------- components
def test_encoder_relaxed_bits_hard_bits_and_reset_bit():
    wae = _wae()
    state, obs = torch.randn(7, 3), torch.randn(7, 4)
    logits = wae.encode_logits(state, obs)
    relaxed = wae.encode(state, obs, hard=False)
    assert torch.allclose(relaxed[:, :-1], torch.sigmoid(2 * logits / wae.encoder_temperature))
    assert torch.equal(wae.encode(state, obs, hard=True)[:, :-1], (logits > 0).float())
    assert (relaxed[:, -1] == 0).all()
    wae.eval()
    assert set(wae.encode(state, obs).unique().tolist()) <= {0.0, 1.0}
    assert wae.reset_latent(torch.Size([2]))[:, -1].tolist() == [1.0, 1.0]


def test_transition_logit_clip_bounds_the_transitions_logits_only():
    raw, clipped = _wae(), _wae(transition_logit_clip=2.0)
    clipped.load_state_dict(raw.state_dict())
    with torch.no_grad():
        for wae in (raw, clipped):
            wae.transition.output_layer.bias.fill_(30.0)
            wae.prior.output_layer.bias.fill_(30.0)
    z, action, bits = raw.reset_latent(torch.Size([3])), torch.tensor([0, 1, 1]), torch.zeros(3, 4)
    raw_logits = raw.transition_distribution(z, action).logits(bits)
    clipped_logits = clipped.transition_distribution(z, action).logits(bits)
    assert raw_logits.min() > 20.0
    assert torch.allclose(clipped_logits, 2.0 * torch.tanh(raw_logits / 2.0))
    assert torch.equal(
        raw.prior_distribution(torch.Size([3])).logits(bits),
        clipped.prior_distribution(torch.Size([3])).logits(bits),
    )  # the prior stays raw


def test_tabular_indices_are_one_hot_encoded():
    wae = _wae(state_dim=5, observation_dim=3)
    by_index = wae.encode(torch.tensor([4, 0]), torch.tensor([1, 2]), hard=False)
    by_vector = wae.encode(torch.eye(5)[[4, 0]], torch.eye(3)[[1, 2]], hard=False)
    assert torch.allclose(by_index, by_vector)
    with pytest.raises(ValueError, match="state"):
        wae.encode(torch.randn(2, 4), torch.randn(2, 3))


def test_observation_model_variance_is_floored():
    wae = _wae(min_observation_variance=0.01)
    with torch.no_grad():
        wae.observation_variance[-1].bias.fill_(-50.0)
    z = wae.encode(torch.randn(4, 3), torch.randn(4, 4))
    var = wae.observation_var(z)
    assert (var >= 0.01).all() and torch.allclose(var, torch.full_like(var, 0.01), atol=1e-6)
    dist = wae.observation_distribution(z)
    assert dist.event_shape == (4,) and dist.log_prob(torch.randn(4, 4)).shape == (4,)


# -------------------------------------------------------------------- loss
def test_loss_outputs_and_gradient_routing():
    torch.manual_seed(0)
    wae = _wae()
    loss = WAEMDPLoss(wae, critic_hidden=(16,))
    out = loss(_batch())
    assert set(loss.out_keys) == set(out.keys())
    for key in loss.out_keys:
        assert out[key].shape == () and torch.isfinite(out[key])
    critics = loss.maximizer_parameters()
    model = loss.minimizer_parameters()
    assert {id(p) for p in critics}.isdisjoint({id(p) for p in model})
    assert len(model) + len(critics) == len(list(loss.parameters()))

    # the minimiser's terms reach every WAE-MDP component and no critic
    WAEMDPLoss.minimizer_objective(out).backward(retain_graph=True)
    assert all(p.grad is None for p in critics)
    for name in (
        "encoder",
        "transition",
        "prior",
        "reward_model",
        "state_decoder",
        "observation_decoder",
        "observation_variance",
        "latent_policy",
    ):
        grads = [p.grad for p in getattr(wae, name).parameters()]
        assert any(g is not None and g.abs().sum() > 0 for g in grads), name
    for p in model:
        p.grad = None
    # the critic's loss reaches the critics only
    WAEMDPLoss.maximizer_objective(out).backward()
    assert all(p.grad is None for p in model)
    assert all(p.grad is not None for p in critics)


def test_transition_likelihood_term_is_the_hard_codes_nll_of_every_pair():
    torch.manual_seed(0)
    wae = _wae(encoder_relaxation="straight_through")
    td = _batch()
    assert "loss_transition_nll" not in WAEMDPLoss(wae, critic_hidden=(16,))(td).keys()  # off by default
    loss = WAEMDPLoss(wae, critic_hidden=(16,), transition_likelihood_coef=0.5)
    out = loss(td)
    assert set(loss.out_keys) == set(out.keys())
    # by hand: the data pairs (z, a) -> z', then the reset pairs z_I --0--> z of the is_init rows
    z = wae.encode(td["state"], td["observation"], hard=True)
    z_next = wae.encode(td["next", "state"], td["next", "observation"], hard=True)
    first = td["is_init"].squeeze(-1)
    latents = torch.cat([z, wae.reset_latent(torch.Size([int(first.sum())]))])
    # the reset transition's action is the zero vector, not action 0
    actions = torch.cat(
        [torch.nn.functional.one_hot(td["action"], 2).float(), torch.zeros(int(first.sum()), 2)]
    )
    targets = torch.cat([z_next[:, :-1], z[first][:, :-1]])
    expected = -wae.transition_distribution(latents, actions).log_prob_hard(targets).mean()
    assert torch.allclose(out["loss_transition_nll"], 0.5 * expected, atol=1e-5)
    # it is a minimiser term: P̄ and the encoder (through P̄'s context) get its gradient, no critic does
    assert torch.allclose(
        WAEMDPLoss.minimizer_objective(out),
        sum(out[k] for k in (*WAEMDPLoss.MINIMIZER_KEYS, "loss_transition_nll")),
    )
    out["loss_transition_nll"].backward()
    assert wae.transition.output_layer.weight.grad.abs().sum() > 0
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in wae.encoder.parameters())
    assert all(p.grad is None for p in loss.maximizer_parameters())
    with pytest.raises(ValueError, match="transition_likelihood_coef"):
        WAEMDPLoss(wae, transition_likelihood_coef=-1.0)


def test_logistic_encoder_draws_relaxed_bernoulli_bits():
    torch.manual_seed(0)
    wae = _wae(encoder_relaxation="logistic", encoder_temperature=0.5)
    state, observation = torch.randn(1, 3), torch.randn(1, 4)
    with torch.no_grad():
        wae.encoder.fused[-1].weight.zero_()
        wae.encoder.fused[-1].bias.copy_(torch.tensor([0.0, 8.0, -8.0, 1.0]))
    z = wae.encode(state.expand(20000, 3), observation.expand(20000, 4), hard=False)
    assert (z[:, -1] == 0).all() and z.requires_grad
    # P(sigmoid((x + L) / λ) > 1/2) = P(L > -x) = sigmoid(x)
    above = (z[:, :-1] > 0.5).float().mean(0)
    assert torch.allclose(above, torch.sigmoid(torch.tensor([0.0, 8.0, -8.0, 1.0])), atol=0.015)
    assert not torch.equal(
        wae.encode(state, observation, hard=False), wae.encode(state, observation, hard=False)
    )
    assert torch.equal(wae.encode(state, observation, hard=True)[0, :-1], torch.tensor([0.0, 1.0, 0.0, 1.0]))
    deterministic = _wae()
    assert torch.equal(
        deterministic.encode(state, observation, hard=False),
        deterministic.encode(state, observation, hard=False),
    )
    with pytest.raises(ValueError, match="encoder_relaxation"):
        _wae(encoder_relaxation="gumbel")


def test_straight_through_encoder_is_hard_forward_with_the_sigmoid_gradient():
    torch.manual_seed(0)
    wae = _wae(encoder_relaxation="straight_through", encoder_temperature=0.5)
    state, observation = torch.randn(6, 3), torch.randn(6, 4)
    z = wae.encode(state, observation, hard=False)
    assert torch.equal(z, wae.encode(state, observation, hard=True))
    weights = torch.randn(5)
    (z * weights).sum().backward()
    grad_st = wae.encoder.fused[-1].bias.grad.clone()
    wae.zero_grad()
    sigmoid = _wae(encoder_temperature=0.5)
    sigmoid.load_state_dict(wae.state_dict())
    (sigmoid.encode(state, observation, hard=False) * weights).sum().backward()
    assert torch.allclose(grad_st, sigmoid.encoder.fused[-1].bias.grad)


def _has_grad(module: torch.nn.Module) -> bool:
    return any(p.grad is not None and p.grad.abs().sum() > 0 for p in module.parameters())


def test_steady_state_over_transitions_trains_the_transition_and_the_latent_policy():
    torch.manual_seed(0)
    wae = _wae()
    loss = WAEMDPLoss(wae, critic_hidden=(16,))
    assert loss.steady_state_critic.input_dim == 2 * wae.event_dim + wae.num_actions  # (z, a, z')
    loss(_batch())["loss_steady_state"].backward()
    for name in ("prior", "latent_policy", "transition", "encoder"):
        assert _has_grad(getattr(wae, name)), name
    assert not _has_grad(wae.state_decoder)

    states_only = _wae()
    loss = WAEMDPLoss(states_only, critic_hidden=(16,), steady_state_over_transitions=False)
    assert loss.steady_state_critic.input_dim == states_only.event_dim
    loss(_batch())["loss_steady_state"].backward()
    assert _has_grad(states_only.prior) and _has_grad(states_only.encoder)
    assert not _has_grad(states_only.transition) and not _has_grad(states_only.latent_policy)


def test_steady_state_critic_sees_the_data_transition_and_the_latent_models_own():
    torch.manual_seed(0)
    wae = _wae()
    loss = WAEMDPLoss(wae, critic_hidden=(16,))
    seen = []
    loss.steady_state_critic.register_forward_pre_hook(lambda module, args: seen.append(args[0].detach()))
    td = _batch()
    loss(td)
    encoded, generated = seen[0], seen[1]  # the minimiser's two critic calls come first
    events, actions = wae.event_dim, wae.num_actions
    z = wae.encode(td["state"], td["observation"], hard=False)
    assert torch.allclose(encoded[:, :events], z[:, :-1])
    assert torch.equal(
        encoded[:, events : events + actions], torch.nn.functional.one_hot(td["action"], actions).float()
    )
    relaxed_one_hot = generated[:, events : events + actions]  # a ~ latent policy: a point of the simplex
    assert torch.allclose(relaxed_one_hot.sum(-1), torch.ones(len(td))) and (relaxed_one_hot >= 0).all()
    for x in (encoded, generated):  # the next latent states are relaxed samples in (0, 1)
        assert ((x[:, -events:] > 0) & (x[:, -events:] < 1)).all()


@pytest.mark.parametrize("context", ["state", "latent"])
def test_transition_critic_context(context):
    torch.manual_seed(0)
    wae = _wae()
    loss = WAEMDPLoss(wae, critic_hidden=(16,), transition_critic_context=context)
    seen = []
    loss.transition_critic.register_forward_pre_hook(lambda module, args: seen.append(args[1].detach()))
    td = _batch()
    loss(td)
    first = td["is_init"].squeeze(-1)
    n, count = len(td), int(first.sum())
    z = wae.encode(td["state"], td["observation"], hard=False)
    latent_and_action = torch.cat([z, torch.nn.functional.one_hot(td["action"], wae.num_actions).float()], -1)
    reset = torch.cat([wae.reset_latent(torch.Size([count])), torch.zeros(count, wae.num_actions)], -1)
    expected = torch.cat([latent_and_action, reset], 0)  # the data rows, then one reset row per episode start
    if context == "state":
        raw = torch.cat([td["state"], td["observation"]], -1)
        expected = torch.cat([torch.cat([raw, torch.zeros(count, raw.shape[-1])], 0), expected], -1)
    assert seen[0].shape == (n + count, loss.transition_critic.context_dim)
    assert torch.allclose(seen[0], expected)
    with pytest.raises(ValueError, match="transition_critic_context"):
        WAEMDPLoss(wae, transition_critic_context="raw")


def test_latent_bits_used_counts_bits_that_vary_over_the_batch():
    torch.manual_seed(0)
    wae = _wae(bits=5)
    loss = WAEMDPLoss(wae, critic_hidden=(16,))
    batch = _batch(n=64)
    assert 0 < float(loss(batch)["latent_bits_used"]) <= 4  # 4 learned bits (the 5th is the reset bit)
    with torch.no_grad():  # a collapsed encoder: the same code for every input
        final = wae.encoder.fused[-1]
        final.weight.zero_()
        final.bias.copy_(torch.tensor([3.0, -3.0, 3.0, -3.0]))
    assert float(loss(batch)["latent_bits_used"]) == 0.0


def test_observation_regularizer_trains_the_variance_network_only():
    wae = _wae()
    loss = WAEMDPLoss(wae, critic_hidden=(16,))
    loss(_batch())["loss_observation"].backward()
    assert all(p.grad is not None for p in wae.observation_variance.parameters())
    others = [wae.encoder, wae.observation_decoder, wae.transition, wae.state_decoder]
    assert all(p.grad is None for m in others for p in m.parameters())


def test_reconstruction_is_the_euclidean_norm_not_its_square():
    torch.manual_seed(1)
    wae = _wae()
    loss = WAEMDPLoss(wae, critic_hidden=(8,))
    td = _batch()
    out = loss(td)
    z = wae.encode(td["state"], td["observation"], hard=False)
    z2 = wae.encode(td["next", "state"], td["next", "observation"], hard=False)
    expected = (
        (td["state"] - wae.decode_state(z)).norm(dim=-1)
        + (td["observation"] - wae.observation_mean(z)).norm(dim=-1)
        + (td["next", "state"] - wae.decode_state(z2)).norm(dim=-1)
        + (td["next", "observation"] - wae.observation_mean(z2)).norm(dim=-1)
    ).mean()
    assert out["loss_reconstruction"].item() == pytest.approx(expected.item(), rel=1e-5)
    reward = (td["next", "reward"].squeeze(-1) - wae.reward(z, td["action"], z2)).abs().mean()
    assert out["loss_reward"].item() == pytest.approx(reward.item(), rel=1e-5)


def test_n_critic_schedule():
    loss = WAEMDPLoss(_wae(), critic_hidden=(8,), n_critic=5)
    assert [i for i in range(15) if loss.minimizer_step(i)] == [4, 9, 14]
    assert all(WAEMDPLoss(_wae(), critic_hidden=(8,), n_critic=1).minimizer_step(i) for i in range(3))
    with pytest.raises(ValueError, match="n_critic"):
        WAEMDPLoss(_wae(), n_critic=0)


@pytest.mark.parametrize("relaxation", ["sigmoid", "logistic", "straight_through"])
@pytest.mark.parametrize("over_transitions", [True, False])
def test_critic_loss_equals_the_full_forwards_critic_terms(relaxation, over_transitions):
    loss = WAEMDPLoss(
        _wae(encoder_relaxation=relaxation),
        critic_hidden=(8,),
        steady_state_over_transitions=over_transitions,
    )
    td = _batch()
    with torch.random.fork_rng():
        full = loss(td)
        full["loss_critic"].backward()
        full_grads = [p.grad.clone() for p in loss.maximizer_parameters()]
    for p in loss.maximizer_parameters():
        p.grad = None
    only = loss.critic_loss(td)
    only["loss_critic"].backward()
    assert set(only.keys()) == {
        "loss_critic",
        "wasserstein_steady_state",
        "wasserstein_transition",
        "wasserstein_observation",
        "gradient_penalty",
        "observation_std",
        "latent_bits_used",
    }
    for key in only.keys():
        torch.testing.assert_close(only[key], full[key], rtol=1e-6, atol=1e-6)
    for p, expected in zip(loss.maximizer_parameters(), full_grads, strict=True):
        torch.testing.assert_close(p.grad, expected, rtol=1e-6, atol=1e-6)
    assert all(p.grad is None for p in loss.minimizer_parameters())  # no graph through the model
    assert not any(k in only.keys() for k in WAEMDPLoss.MINIMIZER_KEYS)


def test_keys_are_configurable_and_missing_keys_are_named():
    loss = WAEMDPLoss(_wae(), critic_hidden=(8,))
    td = _batch()
    with pytest.raises(KeyError, match="is_init"):
        loss(td.exclude("is_init"))
    assert torch.isfinite(
        WAEMDPLoss(_wae(), critic_hidden=(8,), initial_transitions=False)(td.exclude("is_init"))[
            "loss_transition"
        ]
    )
    renamed = td.rename_key_("observation", "obs").rename_key_(("next", "observation"), ("next", "obs"))
    with pytest.raises(KeyError) as info:
        loss(renamed)
    assert "has no entry 'observation'" in info.value.args[0] and "set_keys" in info.value.args[0]
    loss.set_keys(observation="obs")
    assert "obs" in loss.in_keys and ("next", "obs") in loss.in_keys
    assert torch.isfinite(loss(renamed)["loss_reconstruction"])
    with pytest.raises(ValueError, match="not an accepted"):
        loss.set_keys(nonsense="x")


def test_any_batch_shape_and_shape_errors():
    loss = WAEMDPLoss(_wae(), critic_hidden=(8,))
    td = _batch(12).reshape(3, 4)
    assert torch.isfinite(loss(td)["loss_critic"])
    bad = _batch()
    bad["state"] = torch.randn(12, 5)
    with pytest.raises(ValueError, match="state"):
        loss(bad)


# ---------------------------------------------------------- learning check
def _toy_env(num_envs: int) -> TransformedEnv:
    """4 states on a ring, 2 actions (stay / step), a noisy position sensor, reward in state 3."""
    stay, step = torch.eye(4), torch.roll(torch.eye(4), 1, dims=1)
    transition = torch.stack([0.9 * stay + 0.1 * step, 0.9 * step + 0.1 * stay])
    observation = (0.6 * torch.eye(4) + 0.1)[None].repeat(2, 1, 1)
    reward = torch.zeros(4, 2)
    reward[3] = 1.0
    pomdp = TabularPOMDP(transition, observation, reward, 0.9, torch.full((4,), 0.25))
    env = TabularPOMDPEnv(
        pomdp, num_envs=num_envs, state_format="one_hot", observation_format="one_hot", max_steps=10, seed=0
    )
    return TransformedEnv(env, InitTracker())


@pytest.mark.parametrize(
    "iterations", [pytest.param(300, id="fast"), pytest.param(1500, marks=pytest.mark.slow, id="slow")]
)
def test_wae_mdp_learns_reconstruction_and_reward(iterations, one_thread):
    torch.manual_seed(0)
    env = _toy_env(64)
    data = env.rollout(16, break_when_any_done=False).reshape(-1)  # 1024 transitions
    wae = WAEMDP(4, 4, 2, 5, hidden=(32,), encoder_hidden=(32,), fused_hidden=(32,), made_hidden=(32,))
    loss = WAEMDPLoss(wae, critic_hidden=(32,), n_critic=1, steady_state_coef=1.0, transition_coef=1.0)
    opt_min = torch.optim.Adam(loss.minimizer_parameters(), lr=3e-3)
    opt_max = torch.optim.Adam(loss.maximizer_parameters(), lr=3e-3)
    first = None
    for i in range(iterations):
        batch = data[torch.randint(len(data), (256,))]
        out = loss(batch)
        if first is None:
            first = out.detach()
        opt_min.zero_grad()
        opt_max.zero_grad()
        (WAEMDPLoss.minimizer_objective(out) + WAEMDPLoss.maximizer_objective(out)).backward()
        opt_max.step()
        if loss.minimizer_step(i):
            opt_min.step()
    with torch.no_grad():
        last = loss(data)
    assert last["reconstruction_state"] < 0.5 * first["reconstruction_state"]
    assert last["reconstruction_observation"] < 0.5 * first["reconstruction_observation"]
    assert last["reward_error"] < first["reward_error"]
    if iterations >= 1000:  # measured at 900 iterations: reconstruction_state 0.25, reward_error 0.034
        assert last["reconstruction_state"] < 0.4 and last["reward_error"] < 0.1
