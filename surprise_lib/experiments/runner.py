"""Running many runs: resumable, checkpointed, on a process pool or a Ray cluster.

:func:`execute` runs one :class:`~surprise_lib.experiments.sweeps.RunSpec` into its
folder (layout in :mod:`surprise_lib.experiments.results`): a finished run with the same
configuration is skipped; an unfinished one resumes from ``checkpoint.pt``
(written every ``checkpoint_every`` epochs and on SIGTERM/SIGINT), and the
resumed run is bit-identical to one that never stopped. A checkpoint or a
folder made by another configuration or another version of the code is
refused with a message, or discarded with ``restart=True``; a finished run of
the same configuration is never recomputed (delete its folder to rerun it).

:func:`run_all` runs a list of specs, longest first, on ``workers``
processes (``backend="local"``: a spawn process pool, one torch and one BLAS
thread per worker) or as Ray tasks (``backend="ray"``), with a tqdm bar and
a log file; a failed run is recorded with its traceback and does not stop
the others.

A run folder is held by one process at a time (a lock on ``run.lock`` in
it): a second process asked for the same run gets a "busy" outcome that names
the holder, instead of writing beside it. Once a process received SIGTERM or
SIGINT it starts no further run, and a pool worker whose driver died stops at
its next epoch with a checkpoint, so stopping or killing a sweep's driver
leaves no run going on behind it.
"""

from __future__ import annotations

import itertools
import os
import time
import traceback
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

from surprise_lib.experiments import backends, executor, lifetime, results, runfolder
from surprise_lib.experiments.costs import estimate_seconds
from surprise_lib.experiments.results import ResultsError, write_atomic
from surprise_lib.experiments.sweeps import RunSpec

__all__ = ["Outcome", "RunOptions", "State", "execute", "finished", "inspect", "run_all"]

CHECKPOINT = executor.CHECKPOINT
LOCK = lifetime.LOCK


@dataclass(frozen=True)
class RunOptions:
    """How runs are executed (not part of any run's configuration)."""

    checkpoint_every: int = 10
    """epochs between checkpoints (one is also written on SIGTERM or SIGINT)"""
    restart: bool = False
    """discard checkpoints or folders made by another configuration or code, and start again
    (a finished run of the same configuration is kept: delete its folder to rerun it)"""
    gather: bool = False
    """sweeps on Ray: tasks get the driver's copy of their folder and send their files back
    (clusters without a shared filesystem)"""


@dataclass
class Outcome:
    """What became of one run."""

    path: str
    status: str  # done, skipped, busy (held by another process), failed, interrupted
    message: str = ""
    wall_time_s: float = 0.0
    files: dict[str, bytes] = field(default_factory=dict)


@dataclass(frozen=True)
class State:
    """What a run folder holds, decided once (:func:`inspect`)."""

    kind: Literal["done", "resume", "start", "refused"]
    reason: str = ""
    manifest: dict[str, Any] | None = None
    stamp: int | None = None  # the manifest's mtime when decided (None: no manifest)


def _stamp(run_dir: Path) -> int | None:
    try:
        return (run_dir / "manifest.json").stat().st_mtime_ns
    except FileNotFoundError:
        return None


def inspect(spec: RunSpec, run_dir: Path, restart: bool = False) -> State:
    """Whether ``run_dir`` holds this very run finished (done), a part of it
    (resume), nothing of it (start, also for a foreign folder with ``restart``)
    or another configuration's run or an unreadable one (refused)."""
    stamp = _stamp(run_dir)
    if stamp is None:
        return State("start")
    try:
        manifest = results.read_manifest(run_dir)
        stored = results.read_config(run_dir)
    except ResultsError as err:
        if restart:
            return State("start", stamp=stamp)
        return State("refused", f"{err}; pass restart to start this run afresh", stamp=stamp)
    retired = results.retired_settings(run_dir)
    if stored != spec.config or retired:
        if restart:
            return State("start", stamp=stamp)
        reason = f"{run_dir}: holds a run of another configuration; pass restart to replace it"
        if retired:
            reason = (
                f"{run_dir}: holds a run of a retired code path ({', '.join(retired)} = true), "
                "a closed code version; give the new runs another variant label, or pass "
                "restart to replace it"
            )
        return State("refused", reason, stamp=stamp)
    complete = manifest["status"] == "done" and set(spec.snapshots) <= set(
        manifest.get("snapshot_epochs", [])
    )
    return State("done" if complete else "resume", manifest=manifest, stamp=stamp)


def finished(spec: RunSpec, run_dir: Path) -> bool:
    """Whether ``run_dir`` holds this very run, finished, with all its snapshots."""
    return inspect(spec, run_dir).kind == "done"


def _train(spec: RunSpec, run_dir: Path, options: RunOptions, progress: bool) -> str:
    """Train the run to its end as a job of one member (:mod:`surprise_lib.experiments.executor`);
    returns how it began ("" or "resumed from ...")."""
    message = executor.train_job(
        [spec], [run_dir], options.checkpoint_every, options.restart, progress
    )
    if message:
        _say(f"resuming {spec.path} {message.removeprefix('resumed ')}")
    return message


def _say(line: str) -> None:
    import sys

    print(line, file=sys.stderr, flush=True)


def sent_files(
    spec: RunSpec, out: str | os.PathLike, options: RunOptions
) -> dict[str, bytes] | None:
    """What the driver sends along with a task: with ``options.gather``, its
    copy of the run's folder (see :func:`execute`), else nothing."""
    return runfolder.gathered(Path(out) / spec.path) if options.gather else None


def execute(
    spec: RunSpec,
    out: str | os.PathLike,
    options: RunOptions | None = None,
    files: dict[str, bytes] | None = None,
    state: State | None = None,
    progress: bool = False,
) -> Outcome:
    """Run (or skip, or resume) one run into ``out / spec.path``; never raises for a
    failure of the run itself (the outcome and the manifest record it).
    ``progress`` shows a bar over the run's epochs.

    ``state`` is what the caller decided the folder holds (:func:`inspect`;
    None: decide here). ``files`` is the driver's copy of the run's folder,
    sent along with ``options.gather`` to a machine that does not share the
    driver's disk: it is written first into a folder that holds no run yet, so
    an interrupted run resumes from its checkpoint wherever it lands.
    """
    options = options or RunOptions()
    run_dir = Path(out) / spec.path
    start = time.perf_counter()
    why = lifetime.stop_reason()
    if why is not None:
        return Outcome(str(spec.path), "interrupted", f"not started: {why}")
    if files and not (run_dir / "manifest.json").exists():
        state = None  # the folder is about to be filled from the driver's copy
    elif state is None:
        state = inspect(spec, run_dir, options.restart)
    if state is not None and state.kind == "done":  # no lock: the folder may be read-only
        return _finished_outcome(spec, run_dir, options)
    if state is not None and state.kind == "refused":
        return Outcome(str(spec.path), "failed", state.reason)
    try:
        with lifetime.in_run(), lifetime.claim(run_dir) as release:
            outcome = _execute_claimed(spec, run_dir, options, files, state, start, progress)
            if outcome.status in ("done", "skipped"):
                release()
    except lifetime.LockedError as err:
        return Outcome(str(spec.path), "busy", str(err))
    return outcome


def _finished_outcome(spec: RunSpec, run_dir: Path, options: RunOptions) -> Outcome:
    files = runfolder.gathered(run_dir) if options.gather else {}
    return Outcome(str(spec.path), "skipped", "already done", 0.0, files)


def _execute_claimed(
    spec: RunSpec,
    run_dir: Path,
    options: RunOptions,
    files: dict[str, bytes] | None,
    state: State | None,
    start: float,
    progress: bool,
) -> Outcome:
    """:func:`execute` once the folder is held: the decision is taken again only
    if the folder changed since it was made (or was just filled from ``files``)."""
    if state is None:
        for name, data in (files or {}).items():
            write_atomic(run_dir / name, data)
    if state is None or _stamp(run_dir) != state.stamp:
        state = inspect(spec, run_dir, options.restart)
    if state.kind == "refused":
        return Outcome(str(spec.path), "failed", state.reason)
    if state.kind == "done":
        return _finished_outcome(spec, run_dir, options)
    if state.kind == "start" or not (run_dir / "config.json").exists():
        write_atomic(run_dir / "config.json", spec.config.to_json(indent=1))
    try:
        with lifetime.catch_signals():
            message = _train(spec, run_dir, options, progress)
        status = "done"
    except executor.Stopped:
        status, message = "interrupted", f"{lifetime.stop_reason()}; resumes from its checkpoint"
    except Exception:
        status, message = "failed", traceback.format_exc()
        runfolder.write_json(
            run_dir / "manifest.json",
            runfolder.manifest(spec, "failed", error=message, started=None),
        )
    files = runfolder.gathered(run_dir) if options.gather else {}
    return Outcome(str(spec.path), status, message, time.perf_counter() - start, files)


# ---------------------------------------------------------------------- many runs
def run_all(
    specs: list[RunSpec],
    out: str | os.PathLike,
    *,
    workers: int | None = 1,
    backend: str = "local",
    address: str | None = None,
    options: RunOptions | None = None,
    log: Callable[[str], None] | None = None,
    progress: bool = False,
) -> list[Outcome]:
    """Run every spec (longest first) and return their outcomes.

    ``backend`` "local" runs ``workers`` spawned processes (1 or None: in
    this process); "ray" runs Ray tasks on the cluster at ``address``, at most
    ``workers`` at a time (None: as many as the cluster has CPUs), or on a
    local Ray with ``workers`` CPUs (None: this machine's cores).

    Each run's folder in this driver's ``out`` is inspected once: finished
    runs are skipped without being sent out, a folder of another
    configuration is refused (unless ``options.restart``), and the others go
    out with that decision. With ``options.gather`` (clusters without a
    shared filesystem) each Ray task gets the driver's copy of its folder, so
    an interrupted run resumes from its checkpoint, and sends its files back;
    the driver writes them unless its folder came to hold another
    configuration meanwhile.
    """
    from tqdm.auto import tqdm

    options = options or RunOptions()
    if backend not in ("local", "ray"):
        raise ValueError(f"backend must be 'local' or 'ray', got {backend!r}")
    specs = sorted(_unique(specs), key=lambda s: -estimate_seconds(s.config))
    states = [inspect(spec, Path(out) / spec.path, options.restart) for spec in specs]
    settled = [
        Outcome(str(spec.path), "skipped", "already done")
        if state.kind == "done"
        else Outcome(str(spec.path), "failed", state.reason)
        for spec, state in zip(specs, states, strict=True)
        if state.kind in ("done", "refused")
    ]
    pending = [
        (spec, state)
        for spec, state in zip(specs, states, strict=True)
        if state.kind in ("start", "resume")
    ]
    outcomes = _dispatch(pending, out, options, workers, backend, address)
    by_path = {str(spec.path): spec for spec, _ in pending}
    done: list[Outcome] = []
    with tqdm(total=len(specs), disable=not progress, desc="runs", unit="run") as bar:
        for outcome in itertools.chain(settled, outcomes):
            if outcome.files:
                outcome = _receive(outcome, by_path[outcome.path], Path(out), options)
            done.append(outcome)
            bar.set_postfix(failed=sum(o.status in ("failed", "interrupted") for o in done))
            bar.update()
            if log is not None:
                log(_log_line(outcome))
    return done


def _dispatch(pending, out, options, workers, backend, address) -> Iterator[Outcome]:
    """The outcomes of the ``(spec, state)`` pairs, from wherever they run."""
    if not pending:
        return iter(())
    if backend == "ray":
        finishing = backends.ray_tasks(execute, pending, out, options, workers, address, sent_files)
    elif workers is not None and workers > 1:
        finishing = backends.process_pool(execute, pending, out, options, workers)
    else:
        return (execute(spec, out, options, state=state) for spec, state in pending)
    return (
        outcome if error is None else Outcome(str(spec.path), "failed", error)
        for spec, outcome, error in finishing
    )


def _log_line(outcome: Outcome) -> str:
    line = f"{outcome.status:11s} {outcome.path} ({outcome.wall_time_s:.0f} s)"
    if outcome.status == "failed":
        line += "\n" + outcome.message.rstrip()
    elif outcome.status == "busy":
        line += f": {outcome.message}"
    elif outcome.status == "done" and outcome.message:
        line += f", {outcome.message}"
    return line


def _receive(outcome: Outcome, spec: RunSpec, out: Path, options: RunOptions) -> Outcome:
    """Write the files a task sent back into the driver's folder, unless that
    folder came to hold another configuration's run meanwhile."""
    run_dir = out / spec.path
    state = inspect(spec, run_dir, options.restart)
    if state.kind == "refused":
        reason = f"files not written: {state.reason}"
        return replace(outcome, status="failed", message=reason, files={})
    for name, data in outcome.files.items():
        write_atomic(run_dir / name, data)
    if outcome.status == "done":  # the driver's old checkpoint is stale
        (run_dir / CHECKPOINT).unlink(missing_ok=True)
    return outcome


def _unique(specs: list[RunSpec]) -> list[RunSpec]:
    """One spec per folder (two sweeps may ask for the same run)."""
    seen: dict[Path, RunSpec] = {}
    for spec in specs:
        other = seen.setdefault(spec.path, spec)
        if other.config != spec.config:
            raise ValueError(
                f"two runs of different configurations would share the folder {spec.path}; "
                "give their variants different labels"
            )
        if set(spec.snapshots) - set(other.snapshots):
            seen[spec.path] = RunSpec(
                other.config, other.variant, other.changes,
                tuple(sorted(set(other.snapshots) | set(spec.snapshots))),
            )  # fmt: skip
    return list(seen.values())
