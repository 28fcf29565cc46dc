"""The benchmarks still run against today's library: each imports, and the floor
benchmark's phase timers wrap functions the epoch really calls.

The benchmarks themselves are timed by hand (they print ratios); these tests
only keep them from silently breaking when the library moves.
"""

from __future__ import annotations

import importlib.util
from collections import defaultdict
from pathlib import Path

import pytest

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


def _load(name: str):
    spec = importlib.util.spec_from_file_location(f"benchmark_{name}", BENCHMARKS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("name", sorted(p.stem for p in BENCHMARKS.glob("*.py")))
def test_every_benchmark_imports(name: str) -> None:
    assert callable(_load(name).main)


def test_every_phase_of_the_floor_benchmark_is_timed_in_an_epoch() -> None:
    floor = _load("floor")
    loop = floor.loop_of("mountaincar", 2)
    table: dict[str, float] = defaultdict(float)
    loop.epoch()  # the first epoch clones no Student from a trained Teacher yet
    with floor.phases(table):
        loop.epoch()
    assert set(table) == set(floor.PHASES), f"never called: {set(floor.PHASES) - set(table)}"
    assert all(seconds > 0 for seconds in table.values())
    for owner, attr in floor.PHASES.values():  # and every wrapper is taken off again
        assert not getattr(getattr(owner, attr), "__name__", "").startswith("wrapper")


def test_the_floor_gives_the_median_rounds_share_beside_the_best(monkeypatch) -> None:
    """Every round's epoch is kept: the median round's share is taken against the
    same floor as the best round's (here three rounds of 4, 1 and 2 seconds on a
    floor of 0.5 s, with the epoch, the profile and the GEMM timings faked)."""
    floor = _load("floor")

    class Loop:
        def epoch(self) -> None:
            pass

    shape = (17, 1000, 128, 128)
    monkeypatch.setattr(floor, "loop_of", lambda task, members: Loop())
    monkeypatch.setattr(floor, "profiled_flops", lambda loop: {shape: 25e9})
    monkeypatch.setattr(floor, "gemm_rate", lambda s, seconds=0.3: 50e9)
    monkeypatch.setattr(floor, "physics_seconds", lambda loop: 0.0)
    clock = iter([0.0, 4.0, 10.0, 11.0, 20.0, 22.0])
    monkeypatch.setattr(floor.time, "perf_counter", lambda: next(clock))
    row = floor.measure("mountaincar", 2, rounds=3)
    assert row["floor s"] == pytest.approx(0.5)
    assert row["epoch s/member"] == pytest.approx(1.0 / 2)
    assert row["at the floor"] == pytest.approx(0.5 / 1.0)
    assert row["at the floor, median round"] == pytest.approx(0.5 / 2.0)


def test_the_floor_counts_mujocos_physics_on_halfcheetah_only() -> None:
    floor = _load("floor")
    assert floor.physics_seconds(floor.loop_of("mountaincar", 1)) == 0.0
    assert floor.physics_seconds(floor.loop_of("halfcheetah", 1)) > 0.0


def test_the_floor_at_each_shape_takes_each_shapes_own_rate() -> None:
    floor = _load("floor")
    gflop = {"(1, 8, 8, 8)": 2.0, "(4, 512, 128, 128)": 30.0, "(1, 2, 2, 2)": 0.01}
    rates = {"(1, 8, 8, 8)": 4.0, "(4, 512, 128, 128)": 60.0}  # the smallest not timed
    largest, each = floor.floors(gflop, rates, physics=1.5)
    assert largest == pytest.approx(32.01 / 60.0 + 1.5)
    assert each == pytest.approx(2.0 / 4.0 + 30.0 / 60.0 + 0.01 / 60.0 + 1.5)
    assert each > largest  # a small shape's slower rate raises the floor


def test_the_floor_counts_every_matrix_product_once_in_place_or_not() -> None:
    import torch
    from torch.profiler import ProfilerActivity, profile

    floor = _load("floor")
    x, w, c = torch.randn(3, 5, 7), torch.randn(3, 7, 2), torch.randn(3, 5, 2)
    a, b = torch.randn(4, 6), torch.randn(6, 9)
    with profile(activities=[ProfilerActivity.CPU], record_shapes=True) as prof:
        torch.bmm(x, w)
        torch.baddbmm(c, x, w)
        c.clone().baddbmm_(x, w)  # TRPO's tangent pass; the profiler counts it no FLOPs
        torch.mm(a, b)
        torch.addmm(torch.zeros(9), a, b)
        x @ w  # matmul, which dispatches to bmm: counted there, once
    counted = floor.product_flops(prof.key_averages(group_by_input_shape=True))
    assert counted == {(3, 5, 7, 2): 4 * 2.0 * 3 * 5 * 7 * 2, (1, 4, 6, 9): 2 * 2.0 * 4 * 6 * 9}


def test_the_floor_counts_the_samplers_numpy_forward_passes() -> None:
    floor = _load("floor")
    loop = floor.loop_of("mountaincar", 2)
    by_shape: dict = defaultdict(float)
    with floor.numpy_products(by_shape):
        loop.teacher_sampler.collect(loop.teacher, 3)
    members, n = 2, loop.settings.num_envs
    widths = [(w.shape[2], w.shape[1]) for w in loop.teacher.net.weights]
    assert dict(by_shape) == {
        (members, n, k, out): 3 * 2.0 * members * n * k * out for k, out in widths
    }
    assert floor.engine_sampler.numpy_stacked_mlp.__name__ == "numpy_stacked_mlp"


def test_the_line_search_benchmark_compares_against_the_whole_stack() -> None:
    import torch

    line_search = _load("line_search")
    assert line_search.every_member(torch.tensor([True, False, True])).tolist() == [0, 1, 2]
    assert line_search.every_member(torch.tensor([True, True])) is None
