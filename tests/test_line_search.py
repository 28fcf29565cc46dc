"""TRPO's line search tries each step on the members still searching, and only
on them: against the search that evaluates the whole stack at every try, bit
for bit.

The whole-stack search is the engine's own step with ``trpo.searching``
returning every member while any searches (as the search ran before), so the
two must agree exactly: in batches where the members need different numbers
of backtracks, where one member is left searching alone, and where some
reject their step. A second test holds the evaluation of given parameters
(``StackedPolicy.at``) to the stack's own forward pass, bit for bit.
"""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch
from torch.distributions import kl_divergence

from surprise_lib.engine.config import TeachingConfig
from surprise_lib.learning import trpo
from surprise_lib.learning.policies import CategoricalPolicy, GaussianPolicy
from surprise_lib.learning.stacked import StackedPolicy, flat_params
from surprise_lib.learning.values import centre

torch.set_num_threads(1)  # as the engine trains: one thread, whose bits the engine keeps
TRPO = TeachingConfig(experiment="mountaincar").teacher.trpo


def stack(members: int, obs_dim: int, act: int, discrete: bool, seed: int) -> StackedPolicy:
    policies = []
    for m in range(members):
        torch.manual_seed(100 * seed + m)
        if discrete:
            policies.append(CategoricalPolicy(obs_dim, act, (64, 64)))
        else:
            policies.append(GaussianPolicy(obs_dim, act, (64, 64)))
            with torch.no_grad():
                policies[-1].log_std.fill_(-0.7 + 0.3 * (m % 4))
    return StackedPolicy(policies)


def data(policy: StackedPolicy, members: int, n: int, obs_dim: int, seed: int):
    """Observations, actions drawn from each member and advantages, different
    for every member, so that their searches end at different tries."""
    generator = torch.Generator().manual_seed(seed)
    obs = torch.randn(members, n, obs_dim, generator=generator)
    with torch.no_grad(), torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        act = policy(obs).sample()
    adv = centre(torch.randn(members, n, generator=generator))
    return obs, act, adv


def whole_stack(decided: torch.Tensor) -> torch.Tensor | None:
    """The search as it ran before: every member while any searches."""
    return None if bool(decided.all()) else torch.arange(decided.numel())


# (members, rows per member, observation size, actions, discrete, max_kl): the
# classic tasks' shapes (1,000 rows; MountainCar's one action, the cart-pole's
# two), HalfCheetah's six actions, odd row counts, and trust regions wide enough
# that the members backtrack many times, and differently.
CASES = [
    (2, 1000, 2, 1, False, 0.5),
    (3, 1000, 5, 2, True, 0.3),
    (5, 250, 17, 6, False, 2.0),
    (17, 1000, 2, 1, False, 1.0),
    (4, 333, 5, 3, True, 1.0),
    (1, 1000, 2, 1, False, 1.0),
]


@pytest.mark.parametrize(("members", "n", "obs_dim", "act", "discrete", "max_kl"), CASES)
def test_searching_members_only_gives_every_members_search_bit_for_bit(
    members, n, obs_dim, act, discrete, max_kl
):
    settings = replace(TRPO, max_kl=max_kl)
    seen: set[int] = set()
    for seed in range(3):
        engine = stack(members, obs_dim, act, discrete, seed)
        reference = stack(members, obs_dim, act, discrete, seed)
        obs, act_, adv = data(engine, members, n, obs_dim, seed)
        got = trpo.trpo_steps(engine, obs, act_, adv, settings)
        engine_choice, trpo.searching = trpo.searching, whole_stack
        try:
            want = trpo.trpo_steps(reference, obs, act_, adv, settings)
        finally:
            trpo.searching = engine_choice
        assert torch.equal(got.backtracks, want.backtracks), (got.backtracks, want.backtracks)
        assert torch.equal(got.accepted, want.accepted)
        assert torch.equal(got.kl, want.kl)
        for (name, a), b in zip(engine.named_parameters(), reference.parameters(), strict=True):
            assert torch.equal(a, b), f"seed {seed}: {name} differs"
        seen |= set(got.backtracks.tolist())
    if members > 2:
        assert len(seen) > 1, f"every member needed {seen} backtracks: the case tests nothing"


def test_every_evaluation_ends_with_the_stacks_last_member() -> None:
    # The last member (a batch's ballast) closes every evaluation, searching or
    # not, and nobody is evaluated alone; a stack of one stays one.
    def rows(*decided: bool) -> list[int] | None:
        chosen = trpo.searching(torch.tensor(decided))
        return None if chosen is None else chosen.tolist()

    assert rows(True, False, True, True) == [1, 3]
    assert rows(False, False, True, True) == [0, 1, 3]
    assert rows(True, True, False) == [0, 2]  # the last member searching alone
    assert rows(False, True, False) == [0, 2]
    assert rows(False) == [0]
    assert rows(True, True) is None


@pytest.mark.parametrize(
    ("obs_dim", "act", "discrete"), [(2, 1, False), (17, 6, False), (5, 2, True)]
)
def test_members_at_given_parameters_are_the_stacks_own_forward_pass(obs_dim, act, discrete):
    policy = stack(3, obs_dim, act, discrete, seed=1)
    obs, act_, _ = data(policy, 3, 1000, obs_dim, seed=1)
    with torch.no_grad():
        own, old = policy(obs), policy(obs * 0.9)
        flat = flat_params(list(policy.parameters()))
        for rows in (torch.arange(3), torch.tensor([0, 2]), torch.tensor([1, 2])):
            at = policy.at(flat[rows], obs[rows])
            assert torch.equal(at.log_prob(act_[rows]), own.log_prob(act_)[rows])
            old_rows = policy.distribution(trpo.member_rows(policy(obs * 0.9, raw=True), rows))
            assert torch.equal(
                kl_divergence(old_rows, at).mean(dim=1), kl_divergence(old, own).mean(dim=1)[rows]
            )
