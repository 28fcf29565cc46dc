"""``torch.compile`` on CPU against the eager engine: the value fit's step and TRPO's CG solve.

The value fit is hundreds of small steps per epoch (HalfCheetah: 10 passes
over 5,000 rows, 64 at a time), each a forward pass, its backward pass by
hand (:class:`~surprise_lib.learning.jacobian.LinearisedMLP`) and a
:class:`~surprise_lib.learning.stacked.MemberAdam` step. Inductor could fuse
the elementwise work between the matrix products and take the Python out of
each step. Whether it may replace the eager step depends on two things this
benchmark prints beside the times:

- **bits**: does the compiled step give the eager step's numbers exactly?
  If not, it is a new code version (the mixed-version check applies);
- **slots**: does a member get the same bits in batches of other sizes (two,
  three, half the batch, one fewer: :func:`smaller_batches`)? This
  is the engine's guarantee (``run(cfg) == run_batch([cfg])[0]``); a compiled
  kernel that vectorises across the batch could break it.

TRPO's conjugate gradient is the other half of the arithmetic: ten Fisher
products (:func:`~surprise_lib.learning.trpo.fisher_product`) per update, each
a tangent and a cotangent pass through the policy. Its data-dependent stop
(a member whose residual vanishes) breaks the compiled graph there.

Both run on the task's own networks, as the batched loop builds them
(:func:`floor.loop_of`), on random inputs of the loop's shapes. The two ways
are timed alternately, ``--rounds`` times, and the best of each kept.

Run (one torch thread, as the runner trains)::

    .venv/bin/python benchmarks/compiled.py --task halfcheetah cartpole
"""

from __future__ import annotations

import argparse
import copy
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from floor import EXPERIMENTS, MEMBERS, loop_of  # noqa: E402

from surprise_lib.learning.jacobian import LinearisedMLP  # noqa: E402
from surprise_lib.learning.stacked import MemberAdam, StackedPolicy, StackedValue  # noqa: E402
from surprise_lib.learning.trpo import conjugate_gradients, fisher_product  # noqa: E402

STEPS = 50  # value-fit steps per timed round
SOLVES = 3  # CG solves per timed round


def gradients(net, x: torch.Tensor, y: torch.Tensor):
    """The value fit's step without the optimiser (as ``fit_values`` takes it):
    the mean squared error's gradients for every member, by hand."""
    hidden: list[torch.Tensor] = []
    residual = net(x, record=hidden).squeeze(-1) - y
    cotangent = residual.mul(2 / x.shape[1]).unsqueeze(-1)
    return LinearisedMLP(net, x, hidden).vjp(cotangent)


class Fit:
    """One copy of the task's value function with its own optimiser, stepped
    by ``grad_fn`` (eager :func:`gradients` or a compiled one)."""

    def __init__(self, value_fn: StackedValue, lr: float, grad_fn) -> None:
        self.value_fn = copy.deepcopy(value_fn)
        self.optimizer = MemberAdam(self.value_fn.parameters(), lr=lr)
        self.grad_fn = grad_fn
        net = self.value_fn.net
        self.params = list(net.weights) + list(net.biases)

    @torch.no_grad()
    def step(self, x: torch.Tensor, y: torch.Tensor) -> None:
        d_weights, d_biases = self.grad_fn(self.value_fn.net, x, y)
        for p, g in zip(self.params, d_weights + d_biases, strict=True):
            p.grad = g
        self.optimizer.step()

    def state(self) -> list[torch.Tensor]:
        return [p.detach().clone() for p in self.params]


def inputs(members: int, rows: int, obs_dim: int, steps: int, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    return [
        (torch.randn(members, rows, obs_dim, generator=g), torch.randn(members, rows, generator=g))
        for _ in range(steps)
    ]


def seconds_per_step(fit: Fit, data) -> float:
    start = time.perf_counter()
    for x, y in data:
        fit.step(x, y)
    return (time.perf_counter() - start) / len(data)


def largest_difference(a: list[torch.Tensor], b: list[torch.Tensor]) -> float:
    """The largest difference of two parameter lists, relative to the largest entry."""
    return max(
        ((p - q).abs().max() / q.abs().max().clamp_min(1e-30)).item()
        for p, q in zip(a, b, strict=True)
    )


def slot_bits(value_fn: StackedValue, lr: float, grad_fn, data, keep: int) -> bool:
    """Do the first ``keep`` members take the same bits in the whole batch and
    in a batch of ``keep`` (their own slots, the same inputs)?"""
    small = copy.deepcopy(value_fn)
    for p in small.parameters():
        p.data = p.data[:keep].clone()
    whole, part = Fit(value_fn, lr, grad_fn), Fit(small, lr, grad_fn)
    for x, y in data:
        whole.step(x, y)
        part.step(x[:keep], y[:keep])
    return all(torch.equal(p[:keep], q) for p, q in zip(whole.state(), part.state(), strict=True))


def smaller_batches(members: int) -> list[int]:
    """The batch sizes a member's bits are checked at, beside the whole batch:
    the smallest the engine trains (two), three, half and one fewer."""
    return sorted({2, 3, members // 2, members - 1} & set(range(2, members)))


def best_of(rounds: int, ways: dict) -> dict[str, float]:
    """Each way's best time over ``rounds`` rounds, the ways taken alternately."""
    best = dict.fromkeys(ways, float("inf"))
    for _ in range(rounds):
        for name, run in ways.items():
            best[name] = min(best[name], run())
    return best


def row(
    kernel: str, shape: str, best: dict, compile_s: float, bits: tuple, slots: tuple, members: int
):
    return {
        "sizes": [*smaller_batches(members), members],
        "kernel": kernel,
        "shape": shape,
        "eager us": 1e6 * best["eager"],
        "compiled us": 1e6 * best["compiled"],
        "speed-up": best["eager"] / best["compiled"],
        "compile s": compile_s,
        "same bits": bits[0],
        "largest difference": bits[1],
        "eager slots": slots[0],
        "compiled slots": slots[1],
    }


def value_fit(loop, rounds: int) -> dict:
    value_fn, settings = loop.value_fn, loop.configs[0].teacher.value
    obs_dim = value_fn.net.weights[0].shape[2]
    stacked = value_fn.net.members  # the real members and the ballast
    data = inputs(stacked, settings.minibatch_size, obs_dim, STEPS)
    compiled = torch.compile(gradients, fullgraph=True, dynamic=False)
    start = time.perf_counter()
    Fit(value_fn, settings.lr, compiled).step(*data[0])  # compiles for this shape
    compile_s = time.perf_counter() - start
    fits = {"eager": Fit(value_fn, settings.lr, gradients)}
    fits["compiled"] = Fit(value_fn, settings.lr, compiled)
    ways = {name: lambda fit=fit: seconds_per_step(fit, data) for name, fit in fits.items()}
    best = best_of(rounds, ways)
    same = [Fit(value_fn, settings.lr, fn) for fn in (gradients, compiled)]
    for x, y in data:
        for fit in same:
            fit.step(x, y)
    a, b = same[1].state(), same[0].state()
    bits = (all(torch.equal(p, q) for p, q in zip(a, b, strict=True)), largest_difference(a, b))
    slots = tuple(
        all(slot_bits(value_fn, settings.lr, fn, data, keep) for keep in smaller_batches(stacked))
        for fn in (gradients, compiled)
    )
    shape = f"{stacked} x {settings.minibatch_size} x {obs_dim}"
    return row("value step", shape, best, compile_s, bits, slots, stacked)


def cg_direction(policy: StackedPolicy, obs, grad, damping: float, iterations: int):
    """TRPO's search direction, as :func:`~surprise_lib.learning.trpo.trpo_steps` solves it."""
    hidden: list[torch.Tensor] = []
    raw = policy(obs, raw=True, record=hidden)
    fisher = fisher_product(policy, obs, tuple(r.detach() for r in raw), damping, hidden)
    return conjugate_gradients(fisher, grad, cg_iterations=iterations)


@torch.no_grad()
def cg_solve(loop, rounds: int) -> dict:
    policy, s = loop.teacher, loop.configs[0].teacher.trpo
    members, obs_dim = policy.net.members, policy.net.weights[0].shape[2]
    rows = loop.configs[0].batch_size
    g = torch.Generator().manual_seed(1)
    obs = torch.randn(members, rows, obs_dim, generator=g)
    size = sum(p[0].numel() for p in policy.parameters())
    grad = torch.randn(members, size, generator=g)
    compiled = torch.compile(cg_direction, dynamic=False)
    solve = {"eager": cg_direction, "compiled": compiled}
    start = time.perf_counter()
    compiled(policy, obs, grad, s.cg_damping, s.cg_iterations)
    compile_s = time.perf_counter() - start

    def timed(fn) -> float:
        begin = time.perf_counter()
        for _ in range(SOLVES):
            fn(policy, obs, grad, s.cg_damping, s.cg_iterations)
        return (time.perf_counter() - begin) / SOLVES

    best = best_of(rounds, {name: lambda fn=fn: timed(fn) for name, fn in solve.items()})
    out = {k: fn(policy, obs, grad, s.cg_damping, s.cg_iterations) for k, fn in solve.items()}
    bits = (torch.equal(out["compiled"], out["eager"]),)
    bits += (largest_difference([out["compiled"]], [out["eager"]]),)

    def alike(k: str, fn, keep: int) -> bool:
        small = copy.deepcopy(policy)
        for p in small.parameters():
            p.data = p.data[:keep].clone()
        mine = fn(small, obs[:keep], grad[:keep], s.cg_damping, s.cg_iterations)
        return torch.equal(mine, out[k][:keep])

    sizes = smaller_batches(members)
    slots = tuple(all(alike(k, fn, keep) for keep in sizes) for k, fn in solve.items())
    shape = f"{members} x {rows} x {obs_dim}"
    return row("CG solve", shape, best, compile_s, bits, slots, members)


def measure(task: str, members: int, rounds: int) -> list[dict]:
    loop = loop_of(task, members)
    return [{"task": task, **value_fit(loop, rounds)}, {"task": task, **cg_solve(loop, rounds)}]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--task", nargs="+", choices=sorted(EXPERIMENTS), default=["halfcheetah"])
    parser.add_argument("--members", type=int, default=None, help="default: floor.py's")
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    torch.set_num_threads(1)
    # Every batch size the slots are checked at, and every copy of a network,
    # is a graph of its own (dynamic=False): more than dynamo's default of 8.
    torch._dynamo.config.recompile_limit = 64
    rows = [r for t in args.task for r in measure(t, args.members or MEMBERS[t], args.rounds)]
    print(f"best of {args.rounds} rounds ({STEPS} value steps, {SOLVES} CG solves), one thread")
    for row in rows:
        print(
            f"{row['task']:12s} {row['kernel']:10s} {row['shape']:15s} "
            f"eager {row['eager us']:7.0f} us  "
            f"compiled {row['compiled us']:7.0f} us  speed-up {row['speed-up']:.2f}x  "
            f"(compile {row['compile s']:.0f} s)  same bits: {row['same bits']} "
            f"(largest difference {row['largest difference']:.1e})  "
            f"member bits alike in batches of {', '.join(map(str, row['sizes']))}: "
            f"eager {row['eager slots']}, "
            f"compiled {row['compiled slots']}"
        )


if __name__ == "__main__":
    main()
