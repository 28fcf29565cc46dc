"""Many runs in one process: run_batch's members are independent, bit for bit."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import torch

from surprise_lib.batching import BatchLoop, check_batchable, run_batch
from surprise_lib.policies import CategoricalPolicy, GaussianPolicy
from surprise_lib.settings import nest
from surprise_lib.stacked import StackedPolicy, flat_grad, tanh
from surprise_lib.stacked_updates import conjugate_gradients, fisher_product
from surprise_lib.teaching import COLUMNS, TeachingConfig, run
from surprise_lib.trpo import conjugate_gradient

SMALL = {"epochs": 3, "batch_size": 200, "num_envs": 2}


def small(experiment: str, **changes) -> TeachingConfig:
    return TeachingConfig(experiment=experiment, **{**SMALL, **changes})


def without_wall_time(history: pd.DataFrame) -> pd.DataFrame:
    return history.drop(columns="wall_time_s")


@pytest.mark.parametrize("experiment", ["mountaincar-power", "cartpole-polemass"])
def test_a_member_trains_alone_as_beside_others(experiment):
    alone = run_batch([small(experiment, seed=5)], progress=False)[0]
    others = [
        small(experiment, seed=1),
        small(experiment, seed=5),
        small(experiment, seed=5, method="surprise"),
        small(experiment, seed=2, eta0_student=0.2, eta0_teacher=0.03),
    ]
    batch = run_batch(others, progress=False)
    pd.testing.assert_frame_equal(without_wall_time(alone), without_wall_time(batch[1]))
    assert list(alone.columns) == COLUMNS
    # The members really differ from one another.
    assert not without_wall_time(batch[0]).equals(without_wall_time(batch[1]))
    assert not without_wall_time(batch[1]).equals(without_wall_time(batch[2]))


def test_a_halfcheetah_member_trains_alone_as_beside_others():
    cfg = {"epochs": 2, "batch_size": 100, "num_envs": 2}
    alone = run_batch([small("halfcheetah-headangle", seed=5, **cfg)], progress=False)[0]
    batch = run_batch(
        [small("halfcheetah-headangle", seed=s, **cfg) for s in (3, 5)], progress=False
    )
    pd.testing.assert_frame_equal(without_wall_time(alone), without_wall_time(batch[1]))


@pytest.mark.parametrize("method", ["trpo", "ppo"])
def test_baselines_batch_too(method):
    alone = run_batch([small("mountaincar", method=method, seed=4)], progress=False)[0]
    batch = run_batch([small("mountaincar", method=method, seed=s) for s in (4, 7)], progress=False)
    pd.testing.assert_frame_equal(without_wall_time(alone), without_wall_time(batch[0]))
    assert batch[0]["student_return"].isna().all()


@pytest.mark.parametrize("method", ["trpo", "ppo"])
def test_uncentred_advantages_train_alike_alone_and_batched(method):
    # garage's center_adv=False (the authors' TRPO baselines): both paths skip it.
    def config(seed: int, centre: bool) -> TeachingConfig:
        data = {**SMALL, "experiment": "mountaincar", "method": method, "seed": seed}
        return TeachingConfig.from_dict(nest({**data, "teacher.center_advantages": centre}))

    alone = run_batch([config(4, False)], progress=False)[0]
    batch = run_batch([config(4, False), config(7, False)], progress=False)
    pd.testing.assert_frame_equal(without_wall_time(alone), without_wall_time(batch[0]))
    centred = run_batch([config(4, True)], progress=False)[0]
    # The first epoch is sampled before any update; later ones follow the update.
    column = "teacher_mean_abs_action"
    assert alone[column].iloc[0] == centred[column].iloc[0]
    assert (alone[column].iloc[1:] != centred[column].iloc[1:]).all()
    single = run(config(4, False), progress=False)
    assert (single[column].iloc[1:] != run(config(4, True), progress=False)[column].iloc[1:]).all()


def test_the_first_batch_is_the_single_runs_first_batch():
    # Same seeds, same initial weights, same samplers: before any update the
    # batched run and the single run see the same episodes.
    cfg = small("cartpole-polemass", seed=3, epochs=1, batch_size=1000)
    one = run(cfg, progress=False)
    batched = run_batch([cfg], progress=False)[0]
    assert one["teacher_episodes"].iloc[0] == 2
    for column in ("teacher_return", "teacher_episodes", "teacher_env_steps", "eta_teacher"):
        assert one[column].iloc[0] == batched[column].iloc[0]
    np.testing.assert_allclose(
        one["teacher_surprise"].iloc[0], batched["teacher_surprise"].iloc[0], rtol=1e-4
    )


def test_bad_batches_are_refused_with_the_field_named():
    with pytest.raises(ValueError, match="non-empty list"):
        run_batch([], progress=False)
    with pytest.raises(ValueError, match="'epochs'"):
        check_batchable([small("mountaincar", seed=0), small("mountaincar", seed=1, epochs=4)])
    with pytest.raises(ValueError, match="'experiment'"):
        check_batchable([small("mountaincar"), small("mountaincar-power")])
    with pytest.raises(ValueError, match="only between 'ours' and 'surprise'"):
        check_batchable([small("mountaincar"), small("mountaincar", method="trpo", seed=1)])
    with pytest.raises(ValueError, match="members 0 and 1 .* identical"):
        check_batchable([small("mountaincar", seed=2), small("mountaincar", seed=2)])
    with pytest.raises(TypeError, match="TeachingConfig"):
        check_batchable([small("mountaincar"), {"seed": 1}])


def test_member_policies_are_single_run_modules_with_the_trained_weights():
    loop = BatchLoop([small("mountaincar-power", seed=s) for s in (0, 1)])
    loop.epoch()
    policies = loop.member_policies(1)
    obs = torch.randn(5, 2)
    with torch.no_grad():
        stacked_mean = loop.teacher.net(obs.expand(3, 5, 2))[1]
        single_mean = policies["teacher"].mean_net(obs)
    torch.testing.assert_close(stacked_mean, single_mean, atol=1e-6, rtol=1e-5)
    assert set(policies) == {"teacher", "student"}


def test_tanh_is_tanh():
    x = torch.linspace(-20, 20, 10001)
    torch.testing.assert_close(tanh(x), torch.tanh(x), atol=3e-7, rtol=0)
    z = torch.randn(30, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(tanh, (z,), check_forward_ad=True)
    (grad,) = torch.autograd.grad(tanh(z).sum(), z)
    torch.testing.assert_close(grad, 1 - torch.tanh(z.detach()) ** 2)


@pytest.mark.parametrize("discrete", [False, True])
def test_the_fisher_product_is_the_hessian_of_the_kl(discrete):
    torch.manual_seed(0)
    members = [
        CategoricalPolicy(3, 4, (16, 16)) if discrete else GaussianPolicy(3, 2, (16, 16))
        for _ in range(3)
    ]
    policy = StackedPolicy(members)
    obs = torch.randn(3, 50, 3)
    params = list(policy.parameters())
    with torch.no_grad():
        old_raw = policy(obs, raw=True)
    old = policy.distribution(old_raw)
    kl = torch.distributions.kl_divergence(old, policy(obs)).mean(dim=1)
    grad_kl = flat_grad(kl.sum(), params, create_graph=True)
    v = torch.randn_like(grad_kl)
    hessian_v = flat_grad((grad_kl * v).sum(), params, retain_graph=True)
    product = fisher_product(policy, obs, old_raw, cg_damping=0.0)(v)
    torch.testing.assert_close(product, hessian_v, atol=1e-5, rtol=1e-4)


def test_conjugate_gradients_solve_each_member_as_the_single_solver_does():
    torch.manual_seed(1)
    a = torch.randn(3, 6, 6, dtype=torch.float64)
    spd = a @ a.transpose(1, 2) + 6 * torch.eye(6, dtype=torch.float64)
    b = torch.randn(3, 6, dtype=torch.float64)
    b[2] = 0.0  # a member that is solved from the start
    x = conjugate_gradients(lambda v: torch.einsum("mij,mj->mi", spd, v), b, cg_iterations=6)
    for m in range(3):
        single = conjugate_gradient(lambda v, m=m: spd[m] @ v, b[m], cg_iterations=6)
        torch.testing.assert_close(x[m], single)
        torch.testing.assert_close(spd[m] @ x[m], b[m])


def test_a_batch_resumes_from_its_state_bit_for_bit(tmp_path):
    configs = [small("cartpole-polemass", seed=s) for s in (0, 1)]
    straight = BatchLoop(configs)
    for _ in range(3):
        straight.epoch()
    first = BatchLoop(configs)
    for _ in range(2):
        first.epoch()
    torch.save(first.state_dict(), tmp_path / "batch.pt")
    resumed = BatchLoop(configs)
    resumed.load_state_dict(torch.load(tmp_path / "batch.pt", weights_only=True))
    resumed.epoch()
    for a, b in zip(straight.histories(), resumed.histories(), strict=True):
        pd.testing.assert_frame_equal(without_wall_time(a), without_wall_time(b))
