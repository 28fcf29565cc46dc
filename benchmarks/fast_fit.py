"""The small-network updates through autograd and through `surprise_lib.fastmlp`, side by side.

For each update an epoch of the paper makes, at the paper's sizes, this
script builds two identical copies (network, optimizer, data, generator),
times the autograd implementation (the private ``_autograd`` variants, which
the public functions take unless a setting says ``fast=True``) and the fast
one alternately on one CPU thread, and prints the median milliseconds per
call and their ratio:

- the value fit (10 epochs of minibatch 64) on 1000 and 5000 rows;
- behaviour cloning (16 minibatches) of the Student on a Teacher batch;
- PPO's update (10 epochs of minibatch 64);
- a dynamics fit (10 Adam steps of 256 rows) at widths 3 x 64 and 3 x 256;
- TRPO's Fisher-vector product and a whole ``trpo_step`` (policy (128, 128)
  tanh) at MountainCar, CartPole swing-up and HalfCheetah sizes.

Run:  OMP_NUM_THREADS=1 python benchmarks/fast_fit.py [--repeats 15]
"""

from __future__ import annotations

import argparse
import copy
import statistics
import time
from collections.abc import Callable
from dataclasses import replace

import torch
from torch.distributions import kl_divergence

from surprise_lib import bc, fastmlp, learning, ppo, trpo
from surprise_lib.agent import LearnerSettings
from surprise_lib.dynamics import AUTHORS_MODEL, GaussianDynamics
from surprise_lib.learning import ValueSettings
from surprise_lib.policies import CategoricalPolicy, GaussianPolicy, ValueFunction

# name, rows, obs_dim, act_dim, discrete
TASKS = [
    ("MountainCar (obs 2, act 1)", 1000, 2, 1, False),
    ("CartPole (obs 5, 2 discrete)", 1000, 5, 2, True),
    ("HalfCheetah (obs 17, act 6)", 5000, 17, 6, False),
]


def side_by_side(old: Callable[[], object], new: Callable[[], object], repeats: int):
    """Median seconds per call of ``old`` and ``new``, timed alternately."""
    old(), new()  # warm-up
    times: dict[str, list[float]] = {"old": [], "new": []}
    for _ in range(repeats):
        for key, fn in (("old", old), ("new", new)):
            start = time.perf_counter()
            fn()
            times[key].append(time.perf_counter() - start)
    return statistics.median(times["old"]), statistics.median(times["new"])


def batch(rows: int, obs_dim: int, act_dim: int, discrete: bool, seed: int = 0):
    torch.manual_seed(seed)
    hidden = LearnerSettings().policy_hidden
    if discrete:
        policy = CategoricalPolicy(obs_dim, act_dim, hidden)
    else:
        policy = GaussianPolicy(obs_dim, act_dim, hidden)
    obs = torch.randn(rows, obs_dim)
    with torch.no_grad():
        act = policy(obs).sample()
    return policy, obs, act, learning.centre(torch.randn(rows))


def twins(module: torch.nn.Module, lr: float):
    """Two copies of ``module``, each with its own fused Adam and minibatch generator."""
    copies = [module, copy.deepcopy(module)]
    return [
        (m, torch.optim.Adam(m.parameters(), lr=lr, fused=True), torch.Generator().manual_seed(0))
        for m in copies
    ]


def value_fit(rows: int, obs_dim: int, repeats: int):
    torch.manual_seed(0)
    obs, returns = torch.randn(rows, obs_dim), 10 * torch.randn(rows)
    (a, oa, ga), (b, ob, gb) = twins(ValueFunction(obs_dim, ValueSettings().hidden_sizes), 2.5e-4)
    s = learning.ValueSettings(fast=True)
    assert fastmlp.network(b, 64, ob, (obs, returns)) is not None, "fast path not taken"
    return side_by_side(
        lambda: learning._fit_value_function_autograd(a, oa, obs, returns, s, ga),
        lambda: learning.fit_value_function(b, ob, obs, returns, s, gb),
        repeats,
    )


def clone(rows: int, obs_dim: int, act_dim: int, discrete: bool, repeats: int):
    _, obs, act, _ = batch(rows, obs_dim, act_dim, discrete)
    hidden = (128, 128) if discrete else (64, 64)
    student = (CategoricalPolicy if discrete else GaussianPolicy)(obs_dim, act_dim, hidden)
    (a, oa, ga), (b, ob, gb) = twins(student, 1e-3)
    s = bc.CloneSettings(fast=True)
    size = -(-rows // s.minibatches_per_epoch)
    assert fastmlp.network(b, size, ob, (obs, act)) is not None, "fast path not taken"
    return side_by_side(
        lambda: bc._behaviour_clone_autograd(a, oa, obs, act, s, size, ga),
        lambda: bc.behaviour_clone(b, ob, obs, act, s, gb),
        repeats,
    )


def ppo_update(rows: int, obs_dim: int, act_dim: int, discrete: bool, repeats: int):
    policy, obs, act, adv = batch(rows, obs_dim, act_dim, discrete)
    (a, oa, ga), (b, ob, gb) = twins(policy, 2.5e-4)
    s = ppo.PPOSettings(fast=True)
    assert fastmlp.network(b, rows, ob, (obs, act, adv)) is not None, "fast path not taken"
    return side_by_side(
        lambda: ppo._ppo_step_autograd(a, oa, obs, act, adv, s, ga),
        lambda: ppo.ppo_step(b, ob, obs, act, adv, s, gb),
        max(3, repeats // 3),
    )


def dynamics_fit(width: int, obs_dim: int, act_dim: int, repeats: int):
    g = torch.Generator().manual_seed(0)
    obs, act = torch.randn(5000, obs_dim, generator=g), torch.rand(5000, act_dim, generator=g)
    next_obs = obs + 0.1 * act.sum(1, keepdim=True) + 0.01 * torch.randn(5000, obs_dim, generator=g)
    old, new = (
        GaussianDynamics(
            obs_dim, act_dim, (width,) * 3, settings=replace(AUTHORS_MODEL, fast=fast), seed=0
        )
        for fast in (False, True)
    )
    for m in (old, new):
        m.fit(obs, act, next_obs)
    assert new._flat_net() is not None, "fast path not taken"
    return side_by_side(
        lambda: old.fit(obs, act, next_obs), lambda: new.fit(obs, act, next_obs), repeats
    )


def fisher_product(rows: int, obs_dim: int, act_dim: int, discrete: bool, repeats: int):
    """One product F v: double backward through autograd's grad KL, and J^T M J v."""
    policy, obs, act, _ = batch(rows, obs_dim, act_dim, discrete)
    params = list(policy.parameters())
    with torch.no_grad():
        old_dist = policy(obs)
    kl = kl_divergence(old_dist, policy(obs)).mean()
    grad_kl = torch.cat([g.reshape(-1) for g in torch.autograd.grad(kl, params, create_graph=True)])
    v = torch.randn_like(grad_kl)
    net = fastmlp.network(policy, rows, None, (obs, act))
    head = fastmlp.policy_head(policy, net, act)
    head.log_prob(net.forward(obs), act.numpy())

    def fast() -> torch.Tensor:
        net.backward(head.metric(net.jvp(v), v) / rows)
        return torch.from_numpy(net.grad.copy()) + 1e-5 * v

    return side_by_side(
        lambda: trpo.fisher_vector_product(grad_kl, params, v, cg_damping=1e-5), fast, repeats
    )


def trpo_update(rows: int, obs_dim: int, act_dim: int, discrete: bool, repeats: int):
    policy, obs, act, adv = batch(rows, obs_dim, act_dim, discrete)
    a, b = policy, copy.deepcopy(policy)
    s = trpo.TRPOSettings(fast=True)
    assert fastmlp.network(b, rows, None, (obs, act, adv)) is not None, "fast path not taken"
    return side_by_side(
        lambda: trpo._trpo_step_autograd(a, obs, act, adv, s),
        lambda: trpo.trpo_step(b, obs, act, adv, s),
        max(3, repeats // 3),
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=15, help="timed calls per measurement")
    args = parser.parse_args()
    torch.set_num_threads(1)
    r = args.repeats
    cases: list[tuple[str, Callable[[], tuple[float, float]]]] = [
        ("value fit, 1000 rows (obs 2)", lambda: value_fit(1000, 2, r)),
        ("value fit, 5000 rows (obs 17)", lambda: value_fit(5000, 17, r)),
    ]
    for name, rows, obs_dim, act_dim, discrete in TASKS:
        task = (rows, obs_dim, act_dim, discrete)
        cases += [
            (f"BC, {name}", lambda t=task: clone(*t, r)),
            (f"PPO, {name}", lambda t=task: ppo_update(*t, r)),
            (f"Fisher-vector product, {name}", lambda t=task: fisher_product(*t, r)),
            (f"trpo_step, {name}", lambda t=task: trpo_update(*t, r)),
        ]
    cases += [
        ("dynamics fit, 3 x 64 (obs 2, act 1)", lambda: dynamics_fit(64, 2, 1, r)),
        ("dynamics fit, 3 x 256 (obs 17, act 6)", lambda: dynamics_fit(256, 17, 6, r)),
    ]
    print(f"torch {torch.__version__}, {torch.get_num_threads()} thread; median of {r} calls\n")
    header = f"{'update (one call)':52s} {'autograd':>11s} {'fastmlp':>11s} {'ratio':>6s}"
    print(header)
    print("-" * len(header))
    for name, measure in cases:
        old, new = measure()
        print(f"{name:52s} {1e3 * old:8.2f} ms {1e3 * new:8.2f} ms {old / new:6.2f}")
    print("\nratio: autograd time / fastmlp time (higher is better).")


if __name__ == "__main__":
    main()
