"""Running a sweep's runs in batches (``surprise-lib sweep --members K``).

:func:`group` sorts the runs that may share a batch
(:func:`surprise_lib.engine.members.check_batchable`) into batches of at most K;
:func:`execute_batch` trains one batch with :mod:`surprise_lib.experiments.executor`, the
same code that trains a run alone, and writes each member's own folder
(config, history, manifest, policies) exactly as a run alone writes it, with
the batch it trained in named in its manifest; :func:`run_batches` runs a
sweep's batches in this process, on a process pool or on Ray.

Resuming: a batch's checkpoint (every member's state in one file,
``checkpoint.pt`` in its first member's folder) is written every
``checkpoint_every`` epochs and on SIGTERM or SIGINT; after any stop, even
SIGKILL, the same command forms the same batches and resumes each from its
last checkpoint, bit for bit. Finished members are skipped, so a batch whose
members are partly done trains only the rest.
"""

from __future__ import annotations

import contextlib
import os
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

from surprise_lib.core.settings import flatten
from surprise_lib.engine.members import MAY_DIFFER
from surprise_lib.experiments import backends, executor, lifetime, runfolder
from surprise_lib.experiments.results import write_atomic
from surprise_lib.experiments.runner import Outcome, RunOptions, inspect
from surprise_lib.experiments.sweeps import RunSpec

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
        return executor.job_name(list(self.specs))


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


def _train(job: BatchJob, out: Path, options: RunOptions, progress: bool) -> str:
    """Train the batch to its end (:func:`surprise_lib.experiments.executor.train_job`)."""
    dirs = [out / s.path for s in job.specs]
    return executor.train_job(
        list(job.specs), dirs, options.checkpoint_every, options.restart, progress
    )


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
                settled.append(Outcome(str(spec.path), "busy", str(err)))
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
        except executor.Stopped:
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
    """:func:`surprise_lib.experiments.runner.run_all` for batches of at most ``members`` runs.

    Finished runs are skipped and runs of another configuration refused before
    any batch forms.
    """
    options = options or RunOptions()
    if options.gather:
        raise ValueError("batched sweeps need a shared filesystem; --gather is not supported")
    outcomes: list[Outcome] = []
    batched = []
    for spec in specs:
        found = inspect(spec, Path(out) / spec.path, options.restart)
        if found.kind == "done":
            outcomes.append(Outcome(str(spec.path), "skipped", "already done"))
        elif found.kind == "refused":
            outcomes.append(Outcome(str(spec.path), "failed", found.reason))
        else:
            batched.append(spec)
    for outcome in outcomes:
        _log(log, outcome)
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
