"""Running a sweep's runs in batches (``surprise-lib sweep --members K``).

:func:`group` sorts the runs that may share a batch
(:func:`surprise_lib.batch_members.check_batchable`) into batches of at most K;
:func:`execute_batch` trains one batch with
:class:`~surprise_lib.batching.BatchLoop` and writes each member's own folder
(config, history, manifest, policies) exactly as a run alone writes it, with
the batch it trained in named in its manifest; :func:`run_batches` runs a
sweep's batches in this process, on a process pool or on Ray.

Resuming: a batch's checkpoint (every member's state in one file,
``batch-checkpoint.pt`` in its first member's folder) is written every
``checkpoint_every`` epochs and on SIGTERM or SIGINT; after any stop, even
SIGKILL, the same command forms the same batches and resumes each from its
last checkpoint, bit for bit. Finished members are skipped, so a batch whose
members are partly done trains only the rest. A run that holds a checkpoint
of a single-run process finishes alone, on that path.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import os
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace

from surprise_lib import backends, lifetime, results, runfolder
from surprise_lib.batch_members import MAY_DIFFER, fast_flags
from surprise_lib.results import write_atomic
from surprise_lib.runner import CHECKPOINT, Outcome, RunOptions, execute, inspect
from surprise_lib.settings import flatten
from surprise_lib.sweeps import RunSpec
from surprise_lib.training import train

BATCH_CHECKPOINT = "batch-checkpoint.pt"

#: A batch holds at most this many environment steps per epoch over all its
#: members (20 classic-task runs, 4 HalfCheetah runs): beyond it TRPO's stacked
#: tensors outgrow the processor's caches and each member trains slower than
#: alone (measured: a HalfCheetah member's TRPO step took 0.5 s per epoch in a
#: batch of 4 and 1.4 s in a batch of 16).
MAX_BATCH_STEPS = 20_000


@dataclass(frozen=True)
class BatchJob:
    """The runs of one batch, in training order."""

    specs: tuple[RunSpec, ...]

    @property
    def name(self) -> str:
        """A name that depends only on the member folders (so a rerun finds its checkpoint)."""
        digest = hashlib.sha256("\n".join(str(s.path) for s in self.specs).encode()).hexdigest()
        return f"batch-{digest[:12]}"


def _batch_key(spec: RunSpec) -> str:
    """What members of one batch must share: every setting but :data:`MAY_DIFFER`
    (``method`` only as "has a Student or not": ours with surprise, TRPO and PPO alone)."""
    settings = flatten(spec.config.to_dict())
    method = spec.config.method
    kind = "student" if method in ("ours", "surprise") else method
    shared = {k: v for k, v in settings.items() if k not in MAY_DIFFER}
    return repr(sorted(shared.items())) + kind


def group(specs: list[RunSpec], members: int) -> list[BatchJob]:
    """The specs in batches of at most ``members`` runs that may share one (and
    at most :data:`MAX_BATCH_STEPS` environment steps per epoch); runs with
    policy snapshots each form a batch of their own. The grouping depends only
    on the specs, so the same sweep always forms the same batches."""
    if members < 1:
        raise ValueError(f"--members must be at least 1, got {members}")
    by_key: dict[str, list[RunSpec]] = {}
    for spec in sorted(specs, key=lambda s: str(s.path)):
        key = _batch_key(spec) + (str(spec.path) if spec.snapshots else "")
        by_key.setdefault(key, []).append(spec)
    jobs = []
    for key in sorted(by_key):
        runs = by_key[key]
        size = max(1, min(members, MAX_BATCH_STEPS // runs[0].config.batch_size))
        jobs += [BatchJob(tuple(runs[i : i + size])) for i in range(0, len(runs), size)]
    return jobs


def _member_view(loop, m: int) -> SimpleNamespace:
    """What :mod:`surprise_lib.runfolder` reads of a loop, for member ``m``."""
    policies = loop.member_policies(m)
    return SimpleNamespace(
        rows=loop.rows[m],
        history=lambda: loop.histories()[m],
        teacher=SimpleNamespace(policy=policies["teacher"]),
        student=policies.get("student"),
    )


def _load(path: Path, job: BatchJob, restart: bool):
    import torch

    if not path.exists():
        return None
    try:
        saved = torch.load(path, weights_only=True)
        problem = None
        if saved.get("configs") != [s.config.to_json() for s in job.specs]:
            problem = "was written for other members"
        elif saved.get("code_fingerprint") != results.code_fingerprint():
            problem = "was written by other code"
    except Exception as err:  # a torn or foreign file
        problem = f"cannot be read ({type(err).__name__}: {err})"
    if problem is None:
        return saved["loop"]
    if restart:
        path.unlink()
        return None
    raise results.ResultsError(f"{path} {problem}; pass restart to discard it and start again")


def _save(path: Path, job: BatchJob, loop) -> None:
    import torch

    buffer = io.BytesIO()
    torch.save(
        {
            "configs": [s.config.to_json() for s in job.specs],
            "code_fingerprint": results.code_fingerprint(),
            "loop": loop.state_dict(),
        },
        buffer,
    )
    write_atomic(path, buffer.getvalue())


def _train(job: BatchJob, out: Path, options: RunOptions, progress: bool) -> str:
    """Train the batch to its end (raises ``lifetime``'s stop as ``_Stopped``)."""
    import torch

    from surprise_lib.batching import BatchLoop

    torch.set_num_threads(1)
    dirs = [out / s.path for s in job.specs]
    checkpoint = dirs[0] / BATCH_CHECKPOINT
    loop = BatchLoop([s.config for s in job.specs])
    saved = _load(checkpoint, job, options.restart)
    began = ""
    started = results.now()
    if saved is not None:
        loop.load_state_dict(saved)
        began = f"resumed with its batch from epoch {loop.epochs_done}"
    batch = {"name": job.name, "members": [str(s.path) for s in job.specs]}
    epochs = job.specs[0].config.epochs

    def write(status: str, **more) -> None:
        for m, (spec, run_dir) in enumerate(zip(job.specs, dirs, strict=True)):
            view = _member_view(loop, m)
            runfolder.write_progress(run_dir, spec, view, status, started, batch=batch, **more)

    write("running")
    last_saved = loop.epochs_done

    def after_epoch(loop) -> None:
        nonlocal last_saved
        stopping = lifetime.stop_reason() is not None
        if stopping or loop.epochs_done - last_saved >= options.checkpoint_every:
            _save(checkpoint, job, loop)
            last_saved = loop.epochs_done
            if stopping and loop.epochs_done < epochs:
                write("interrupted")
                raise _Stopped
            write("running")

    desc = f"{job.specs[0].config.experiment}: batch of {len(job.specs)}"
    train(loop, epochs, on_epoch=after_epoch, progress=progress, desc=desc)
    for m, run_dir in enumerate(dirs):
        view = _member_view(loop, m)
        policies = runfolder.save_final_policies(run_dir, view)
        runfolder.write_progress(
            run_dir, job.specs[m], view, "done", started, batch=batch, final_policies=policies
        )
    checkpoint.unlink(missing_ok=True)
    return began


class _Stopped(Exception):
    pass


def execute_batch(
    job: BatchJob,
    out: str | os.PathLike,
    options: RunOptions | None = None,
    state=None,
    progress: bool = False,
) -> list[Outcome]:
    """Train (or skip, or resume) one batch; one outcome per member. Never raises
    for a failure of the training itself (the outcomes and manifests record it)."""
    options = options or RunOptions()
    out = Path(out)
    start = time.perf_counter()
    why = lifetime.stop_reason()
    if why is not None:
        return [Outcome(str(s.path), "interrupted", f"not started: {why}") for s in job.specs]
    settled, todo, releases = [], [], []
    with contextlib.ExitStack() as held:
        held.enter_context(lifetime.in_run())
        for spec in job.specs:
            run_dir = out / spec.path
            try:
                release = held.enter_context(lifetime.claim(run_dir))
            except lifetime.LockedError as err:
                settled.append(Outcome(str(spec.path), "failed", str(err)))
                continue
            found = inspect(spec, run_dir, options.restart)
            if found.kind == "done":
                release()
                settled.append(Outcome(str(spec.path), "skipped", "already done"))
            elif found.kind == "refused":
                settled.append(Outcome(str(spec.path), "failed", found.reason))
            else:
                if found.kind == "start" or not (run_dir / "config.json").exists():
                    write_atomic(run_dir / "config.json", spec.config.to_json(indent=1))
                todo.append(spec)
                releases.append(release)
        if not todo:
            return settled
        job = BatchJob(tuple(todo))
        try:
            with lifetime.catch_signals():
                message = _train(job, out, options, progress)
            status = "done"
            for release in releases:
                release()
        except _Stopped:
            status, message = (
                "interrupted",
                f"{lifetime.stop_reason()}; resumes from its checkpoint",
            )
        except Exception:
            status, message = "failed", traceback.format_exc()
            for spec in todo:
                runfolder.write_json(
                    out / spec.path / "manifest.json",
                    runfolder.manifest(spec, "failed", error=message, started=None),
                )
    elapsed = time.perf_counter() - start
    return settled + [Outcome(str(s.path), status, message, elapsed) for s in todo]


def run_batches(
    specs: list[RunSpec],
    out: str | os.PathLike,
    *,
    members: int,
    workers: int | None = 1,
    backend: str = "local",
    address: str | None = None,
    options: RunOptions | None = None,
    log=None,
    progress: bool = False,
) -> list[Outcome]:
    """:func:`surprise_lib.runner.run_all` for batches of at most ``members`` runs.

    Finished runs are skipped and runs of another configuration refused before
    any batch forms; a run holding a single-run checkpoint finishes alone, and
    so does a run with a ``fast`` flag set (``batch_members.fast_flags``),
    which only the single-run path honours.
    """
    options = options or RunOptions()
    if options.gather:
        raise ValueError("batched sweeps need a shared filesystem; --gather is not supported")
    outcomes: list[Outcome] = []
    batched, alone = [], []
    for spec in specs:
        found = inspect(spec, Path(out) / spec.path, options.restart)
        if found.kind == "done":
            outcomes.append(Outcome(str(spec.path), "skipped", "already done"))
        elif found.kind == "refused":
            outcomes.append(Outcome(str(spec.path), "failed", found.reason))
        elif (Path(out) / spec.path / CHECKPOINT).exists() or fast_flags(spec.config):
            alone.append(spec)
        else:
            batched.append(spec)
    for outcome in outcomes:
        _log(log, outcome)
    for spec in alone:
        outcomes.append(_log(log, execute(spec, out, options, progress=progress)))
    jobs = group(batched, members)
    pending = [(job, None) for job in jobs]
    if backend == "ray":
        finishing = backends.ray_tasks(
            execute_batch, pending, out, options, workers, address, lambda *a: None
        )
    elif workers is not None and workers > 1 and len(jobs) > 1:
        finishing = backends.process_pool(execute_batch, pending, out, options, workers)
    else:
        finishing = (
            (job, execute_batch(job, out, options, progress=progress), None) for job in jobs
        )
    for job, done, error in finishing:
        if error is not None:
            done = [Outcome(str(s.path), "failed", error) for s in job.specs]
        for outcome in done:
            outcomes.append(_log(log, outcome))
    return outcomes


def _log(log, outcome: Outcome) -> Outcome:
    if log is not None:
        line = f"{outcome.status:11s} {outcome.path} ({outcome.wall_time_s:.0f} s)"
        if outcome.status == "failed":
            line += "\n" + outcome.message.rstrip()
        elif outcome.message and outcome.status == "done":
            line += f", {outcome.message}"
        log(line)
    return outcome
