"""`surprise_lib.fastmlp` takes the same steps as autograd + torch.optim.Adam.

Gradients are compared with autograd in float64 (the fast path runs in
float32, so the tolerance is float32 rounding, about 1e-6), one Adam update
and the optimizer's state with autograd + ``torch.optim.Adam`` in float32,
several steps within a looser tolerance; modules and optimizers the fast
path does not know take the autograd path unchanged.
"""

from __future__ import annotations

import copy
from dataclasses import replace

import numpy as np
import pytest
import torch
from loop_checks import assert_resumes_exactly
from torch.distributions import kl_divergence
from torch.nn.utils import parameters_to_vector

from surprise_lib import bc, fastmlp, learning, ppo, trpo
from surprise_lib.dynamics import (
    AUTHORS_MODEL,
    BOOK_MODEL,
    DynamicsSettings,
    GaussianDynamics,
    gaussian_nll,
)
from surprise_lib.dynamics import soft_clamp as torch_soft_clamp
from surprise_lib.policies import CategoricalPolicy, GaussianPolicy, ValueFunction

torch.set_num_threads(1)

GRAD = {"rtol": 1e-5, "atol": 1e-6}  # float32 fast path against a float64 reference
STEP = {"rtol": 1e-5, "atol": 1e-6}  # one Adam update, both float32


def adam(module: torch.nn.Module, lr: float = 1e-3, **kwargs) -> torch.optim.Adam:
    return torch.optim.Adam(module.parameters(), lr=lr, **kwargs)


def assert_same_optimizer_state(fast: torch.optim.Optimizer, slow: torch.optim.Optimizer, tol):
    a, b = fast.state_dict(), slow.state_dict()
    assert a["param_groups"] == b["param_groups"]
    assert list(a["state"]) == list(b["state"])
    for k in a["state"]:
        assert a["state"][k].keys() == b["state"][k].keys()
        assert a["state"][k]["step"].dtype == b["state"][k]["step"].dtype
        assert float(a["state"][k]["step"]) == float(b["state"][k]["step"])
        for name in ("exp_avg", "exp_avg_sq"):
            torch.testing.assert_close(a["state"][k][name], b["state"][k][name], **tol)


def assert_same_parameters(fast: torch.nn.Module, slow: torch.nn.Module, tol, grads=False):
    for (name, p), q in zip(fast.named_parameters(), slow.parameters(), strict=True):
        torch.testing.assert_close(p, q.to(p.dtype), **tol, msg=name)
        if grads:
            torch.testing.assert_close(p.grad, q.grad.to(p.dtype), **GRAD, msg=f"grad {name}")


def reference_grads(module: torch.nn.Module, loss_fn) -> torch.nn.Module:
    """A float64 copy of ``module`` with the autograd gradient of ``loss_fn(copy)``."""
    ref = copy.deepcopy(module).double()
    loss_fn(ref).backward()
    return ref


def batch(policy, n=96, seed=0):
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(n, policy.obs_dim, generator=g)
    with torch.no_grad():
        act = policy(obs).sample()
    return obs, act, torch.randn(n, generator=g)


def policies():
    torch.manual_seed(0)
    gauss = GaussianPolicy(3, 2, (16, 8), init_std=0.7)
    return [gauss, CategoricalPolicy(4, 3, (16, 8))]


# --------------------------------------------------------------------------- one step
@pytest.mark.parametrize("fused", [True, False])
def test_value_fit_step_equals_autograd_and_adam(fused):
    torch.manual_seed(0)
    value_fn, obs, returns = ValueFunction(3, (32, 16)), torch.randn(80, 3), 3 * torch.randn(80)
    slow = copy.deepcopy(value_fn)
    one_step = learning.ValueSettings(fast=True, passes=1, minibatch_size=80)
    fast_opt, slow_opt = adam(value_fn, fused=fused), adam(slow, fused=fused)
    loss = learning.fit_value_function(value_fn, fast_opt, obs, returns, one_step)

    def mse(m):
        return torch.nn.functional.mse_loss(m(obs.double()), returns.double())

    ref = reference_grads(slow, mse)
    expected = learning._fit_value_function_autograd(slow, slow_opt, obs, returns, one_step, None)
    assert loss == pytest.approx(expected, rel=1e-6)
    for p, q in zip(value_fn.parameters(), ref.parameters(), strict=True):
        torch.testing.assert_close(p.grad, q.grad.float(), **GRAD)
    assert_same_parameters(value_fn, slow, STEP)
    assert_same_optimizer_state(fast_opt, slow_opt, STEP)


def test_a_network_ending_in_an_activation():
    """A value network with a tanh after its last layer (not this library's,
    but a Sequential the fast path accepts) gets the same gradient."""
    torch.manual_seed(0)
    value_fn, obs, returns = ValueFunction(3, (16,)), torch.randn(40, 3), torch.rand(40)
    value_fn.net.append(torch.nn.Tanh())
    ref = reference_grads(
        value_fn, lambda m: torch.nn.functional.mse_loss(m(obs.double()), returns.double())
    )
    one_step = learning.ValueSettings(fast=True, passes=1, minibatch_size=40)
    learning.fit_value_function(value_fn, adam(value_fn), obs, returns, one_step)
    for p, q in zip(value_fn.parameters(), ref.parameters(), strict=True):
        torch.testing.assert_close(p.grad, q.grad.float(), **GRAD)


@pytest.mark.parametrize("index", [0, 1], ids=["gaussian", "categorical"])
def test_behaviour_cloning_step_equals_autograd_and_adam(index):
    policy = policies()[index]
    obs, act, _ = batch(policy)
    slow = copy.deepcopy(policy)
    s = bc.CloneSettings(fast=True, minibatches_per_epoch=1)
    fast_opt, slow_opt = adam(policy, fused=True), adam(slow, fused=True)
    losses = bc.behaviour_clone(policy, fast_opt, obs, act, s)
    ref = reference_grads(slow, lambda m: bc.imitation_loss(m, obs.double(), act.double()))
    expected = bc._behaviour_clone_autograd(slow, slow_opt, obs, act, s, len(obs), None)
    np.testing.assert_allclose(losses, expected, rtol=1e-6)
    for p, q in zip(policy.parameters(), ref.parameters(), strict=True):
        torch.testing.assert_close(p.grad, q.grad.float(), **GRAD)
    assert_same_parameters(policy, slow, STEP)
    assert_same_optimizer_state(fast_opt, slow_opt, STEP)


@pytest.mark.parametrize("index", [0, 1], ids=["gaussian", "categorical"])
def test_ppo_gradient_with_clipping_equals_autograd(index):
    """The clipped surrogate's gradient through the network, with ratios inside
    and outside the clip range and advantages of both signs."""
    policy = policies()[index]
    obs, act, adv = batch(policy)
    g = torch.Generator().manual_seed(5)
    with torch.no_grad():
        old_logp = policy(obs).log_prob(act) + 0.4 * torch.randn(len(obs), generator=g)
    net = fastmlp.network(policy, len(obs), None, (obs, act, adv))
    head = fastmlp.policy_head(policy, net, act)
    log_p = head.log_prob(net.forward(obs), act.numpy())
    objective, w = fastmlp.clipped_surrogate(log_p, old_logp.numpy(), adv.numpy(), 0.2)
    net.backward(head.backward(w))
    ratio = np.exp(log_p - old_logp.numpy())
    assert (ratio < 0.8).any() and (ratio > 1.2).any() and ((ratio > 0.8) & (ratio < 1.2)).any()

    def loss(m):
        ratio = torch.exp(m(obs.double()).log_prob(act.double()) - old_logp.double())
        clipped = ratio.clamp(0.8, 1.2) * adv.double()
        return -torch.min(ratio * adv.double(), clipped).mean()

    ref = reference_grads(policy, loss)
    assert objective == pytest.approx(-loss(ref).item(), rel=1e-5)
    torch.testing.assert_close(
        torch.from_numpy(net.grad), parameters_to_vector(_in_flat_order(policy, ref, net)), **GRAD
    )


def _in_flat_order(policy, ref, net):
    """``ref``'s (a copy of ``policy``) gradients in the order of ``net``'s flat vector."""
    names = {id(p): name for name, p in policy.named_parameters()}
    by_name = dict(ref.named_parameters())
    return [by_name[names[id(p)]].grad.float() for p in net.params]


@pytest.mark.parametrize("index", [0, 1], ids=["gaussian", "categorical"])
def test_ppo_step_equals_autograd_and_adam(index):
    policy = policies()[index]
    obs, act, adv = batch(policy)
    slow = copy.deepcopy(policy)
    s = ppo.PPOSettings(fast=True, passes=1, minibatch_size=len(obs))
    fast_opt, slow_opt = adam(policy, fused=True), adam(slow, fused=True)
    objective = ppo.ppo_step(policy, fast_opt, obs, act, adv, s)
    expected = ppo._ppo_step_autograd(slow, slow_opt, obs, act, adv, s, None)
    assert objective == pytest.approx(expected, rel=1e-5, abs=1e-7)
    assert_same_parameters(policy, slow, STEP, grads=True)
    assert_same_optimizer_state(fast_opt, slow_opt, STEP)


def test_clipped_surrogate_and_dynamics_nll_in_float64():
    """The two hand-written loss gradients against autograd, in float64, over
    ratios and raw log-variances that reach every branch (clipped, ties,
    softplus beyond its threshold of 20 on both bounds). Above the threshold
    torch's softplus is x itself, the exact one x + log1p(exp(-x)): they differ
    by less than 2e-9, below float32's resolution, hence rel. 1e-8."""
    g = torch.Generator().manual_seed(0)
    log_p = torch.randn(400, generator=g, dtype=torch.float64, requires_grad=True)
    old = torch.randn(400, generator=g, dtype=torch.float64) * 0.3 + log_p.detach()
    adv = torch.randn(400, generator=g, dtype=torch.float64)
    ratio = torch.exp(log_p - old)
    (-torch.min(ratio * adv, ratio.clamp(0.8, 1.2) * adv).mean()).backward()
    objective, w = fastmlp.clipped_surrogate(log_p.detach().numpy(), old.numpy(), adv.numpy(), 0.2)
    np.testing.assert_allclose(w, log_p.grad.numpy().astype(np.float32), rtol=1e-6, atol=1e-9)

    n, d = 300, 3
    out = torch.randn(n, 2 * d, generator=g, dtype=torch.float64)
    out[:, d:] = torch.linspace(-40, 40, n * d, dtype=torch.float64).reshape(n, d)
    out.requires_grad_(True)
    target = torch.randn(n, d, generator=g, dtype=torch.float64)
    for low, high in [(-2.0, 2.0), (-10.0, 0.5)]:
        out.grad = None
        log_var = torch_soft_clamp(out[:, d:], low, high)
        loss = gaussian_nll(out[:, :d], log_var, target).mean()
        loss.backward()
        lows, highs = np.full(d, low), np.full(d, high)
        value, d_out = fastmlp.dynamics_nll(out.detach().numpy(), target.numpy(), lows, highs)
        assert value == pytest.approx(loss.item(), rel=1e-10)
        np.testing.assert_allclose(d_out, out.grad.numpy(), rtol=1e-8, atol=1e-14)


def model_pair(settings, hidden=(32, 32, 32), obs_dim=3, act_dim=2, discrete=False):
    fast, slow = (
        GaussianDynamics(
            obs_dim,
            act_dim,
            hidden,
            settings=replace(settings, fast=True),
            seed=0,
            discrete_actions=discrete,
        )
        for _ in range(2)
    )
    slow._flat_net = lambda: None  # the autograd steps
    return fast, slow


def transitions(n, obs_dim=3, act_dim=2, seed=0, discrete=False):
    g = torch.Generator().manual_seed(seed)
    obs = 2 * torch.randn(n, obs_dim, generator=g)
    act = (
        torch.randint(0, act_dim, (n,), generator=g)
        if discrete
        else torch.rand(n, act_dim, generator=g) * 2 - 1
    )
    shift = act[:, None].float() if discrete else act.sum(1, keepdim=True)
    return obs, act, obs + 0.3 * shift + 0.05 * torch.randn(n, obs_dim, generator=g)


@pytest.mark.parametrize(
    "settings",
    [AUTHORS_MODEL, BOOK_MODEL, replace(AUTHORS_MODEL, predict_delta=True, standardise=True)],
    ids=["authors", "book", "standardised-delta"],
)
@pytest.mark.parametrize("discrete", [False, True])
def test_dynamics_fit_step_equals_autograd_and_adam(settings, discrete):
    """One Adam step of the Gaussian NLL with the soft-clamped log-variance,
    with and without standardisation and the change of state as target; the
    replay larger than a minibatch, so the step draws its rows."""
    fast, slow = model_pair(replace(settings, minibatch_size=64), discrete=discrete)
    with torch.no_grad():  # log-variances at and beyond both bounds
        for m in (fast, slow):
            m.log_var_head.bias.copy_(torch.tensor([-4.0, 0.0, 4.0]))
    data = transitions(300, discrete=discrete)
    losses = fast.fit(*data, n_steps=1)
    expected = slow.fit(*data, n_steps=1)
    np.testing.assert_allclose(losses, expected, rtol=1e-6)
    assert_same_parameters(fast, slow, STEP, grads=True)
    assert_same_optimizer_state(fast.optimizer, slow.optimizer, STEP)


@pytest.mark.parametrize(
    "settings",
    [AUTHORS_MODEL, BOOK_MODEL, replace(AUTHORS_MODEL, predict_delta=True, standardise=True)],
    ids=["authors", "book", "standardised-delta"],
)
def test_dynamics_gradient_equals_float64_autograd(settings):
    """The gradient of one step (the whole replay as its minibatch) against
    autograd through a float64 copy of the model, standardisation included."""
    fast, _ = model_pair(replace(settings, minibatch_size=512))
    with torch.no_grad():
        fast.log_var_head.bias.copy_(torch.tensor([-4.0, 0.0, 4.0]))
    ref = copy.deepcopy(fast)
    data = transitions(300)
    fast.fit(*data, n_steps=1)
    ref.fit(*data, n_steps=0)  # the same replay and statistics, no step
    ref = ref.double()
    x, y = ref.replay.inputs.double(), ref.replay.targets.double()
    mean, log_var = ref._heads(x[:, :3], x[:, 3:])
    gaussian_nll(mean, log_var, (y - ref.target_mean) / ref.target_std).mean().backward()
    for (name, p), q in zip(fast.named_parameters(), ref.parameters(), strict=True):
        torch.testing.assert_close(p.grad, q.grad.float(), **GRAD, msg=name)


# --------------------------------------------------------------------------- TRPO
@pytest.mark.parametrize("index", [0, 1], ids=["gaussian", "categorical"])
def test_fast_fisher_vector_product_is_the_kl_hessian(index):
    """J^T M J v / N (+ the log-std block) equals the autograd Hessian of the
    mean KL times v, and the library's double-backward product."""
    policy = policies()[index]
    obs, act, _ = batch(policy, n=64)
    params = list(policy.parameters())
    names = [name for name, _ in policy.named_parameters()]
    with torch.no_grad():
        old = policy(obs)

    def mean_kl(flat):
        tensors, offset = [], 0
        for p in params:
            tensors.append(flat[offset : offset + p.numel()].view_as(p))
            offset += p.numel()
        out = torch.func.functional_call(policy, dict(zip(names, tensors, strict=True)), (obs,))
        return kl_divergence(old, out).mean()

    theta = parameters_to_vector(params).detach()
    hessian = torch.autograd.functional.hessian(mean_kl, theta)
    net = fastmlp.network(policy, len(obs), None, (obs, act))
    head = fastmlp.policy_head(policy, net, act)
    head.log_prob(net.forward(obs), act.numpy())
    order = torch.cat([torch.arange(*_span(policy, p)) for p in net.params])
    v = torch.randn(len(theta), generator=torch.Generator().manual_seed(1))
    net.backward(head.metric(net.jvp(v[order]), v[order]) / len(obs))
    fast = torch.empty_like(v)
    fast[order] = torch.from_numpy(net.grad)
    torch.testing.assert_close(fast, hessian @ v, rtol=1e-4, atol=1e-6)


def _span(module, param):
    """Where ``param`` sits in ``parameters_to_vector(module.parameters())``."""
    start = 0
    for p in module.parameters():
        if p is param:
            return start, start + p.numel()
        start += p.numel()
    raise KeyError(param)


@pytest.mark.parametrize("index", [0, 1], ids=["gaussian", "categorical"])
@pytest.mark.parametrize("max_kl", [1e-3, 0.01, 0.1])
@pytest.mark.parametrize("damping", [1.0, 1e-5])
def test_fast_trpo_step_is_the_autograd_step(index, max_kl, damping):
    """Against autograd's step in float64: the same line-search outcome and step.

    Ten CG iterations amplify float32 rounding by the conditioning of the
    damped Fisher matrix. Well conditioned (damping 1) the fast step equals the
    float64 one to 1e-5; with garage's damping of 1e-5, float32 steps
    (autograd's too) are a few per cent off it here, still pointing the same way.
    """
    policy = policies()[index]
    obs, act, adv = batch(policy, n=256)
    start = parameters_to_vector(policy.parameters()).detach().double()
    float64 = copy.deepcopy(policy).double()
    s = trpo.TRPOSettings(fast=True, max_kl=max_kl, cg_damping=damping)
    stats = trpo.trpo_step(policy, obs, act, adv, s)
    act64 = act.double() if act.is_floating_point() else act
    expected = trpo.trpo_step(float64, obs.double(), act64, adv.double(), s)  # autograd
    assert stats.accepted and expected.accepted
    assert stats.backtracks == expected.backtracks
    assert stats.kl <= max_kl
    step = parameters_to_vector(policy.parameters()).detach().double() - start
    step64 = parameters_to_vector(float64.parameters()).detach() - start
    if damping == 1.0:
        torch.testing.assert_close(step, step64, rtol=1e-5, atol=1e-5 * step64.abs().max())
        assert stats.kl == pytest.approx(expected.kl, rel=1e-4)
        assert stats.surrogate_after == pytest.approx(expected.surrogate_after, rel=1e-4)
    else:
        assert torch.nn.functional.cosine_similarity(step, step64, dim=0) > 0.999
        assert (step - step64).norm() < 0.1 * step64.norm()
        assert stats.kl == pytest.approx(expected.kl, rel=0.1)


# --------------------------------------------------------------------------- several steps
def test_trajectories_of_every_fit_stay_together():
    """Default settings, many steps: the fast and autograd runs agree within
    1e-4 (float32 rounding compounds, but no step differs in kind)."""
    loose = {"rtol": 1e-3, "atol": 1e-4}
    torch.manual_seed(0)
    obs, returns = torch.randn(700, 2), 5 * torch.randn(700)
    value_fn = ValueFunction(2, (128, 128))
    slow_value = copy.deepcopy(value_fn)
    fast_opt, slow_opt = adam(value_fn, 2.5e-4, fused=True), adam(slow_value, 2.5e-4, fused=True)
    gens = [torch.Generator().manual_seed(3) for _ in range(2)]
    for _ in range(2):
        a = learning.fit_value_function(
            value_fn, fast_opt, obs, returns, learning.ValueSettings(fast=True), gens[0]
        )
        b = learning._fit_value_function_autograd(
            slow_value,
            slow_opt,
            obs,
            returns,
            learning.ValueSettings(
                fast=True,
            ),
            gens[1],
        )
        assert a == pytest.approx(b, rel=1e-4)
    assert_same_parameters(value_fn, slow_value, loose)
    assert_same_optimizer_state(fast_opt, slow_opt, loose)

    for policy in policies():
        obs, act, adv = batch(policy, n=500)
        slow = copy.deepcopy(policy)
        fast_opt, slow_opt = adam(policy, fused=True), adam(slow, fused=True)
        gens = [torch.Generator().manual_seed(4) for _ in range(2)]
        a = ppo.ppo_step(policy, fast_opt, obs, act, adv, ppo.PPOSettings(fast=True), gens[0])
        b = ppo._ppo_step_autograd(
            slow,
            slow_opt,
            obs,
            act,
            adv,
            ppo.PPOSettings(
                fast=True,
            ),
            gens[1],
        )
        assert a == pytest.approx(b, rel=1e-3, abs=1e-6)
        s = bc.CloneSettings(fast=True, passes=5)
        a = bc.behaviour_clone(policy, fast_opt, obs, act, s, gens[0])
        b = bc._behaviour_clone_autograd(slow, slow_opt, obs, act, s, 32, gens[1])
        np.testing.assert_allclose(a, b, rtol=1e-4)
        assert_same_parameters(policy, slow, loose)
        assert_same_optimizer_state(fast_opt, slow_opt, loose)

    fast, slow = model_pair(BOOK_MODEL)
    for seed in range(4):
        data = transitions(400, seed=seed)
        np.testing.assert_allclose(fast.fit(*data), slow.fit(*data), rtol=1e-4)
    assert_same_parameters(fast, slow, loose)
    assert_same_optimizer_state(fast.optimizer, slow.optimizer, loose)


def test_no_steps_leave_the_optimizer_as_torch_would():
    """A fit with n_steps=0 takes no step: no optimizer state, no gradient."""
    fast, slow = model_pair(AUTHORS_MODEL)
    fast.fit(*transitions(50), n_steps=0)
    slow.fit(*transitions(50), n_steps=0)
    assert fast.optimizer.state_dict() == slow.optimizer.state_dict()
    assert all(p.grad is None for p in fast.parameters())


# --------------------------------------------------------------------------- fallback
class ShiftedGaussian(GaussianPolicy):
    """A user's policy: a subclass with its own forward pass."""

    def forward(self, obs):
        return super().forward(obs + 1.0)


def test_unknown_modules_and_optimizers_take_the_autograd_path():
    """A subclass, an SGD optimizer, Adam with weight decay or a float64 batch:
    the public functions give exactly what the autograd variants give."""
    torch.manual_seed(0)
    user = ShiftedGaussian(3, 2, (8,))
    obs, act, adv = batch(user)
    assert fastmlp.network(user, len(obs), None, (obs, act)) is None
    twin = copy.deepcopy(user)
    opt_a, opt_b = adam(user), adam(twin)
    a = bc.behaviour_clone(
        user, opt_a, obs, act, bc.CloneSettings(fast=True), torch.Generator().manual_seed(0)
    )
    b = bc._behaviour_clone_autograd(
        twin,
        opt_b,
        obs,
        act,
        bc.CloneSettings(
            fast=True,
        ),
        6,
        torch.Generator().manual_seed(0),
    )
    assert a == b
    a = ppo.ppo_step(
        user, opt_a, obs, act, adv, ppo.PPOSettings(fast=True), torch.Generator().manual_seed(0)
    )
    s = ppo.PPOSettings(
        fast=True,
    )
    b = ppo._ppo_step_autograd(twin, opt_b, obs, act, adv, s, torch.Generator().manual_seed(0))
    assert a == b
    assert trpo.trpo_step(
        user, obs, act, adv, trpo.TRPOSettings(fast=True)
    ) == trpo._trpo_step_autograd(
        twin,
        obs,
        act,
        adv,
        trpo.TRPOSettings(
            fast=True,
        ),
    )
    assert_same_parameters(user, twin, {"rtol": 0, "atol": 0})

    value_fn = ValueFunction(3, (8,))
    for make in (
        lambda m: torch.optim.SGD(m.parameters(), lr=0.01),
        lambda m: adam(m, weight_decay=0.1),
        lambda m: adam(m, amsgrad=True),
    ):
        a_fn, b_fn = copy.deepcopy(value_fn), copy.deepcopy(value_fn)
        opt = make(a_fn)
        assert fastmlp.network(a_fn, 8, opt, (obs, adv)) is None
        s = learning.ValueSettings(fast=True, passes=2)
        a = learning.fit_value_function(a_fn, opt, obs, adv, s, torch.Generator().manual_seed(0))
        gen = torch.Generator().manual_seed(0)
        b = learning._fit_value_function_autograd(b_fn, make(b_fn), obs, adv, s, gen)
        assert a == b
        assert_same_parameters(a_fn, b_fn, {"rtol": 0, "atol": 0})
    assert fastmlp.network(value_fn, 8, adam(value_fn), (obs.double(), adv.double())) is None


def test_a_dynamics_subclass_takes_the_autograd_path():
    class Custom(GaussianDynamics):
        pass

    custom = Custom(3, 2, (16,), settings=DynamicsSettings(fast=True), seed=0)
    plain = GaussianDynamics(3, 2, (16,), seed=0)
    plain._flat_net = lambda: None
    assert custom._flat_net() is None
    data = transitions(100)
    assert custom.fit(*data) == plain.fit(*data)


def test_the_fast_switch_chooses_the_path(monkeypatch):
    """fast=True routes every fit through FlatMLP; the default (False) never does."""
    entered = []
    original = fastmlp.FlatMLP.__enter__

    def counting(self):
        entered.append(1)
        return original(self)

    monkeypatch.setattr(fastmlp.FlatMLP, "__enter__", counting)
    torch.manual_seed(0)
    obs, returns = torch.randn(200, 2), torch.randn(200)
    value_fn = ValueFunction(2, (128, 128))
    opt = adam(value_fn, 2.5e-4, fused=True)
    learning.fit_value_function(value_fn, opt, obs, returns, learning.ValueSettings(passes=1))
    model = GaussianDynamics(3, 2, (16,), seed=0)
    model.fit(*transitions(50))
    assert entered == []
    learning.fit_value_function(
        value_fn, opt, obs, returns, learning.ValueSettings(passes=1, fast=True)
    )
    fast_model = GaussianDynamics(3, 2, (16,), settings=DynamicsSettings(fast=True), seed=0)
    fast_model.fit(*transitions(50))
    assert len(entered) == 2


@pytest.mark.parametrize("method", ["ours", "ppo"])
def test_fast_checkpoint_round_trip_is_bit_identical(method):
    """With every fast path on, four epochs straight equal two, a state_dict round
    trip (the optimizers' state as FlatMLP wrote it back) and two more."""

    from surprise_lib.agent import LearnerSettings
    from surprise_lib.teaching import TeachingConfig

    teacher = LearnerSettings(
        value=learning.ValueSettings(fast=True),
        trpo=trpo.TRPOSettings(fast=True),
        ppo=ppo.PPOSettings(fast=True),
    )
    cfg = TeachingConfig(
        experiment="mountaincar-power", method=method, epochs=4, batch_size=200, kl_samples=1,
        teacher=teacher, student=bc.CloneSettings(fast=True),
        dynamics=DynamicsSettings(fast=True),
    )  # fmt: skip
    assert_resumes_exactly(cfg, split=2)
