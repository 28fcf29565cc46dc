"""A process's lifetime around its runs: stop signals, the driver watcher, the claim lock.

:mod:`surprise_lib.experiments.runner` keeps a run's bookkeeping (folders, manifests,
checkpoints); this module keeps what concerns the process that trains it:

- one :class:`threading.Event`, set once SIGTERM or SIGINT arrived
  (:func:`catch_signals`) or the driver that started this pool worker died
  (:func:`watch_driver`); a run checks :func:`stop_reason` between epochs and
  stops with a checkpoint, and no further run starts in this process;
- :func:`claim`, an exclusive ``flock`` on a run folder's ``run.lock``, so two
  processes never write one run;
- :func:`in_run`, held by a pool worker while it trains, so that the watcher
  lets the run checkpoint before the process exits.
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

__all__ = ["LOCK", "catch_signals", "claim", "in_run", "stop_reason", "watch_driver"]

LOCK = "run.lock"


class LockedError(RuntimeError):
    """Another process holds the run folder."""


class _Process:
    """What this process knows about its own lifetime (one instance, below)."""

    def __init__(self) -> None:
        self.stop = threading.Event()  # set: no run starts, the current one checkpoints
        self.signalled = False
        self.driver_pid: int | None = None  # a pool worker's driver; None elsewhere
        self.training = threading.Lock()

    def driver_gone(self) -> bool:
        return self.driver_pid is not None and os.getppid() != self.driver_pid


_PROCESS = _Process()


def stop_reason() -> str | None:
    """Why this process must stop training (None: it need not)."""
    if _PROCESS.driver_gone():
        _PROCESS.stop.set()
        return "its driver is gone"
    if _PROCESS.stop.is_set():
        return "stopped by a signal" if _PROCESS.signalled else "asked to stop"
    return None


@contextlib.contextmanager
def catch_signals() -> Iterator[None]:
    """Turn SIGTERM and SIGINT into the stop event inside the block (in the main
    thread; elsewhere signals cannot be caught and the block runs as it is)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame) -> None:
        _PROCESS.signalled = True
        _PROCESS.stop.set()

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
    _PROCESS.driver_pid = pid
    threading.Thread(target=_exit_when_driver_gone, name="watch-driver", daemon=True).start()


def _exit_when_driver_gone() -> None:
    while not _PROCESS.driver_gone():
        time.sleep(1.0)
    _PROCESS.stop.set()
    with _PROCESS.training:  # wait for the run in progress to checkpoint and return
        os._exit(0)


def in_run() -> contextlib.AbstractContextManager:
    """Held while a pool worker trains (a no-op outside pool workers)."""
    return _PROCESS.training if _PROCESS.driver_pid is not None else contextlib.nullcontext()


@contextlib.contextmanager
def claim(run_dir: Path) -> Iterator[Callable[[], None]]:
    """Hold ``run_dir`` for this process: an exclusive lock on its ``run.lock``.

    Raises :class:`LockedError` naming the holder's pid when another process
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
            raise LockedError(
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
