"""Running many runs: resumable, checkpointed, on a process pool or a Ray cluster.

:func:`execute` runs one :class:`~surprise_lib.sweeps.RunSpec` into its
folder (layout in :mod:`surprise_lib.results`): a finished run with the same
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
it): a second process asked for the same run gets a failed outcome that names
the holder, instead of writing beside it. Once a process received SIGTERM or
SIGINT it starts no further run, and a pool worker whose driver died stops at
its next epoch with a checkpoint, so stopping or killing a sweep's driver
leaves no run going on behind it.
"""

from __future__ import annotations

import contextlib
import itertools
import os
import signal
import threading
import time
import traceback
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from surprise_lib import backends, results
from surprise_lib.results import ResultsError, write_atomic
from surprise_lib.sweeps import RunSpec, estimate_seconds

__all__ = ["Outcome", "RunOptions", "execute", "finished", "run_all"]

CHECKPOINT = "checkpoint.pt"
LOCK = "run.lock"
# Process-wide: set once SIGTERM or SIGINT arrived, after which no run starts here.
_SIGNALLED = [False]
# In a pool worker, the driver's pid (see :func:`watch_driver`); None elsewhere.
_DRIVER_PID: int | None = None
# Held by a pool worker while it executes a run, so that it exits between runs.
_IN_RUN = threading.Lock()


@dataclass(frozen=True)
class RunOptions:
    """How runs are executed (not part of any run's configuration)."""

    checkpoint_every: int = 10
    restart: bool = False
    progress: bool = False
    gather: bool = False  # return the files to the caller instead of only writing them


@dataclass
class Outcome:
    """What became of one run."""

    path: str
    status: str  # done, skipped, failed, interrupted
    message: str = ""
    wall_time_s: float = 0.0
    files: dict[str, bytes] = field(default_factory=dict)


class _Stop(Exception):
    """Raised between epochs once SIGTERM or SIGINT arrived."""


@contextlib.contextmanager
def _stop_on_signals(flag: list[bool]) -> Iterator[None]:
    """Turn SIGTERM/SIGINT into a flag checked between epochs (main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        flag[0] = _SIGNALLED[0] = True

    previous = {s: signal.signal(s, handler) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def watch_driver(pid: int) -> None:
    """Pool-worker initializer: once ``pid`` (the driver that started this
    process) is gone, the run in progress stops at its next epoch with a
    checkpoint, and the process exits instead of waiting on as an orphan."""
    global _DRIVER_PID
    _DRIVER_PID = pid
    threading.Thread(target=_exit_when_driver_gone, name="watch-driver", daemon=True).start()


def _driver_gone() -> bool:
    return _DRIVER_PID is not None and os.getppid() != _DRIVER_PID


def _exit_when_driver_gone() -> None:
    while not _driver_gone():
        time.sleep(1.0)
    with _IN_RUN:  # wait for the run in progress to checkpoint and return
        os._exit(0)


@contextlib.contextmanager
def _claim(run_dir: Path) -> Iterator[Callable[[], None]]:
    """Hold ``run_dir`` for this process: an exclusive lock on its ``run.lock``.

    Raises :class:`ResultsError` naming the holder's pid when another process
    holds it. Yields a function that removes the lock file (for a finished
    run; an unfinished one keeps it, so a later holder locks the same file).
    """
    import fcntl

    run_dir.mkdir(parents=True, exist_ok=True)
    path = run_dir / LOCK
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.read(fd, 32).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            raise ResultsError(
                f"{run_dir}: in use by another process (pid {holder}); "
                "wait for it to stop, or stop it and run again to resume"
            ) from None
        try:  # the file may have been removed between open and lock: lock it anew
            same = os.stat(path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    os.ftruncate(fd, 0)
    os.write(fd, f"{os.getpid()}\n".encode())
    try:
        yield lambda: path.unlink(missing_ok=True)
    finally:
        os.close(fd)


def _manifest(spec: RunSpec, status: str, **extra: Any) -> dict[str, Any]:
    c = spec.config
    return {
        "format": results.MANIFEST_FORMAT,
        "status": status,
        "experiment": c.experiment,
        "method": c.method,
        "seed": c.seed,
        "variant": spec.variant,
        "changes": spec.changes,
        "epochs": c.epochs,
        "snapshot_epochs": list(spec.snapshots),
        "config_sha256": results.sha256(c.to_json(indent=1)),
        **results.environment_info(),
        "updated": results.now(),
        "pid": os.getpid(),
        **extra,
    }


def _write_json(path: Path, data: dict[str, Any]) -> None:
    import json

    write_atomic(path, json.dumps(data, indent=1, default=str))


def _check_folder(spec: RunSpec, run_dir: Path, restart: bool) -> dict[str, Any] | None:
    """The existing manifest if the folder holds this very run, None if it is new.
    A folder of another configuration is refused unless ``restart``."""
    if not (run_dir / "manifest.json").exists():
        return None
    try:
        manifest = results.read_manifest(run_dir)
        stored = results.read_config(run_dir)
    except ResultsError as err:
        if restart:
            return None
        raise ResultsError(f"{err}; pass restart to start this run afresh") from None
    if stored != spec.config:
        if restart:
            return None
        raise ResultsError(
            f"{run_dir}: holds a run of another configuration; pass restart to replace it"
        )
    return manifest


def _load_checkpoint(run_dir: Path, spec: RunSpec, restart: bool) -> dict[str, Any] | None:
    import torch

    path = run_dir / CHECKPOINT
    if not path.exists():
        return None
    try:
        state = torch.load(path, weights_only=True)
        problem = None
        if state.get("config_json") != spec.config.to_json():
            problem = "was written by another configuration"
        elif state.get("code_fingerprint") != results.code_fingerprint():
            problem = (
                f"was written by other code (fingerprint {state.get('code_fingerprint')}, "
                f"this code {results.code_fingerprint()})"
            )
    except Exception as err:  # a torn or foreign file: torch raises many kinds
        problem = f"cannot be read ({type(err).__name__}: {err})"
    if problem is None:
        return state
    if restart:
        path.unlink()
        return None
    raise ResultsError(f"{path} {problem}; pass restart to discard it and start again")


def _save_policy(run_dir: Path, name: str, policy) -> str:
    """Write ``policy``'s state dict to ``policies/<name>.pt``; returns the file name."""
    import io

    import torch

    buffer = io.BytesIO()
    torch.save(policy.state_dict(), buffer)
    write_atomic(run_dir / "policies" / f"{name}.pt", buffer.getvalue())
    return f"{name}.pt"


def _save_snapshot(run_dir: Path, loop, epoch: int) -> None:
    _save_policy(run_dir, f"teacher_epoch{epoch}", loop.teacher.policy)


def _save_final_policies(run_dir: Path, loop) -> list[str]:
    """The trained Teacher's policy and, where there is one, the Student's, kept
    so that a reader can watch them (:mod:`surprise_lib.render`)."""
    saved = [_save_policy(run_dir, "teacher_final", loop.teacher.policy)]
    if loop.student is not None:
        saved.append(_save_policy(run_dir, "student_final", loop.student))
    return saved


def _checkpoint(run_dir: Path, spec: RunSpec, loop) -> None:
    import io

    import torch

    buffer = io.BytesIO()
    state = {
        "config_json": spec.config.to_json(),
        "code_fingerprint": results.code_fingerprint(),
        "loop": loop.state_dict(),
    }
    torch.save(state, buffer)
    write_atomic(run_dir / CHECKPOINT, buffer.getvalue())


def _write_progress(
    run_dir: Path, spec: RunSpec, loop, status: str, started: str, **more: Any
) -> str:
    """history.csv, then the manifest that vouches for it (with ``more`` in it);
    returns the CSV text."""
    text = results.history_csv(loop.history())
    write_atomic(run_dir / "history.csv", text)
    rows = loop.rows
    wall = rows[-1]["wall_time_s"] if rows else 0.0
    steps = rows[-1]["teacher_env_steps"] + rows[-1].get("student_env_steps", 0) if rows else 0
    extra = {
        "epochs_done": len(rows),
        "started": started,
        "wall_time_s": wall,
        "steps_per_second": steps / wall if wall > 0 else None,
        "history_sha256": results.sha256(text),
        **more,
    }
    if status == "done":
        extra["ended"] = results.now()
    _write_json(run_dir / "manifest.json", _manifest(spec, status, **extra))
    return text


def _epoch_bar(spec: RunSpec, done: int, progress: bool):
    from tqdm.auto import tqdm

    c = spec.config
    desc = f"{c.experiment}/{c.method}/{spec.variant}/seed{c.seed}"
    return tqdm(total=c.epochs, initial=done, desc=desc, disable=not progress, leave=False)


def _train(spec: RunSpec, run_dir: Path, options: RunOptions, stop: list[bool]) -> None:
    import torch

    from surprise_lib.teaching import TeachingLoop

    torch.set_num_threads(1)
    cfg = spec.config
    loop = TeachingLoop(cfg)
    state = _load_checkpoint(run_dir, spec, options.restart)
    started = results.now()
    if state is not None:
        loop.load_state_dict(state["loop"])
        previous = results.read_manifest(run_dir) if (run_dir / "manifest.json").exists() else {}
        started = previous.get("started", started)
    else:
        _write_progress(run_dir, spec, loop, "running", started)
    snapshots = set(spec.snapshots)
    last_saved = len(loop.rows)
    bar = _epoch_bar(spec, len(loop.rows), options.progress)
    while len(loop.rows) < cfg.epochs:
        if len(loop.rows) in snapshots:
            _save_snapshot(run_dir, loop, len(loop.rows))
        row = loop.epoch()
        bar.update()
        bar.set_postfix(
            T=f"{row['teacher_return']:.1f}", S=f"{row.get('student_return', float('nan')):.1f}"
        )
        done = len(loop.rows)
        if _driver_gone():
            stop[0] = True
        if stop[0] or done - last_saved >= options.checkpoint_every:
            _checkpoint(run_dir, spec, loop)
            last_saved = done
            if stop[0]:
                break
            _write_progress(run_dir, spec, loop, "running", started)
    if stop[0] and len(loop.rows) < cfg.epochs:
        _write_progress(run_dir, spec, loop, "interrupted", started)
        raise _Stop
    if cfg.epochs in snapshots:
        _save_snapshot(run_dir, loop, cfg.epochs)
    final_policies = _save_final_policies(run_dir, loop)
    bar.close()
    _write_progress(run_dir, spec, loop, "done", started, final_policies=final_policies)
    (run_dir / CHECKPOINT).unlink(missing_ok=True)


def _gathered(run_dir: Path) -> dict[str, bytes]:
    """Every file of a run folder (its checkpoint too, so that an interrupted
    run can resume on another machine), by path relative to the folder."""
    if not run_dir.is_dir():
        return {}
    return {
        p.relative_to(run_dir).as_posix(): p.read_bytes()
        for p in sorted(run_dir.rglob("*"))
        if p.is_file() and not p.name.endswith(".tmp") and p.name != LOCK
    }


def sent_files(
    spec: RunSpec, out: str | os.PathLike, options: RunOptions
) -> dict[str, bytes] | None:
    """What the driver sends along with a task: with ``options.gather``, its
    copy of the run's folder (see :func:`execute`), else nothing."""
    return _gathered(Path(out) / spec.path) if options.gather else None


def execute(
    spec: RunSpec,
    out: str | os.PathLike,
    options: RunOptions | None = None,
    files: dict[str, bytes] | None = None,
) -> Outcome:
    """Run (or skip, or resume) one run into ``out / spec.path``; never raises for a
    failure of the run itself (the outcome and the manifest record it).

    ``files`` is the driver's copy of the run's folder, sent along with
    ``options.gather`` to a machine that does not share the driver's disk: it
    is written first into a folder that holds no run yet, so an interrupted
    run resumes from its checkpoint wherever it lands.
    """
    options = options or RunOptions()
    run_dir = Path(out) / spec.path
    start = time.perf_counter()
    if _SIGNALLED[0] or _driver_gone():
        why = "a stop signal arrived" if _SIGNALLED[0] else "its driver is gone"
        return Outcome(str(spec.path), "interrupted", f"not started: {why}")
    if finished(spec, run_dir):  # nothing to write, so no lock (the folder may be read-only)
        files = _gathered(run_dir) if options.gather else {}
        return Outcome(str(spec.path), "skipped", "already done", 0.0, files)
    try:
        with (
            _IN_RUN if _DRIVER_PID is not None else contextlib.nullcontext(),
            _claim(run_dir) as release,
        ):
            outcome = _execute_claimed(spec, run_dir, options, files, start)
            if outcome.status in ("done", "skipped"):
                release()
    except ResultsError as err:
        return Outcome(str(spec.path), "failed", str(err))
    return outcome


def _execute_claimed(
    spec: RunSpec,
    run_dir: Path,
    options: RunOptions,
    files: dict[str, bytes] | None,
    start: float,
) -> Outcome:
    if files and not (run_dir / "manifest.json").exists():
        for name, data in files.items():
            write_atomic(run_dir / name, data)
    try:
        manifest = _check_folder(spec, run_dir, options.restart)
    except ResultsError as err:
        return Outcome(str(spec.path), "failed", str(err))
    # A finished run of this very configuration is kept, even with ``restart``
    # (which only discards what another configuration or code left behind).
    if manifest is not None and finished(spec, run_dir):
        files = _gathered(run_dir) if options.gather else {}
        return Outcome(str(spec.path), "skipped", "already done", 0.0, files)
    run_dir.mkdir(parents=True, exist_ok=True)
    config_text = spec.config.to_json(indent=1)
    if not (run_dir / "config.json").exists() or options.restart:
        write_atomic(run_dir / "config.json", config_text)
    stop = [False]
    try:
        with _stop_on_signals(stop):
            _train(spec, run_dir, options, stop)
        status, message = "done", ""
    except _Stop:
        why = "its driver is gone" if _driver_gone() else "stopped by a signal"
        status, message = "interrupted", f"{why}; resumes from its checkpoint"
    except Exception:
        status, message = "failed", traceback.format_exc()
        _write_json(
            run_dir / "manifest.json", _manifest(spec, "failed", error=message, started=None)
        )
    files = _gathered(run_dir) if options.gather else {}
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

    Runs this driver's ``out`` already holds finished are skipped without
    being sent out, and a folder of another configuration is refused (unless
    ``options.restart``). With ``options.gather`` (clusters without a shared
    filesystem) each Ray task gets the driver's copy of its folder, so an
    interrupted run resumes from its checkpoint, and sends its files back; the
    driver writes them unless its folder came to hold another configuration
    meanwhile.
    """
    from tqdm.auto import tqdm

    options = options or RunOptions()
    if backend not in ("local", "ray"):
        raise ValueError(f"backend must be 'local' or 'ray', got {backend!r}")
    specs = sorted(_unique(specs), key=lambda s: -estimate_seconds(s.config))
    # The driver's own folder decides first: runs it holds finished are not
    # sent anywhere, and a folder of another configuration is refused here
    # rather than overwritten later by files a task sends back.
    settled = [_settled(spec, Path(out) / spec.path, options.restart) for spec in specs]
    pending = [spec for spec, outcome in zip(specs, settled, strict=True) if outcome is None]
    if not pending:
        outcomes: Iterator[Outcome] = iter(())
    elif backend == "ray":
        outcomes = backends.ray_tasks(pending, out, options, workers, address)
    elif workers is not None and workers > 1:
        outcomes = backends.process_pool(pending, out, options, workers)
    else:
        outcomes = (execute(spec, out, options) for spec in pending)
    by_path = {str(spec.path): spec for spec in pending}
    done: list[Outcome] = []
    with tqdm(total=len(specs), disable=not progress, desc="runs", unit="run") as bar:
        for outcome in itertools.chain((o for o in settled if o is not None), outcomes):
            if outcome.files:
                outcome = _receive(outcome, by_path[outcome.path], Path(out), options)
            done.append(outcome)
            failed = sum(o.status in ("failed", "interrupted") for o in done)
            bar.set_postfix(failed=failed)
            bar.update()
            line = f"{outcome.status:11s} {outcome.path} ({outcome.wall_time_s:.0f} s)"
            if outcome.status == "failed":
                line += "\n" + outcome.message.rstrip()
            if log is not None:
                log(line)
    return done


def finished(spec: RunSpec, run_dir: Path) -> bool:
    """Whether ``run_dir`` holds this very run, finished, with all its snapshots."""
    try:
        manifest = _check_folder(spec, run_dir, restart=False)
    except ResultsError:
        return False
    return (
        manifest is not None
        and manifest["status"] == "done"
        and set(spec.snapshots) <= set(manifest.get("snapshot_epochs", []))
    )


def _settled(spec: RunSpec, run_dir: Path, restart: bool) -> Outcome | None:
    """The outcome of a run the driver need not send out, else None."""
    if finished(spec, run_dir):
        return Outcome(str(spec.path), "skipped", "already done")
    try:
        _check_folder(spec, run_dir, restart)
    except ResultsError as err:
        return Outcome(str(spec.path), "failed", str(err))
    return None


def _receive(outcome: Outcome, spec: RunSpec, out: Path, options: RunOptions) -> Outcome:
    """Write the files a task sent back into the driver's folder, unless that
    folder came to hold another configuration's run meanwhile."""
    run_dir = out / spec.path
    try:
        _check_folder(spec, run_dir, options.restart)
    except ResultsError as err:
        return replace(outcome, status="failed", message=f"files not written: {err}", files={})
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
