"""Many runs in one process: run_batch's members are independent, bit for bit."""

from __future__ import annotations

import math

import engine_reference as ref
import numpy as np
import pandas as pd
import pytest
import torch

from surprise_lib.core.settings import nest
from surprise_lib.engine.loop import BatchLoop, check_batchable, run_batch
from surprise_lib.engine.members import MAY_DIFFER
from surprise_lib.engine.teaching import COLUMNS, TeachingConfig, run
from surprise_lib.learning.policies import CategoricalPolicy, GaussianPolicy
from surprise_lib.learning.stacked import MemberAdam, StackedPolicy, flat_grad, tanh
from surprise_lib.learning.trpo import conjugate_gradients, fisher_product

SMALL = {"epochs": 3, "batch_size": 200, "num_envs": 2}


def small(experiment: str, **changes) -> TeachingConfig:
    return TeachingConfig(experiment=experiment, **{**SMALL, **changes})


def without_wall_time(history: pd.DataFrame) -> pd.DataFrame:
    return history.drop(columns="wall_time_s")


def beside_others(experiment: str, **cfg) -> list[TeachingConfig]:
    """``small(experiment, seed=5)`` in the third slot of nine members that
    differ from it and from one another in every field of ``MAY_DIFFER``.

    Nine, with the ballast ten: enough that real members sit both in the
    vector blocks and in the scalar tail of the stacked tensors that hold
    only a few numbers per member (a value head's bias holds one), where a
    kernel that rounds its tail otherwise would tie a member to its slot.
    """
    return [
        small(experiment, seed=1, **cfg),
        small(experiment, seed=5, method="surprise", **cfg),
        small(experiment, seed=5, **cfg),
        small(experiment, seed=5, eta0_student=0.2, **cfg),
        small(experiment, seed=5, eta0_teacher=0.03, **cfg),
        small(experiment, seed=2, method="surprise", eta0_teacher=0.0, **cfg),
        small(experiment, seed=3, eta0_teacher=0.0, eta0_student=0.0, **cfg),
        small(experiment, seed=4, eta0_teacher=0.05, eta0_student=0.05, **cfg),
        small(experiment, seed=6, method="surprise", eta0_teacher=0.01, **cfg),
    ]


def trained(configs: list[TeachingConfig]) -> BatchLoop:
    """A batch trained for its epochs with one torch thread, as run_batch trains it."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        loop = BatchLoop(configs)
        for _ in range(configs[0].epochs):
            loop.epoch()
        return loop
    finally:
        torch.set_num_threads(threads)


def member_state(loop: BatchLoop, m: int) -> dict[str, torch.Tensor]:
    """Member ``m``'s slice of every stacked network, buffer and Adam moment:
    all the next epoch would read of it besides its samplers."""
    count, state = len(loop.members), {}
    names = ("teacher", "value_fn", "student", "teacher_model", "student_model")
    for name in (n for n in names if getattr(loop, n, None) is not None):
        for key, value in getattr(loop, name).state_dict().items():
            if torch.is_tensor(value) and value.dim() and value.shape[0] == count:
                state[f"{name}.{key}"] = value[m]
    names = ("value_optimizer", "policy_optimizer", "bc_optimizer")
    for name in (n for n in names if getattr(loop, n, None) is not None):
        for i, moments in getattr(loop, name).state_dict()["state"].items():
            for key, value in moments.items():
                if value.dim():
                    state[f"{name}.{i}.{key}"] = value[m]
    return state


def assert_trains_alone_as_beside_others(configs: list[TeachingConfig], checked) -> None:
    """Each member in ``checked`` ends the batch with the history and the
    weights and moments, bit for bit, that it ends with trained alone."""
    varied = {name for name in MAY_DIFFER if len({getattr(c, name) for c in configs}) > 1}
    assert varied == set(MAY_DIFFER)
    batch = trained(configs)
    histories = batch.histories()
    for m in checked:
        alone = trained([configs[m]])
        pd.testing.assert_frame_equal(
            without_wall_time(alone.histories()[0]),
            without_wall_time(histories[m]),
            obj=f"member {m}'s history",
        )
        mine, beside = member_state(alone, 0), member_state(batch, m)
        assert mine.keys() == beside.keys()
        differ = [name for name in mine if not torch.equal(mine[name], beside[name])]
        assert not differ, f"member {m} trained alone and beside others differs in {differ}"
    assert list(histories[0].columns) == COLUMNS
    # The members really differ from one another.
    for a, b in zip(histories, histories[1:], strict=False):
        assert not without_wall_time(a).equals(without_wall_time(b))


@pytest.mark.parametrize("experiment", ["mountaincar-power", "cartpole-polemass"])
def test_a_member_trains_alone_as_beside_others(experiment):
    # Members 1 (surprise), 2 (the defaults) and 4 (another eta0_T): slots that a
    # batch of ten puts in the fused Adam's vector blocks and a run alone in its tail.
    assert_trains_alone_as_beside_others(beside_others(experiment), checked=(1, 2, 4))


def test_a_halfcheetah_member_trains_alone_as_beside_others():
    configs = beside_others("halfcheetah-headangle", epochs=2, batch_size=100, num_envs=2)
    assert_trains_alone_as_beside_others(configs, checked=(1, 2, 4))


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


@pytest.mark.parametrize("experiment", ["mountaincar-power", "cartpole-polemass"])
def test_without_the_ballast_a_lone_run_agrees_within_rounding(experiment):
    """``ballast=False`` (interactive lone runs) changes only float rounding. In
    the first epoch, before updates amplify it, every column agrees with the
    exact run to 1e-5 relative (measured: about 1e-7), except the TRPO step's
    KL: a mean of differences of nearly equal log-probabilities in float32,
    whose cancellation turns 1e-7 into about 5e-3 relative, so it gets 2e-2."""
    cfg = small(experiment, seed=3, epochs=1)
    exact = without_wall_time(run(cfg, progress=False))
    quick = without_wall_time(run(cfg, progress=False, ballast=False))
    assert list(exact.columns) == list(quick.columns)
    kl = ["policy_kl"]
    pd.testing.assert_frame_equal(exact.drop(columns=kl), quick.drop(columns=kl),
                                  check_exact=False, rtol=1e-5, atol=1e-7)  # fmt: skip
    pd.testing.assert_frame_equal(exact[kl], quick[kl], check_exact=False, rtol=2e-2)
    assert not exact.equals(quick)  # the ballast does change the bits
    with pytest.raises(TypeError, match="ballast must be True or False"):
        BatchLoop([cfg], ballast="no")


def test_the_ballast_steps_no_environment_and_learns_from_the_first_member():
    """The ballast holds its tensor positions only: the samplers step the real
    members' copies, and the ballast's batch is the first member's."""
    configs = [small("cartpole-polemass", seed=s) for s in (0, 1)]
    loop = BatchLoop(configs)
    assert len(loop.members) == 3
    for sampler in (loop.teacher_sampler, loop.student_sampler):
        assert sampler.envs.num_envs == len(configs) * SMALL["num_envs"]
    collected = loop._collect(loop.teacher_sampler, loop.teacher)
    assert len(collected) == 3 and collected[2] is collected[0] and collected[1] is not collected[0]
    assert len(BatchLoop(configs, ballast=False)._collect(loop.teacher_sampler, loop.teacher)) == 2


def test_run_is_a_batch_of_one():
    """``run(cfg)`` and ``run_batch([cfg])[0]`` are the same call, bit for bit."""
    cfg = small("cartpole-polemass", seed=2, epochs=2)
    pd.testing.assert_frame_equal(
        without_wall_time(run(cfg, progress=False)),
        without_wall_time(run_batch([cfg], progress=False)[0]),
        check_exact=True,
    )


@pytest.mark.parametrize("per_member", [(1,), (2,), (3,), (6,), (17,), (4, 4), (2, 8)])
def test_member_adam_steps_every_member_as_in_a_batch_of_one(per_member):
    # Every member of a batch of 37 is stepped as torch's fused Adam steps it in a
    # tensor of its own, its numbers padded with zeros to a multiple of 16 (the
    # layout in which no number falls in the kernel's scalar tail).
    torch.manual_seed(3)
    members, steps = 37, 6
    k = math.prod(per_member)
    pad = -k % 16
    start = torch.randn(members, *per_member)
    grads = [torch.randn(members, *per_member) * 10.0**-i for i in range(steps)]
    stacked = torch.nn.Parameter(start.clone())
    optimizer = MemberAdam([stacked], lr=1e-2)
    for g in grads:
        stacked.grad = g.clone()
        optimizer.step()
    moments = optimizer.state_dict()["state"][0]

    def padded(t: torch.Tensor) -> torch.Tensor:
        return torch.cat([t.flatten(), torch.zeros(pad)])

    for m in range(members):
        alone = torch.nn.Parameter(padded(start[m]))
        reference = torch.optim.Adam([alone], lr=1e-2, fused=True)
        for g in grads:
            alone.grad = padded(g[m])
            reference.step()
        expected = reference.state_dict()["state"][0]
        assert torch.equal(stacked[m].flatten(), alone[:k]), f"member {m}"
        for key in ("exp_avg", "exp_avg_sq"):
            assert torch.equal(moments[key][m].flatten(), expected[key][:k]), f"member {m}'s {key}"
        assert moments["step"].dtype == expected["step"].dtype
        assert moments["step"] == expected["step"] == steps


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


def test_member_models_and_batches_are_the_members_own():
    """What the chapters read of a batch's member: its dynamics models as single
    models that predict as the stacked member does (GEMM against baddbmm:
    rounding), with its replay, and its latest batches; nll is the stacked
    distribution's."""
    loop = BatchLoop([small("cartpole-xlimit", seed=s) for s in (0, 1)])
    loop.epoch()
    assert len(loop.last_batches) == len(loop.last_student_batches) == 2
    batch = loop.last_batches[1]
    obs, act, next_obs = (batch.flat(k) for k in ("obs", "env_act", "next_obs"))
    models = loop.member_models(1)
    assert set(models) == {"teacher", "student"}
    three = [t.expand(3, *t.shape) for t in (obs, act, next_obs)]  # members 0, 1, ballast
    for name, model in models.items():
        stacked = getattr(loop, f"{name}_model")
        with torch.no_grad():
            single, together = model(obs, act), stacked(three[0], three[1])
            nll = stacked.nll(*three)
        torch.testing.assert_close(single.mean, together.mean[1], atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(single.stddev, together.stddev[1], atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(nll, -together.log_prob(three[2]), rtol=0, atol=0)
        assert model.replay_size == stacked.replay.size
        torch.testing.assert_close(model.replay.inputs, stacked.replay.inputs[1], rtol=0, atol=0)
    # A snapshot: training it leaves the batch's model alone.
    before = [p.clone() for p in loop.teacher_model.parameters()]
    models["teacher"].fit(obs, act, next_obs)
    for p, q in zip(before, loop.teacher_model.parameters(), strict=True):
        assert torch.equal(p, q)
    assert BatchLoop([small("cartpole-xlimit", method="trpo")]).member_models(0) == {}


def test_tanh_is_tanh():
    x = torch.linspace(-20, 20, 10001)
    torch.testing.assert_close(tanh(x), torch.tanh(x), atol=3e-7, rtol=0)
    z = torch.randn(30, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(tanh, (z,), check_forward_ad=True)
    (grad,) = torch.autograd.grad(tanh(z).sum(), z)
    torch.testing.assert_close(grad, 1 - torch.tanh(z.detach()) ** 2)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_tanh_rounds_as_two_sigmoid_of_twice_minus_one(dtype):
    """Both paths of ``tanh`` (recording a gradient or not) give the bits of
    ``sigmoid(2 x) * 2 - 1`` computed op by op, at sizes with and without a
    scalar tail: the runs made before the fused form must stay reproducible."""
    g = torch.Generator().manual_seed(0)
    for shape in [(3, 5, 7), (17, 64, 128), (2, 1000, 3)]:
        x = 4 * torch.randn(*shape, generator=g, dtype=dtype)
        expected = torch.sigmoid(2 * x).mul(2).sub(1)
        assert torch.equal(tanh(x), expected)
        assert torch.equal(tanh(x.clone().requires_grad_()).detach(), expected)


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


def test_conjugate_gradients_solve_each_member_as_the_reference_does():
    torch.manual_seed(1)
    a = torch.randn(3, 6, 6, dtype=torch.float64)
    spd = a @ a.transpose(1, 2) + 6 * torch.eye(6, dtype=torch.float64)
    b = torch.randn(3, 6, dtype=torch.float64)
    b[2] = 0.0  # a member that is solved from the start
    x = conjugate_gradients(lambda v: torch.einsum("mij,mj->mi", spd, v), b, cg_iterations=6)
    for m in range(3):
        single = ref.conjugate_gradient(lambda v, m=m: spd[m] @ v, b[m], iterations=6)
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
