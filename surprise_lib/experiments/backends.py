r"""Where many runs execute: a local process pool or Ray tasks.

Both are handed the function that executes one run (the runner's
``execute``) and yield its results as runs finish; they know nothing else of
the runner. Every worker gets one torch and one BLAS thread: the thread
variables are set in the environment the workers start with, before they
import numpy or torch, so two runs on two cores do not fight over them.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path

THREAD_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


def _pinned_threads() -> contextlib.AbstractContextManager:
    """One torch and one BLAS thread in every worker: set before they import numpy."""

    @contextlib.contextmanager
    def pinned():
        saved = {k: os.environ.get(k) for k in THREAD_VARIABLES}
        for k in THREAD_VARIABLES:
            os.environ[k] = "1"
        try:
            yield
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v

    return pinned()


def process_pool(execute, pending, out, options, workers) -> Iterator:
    """Run ``execute(spec, out, options, state=state)`` for each ``(spec, state)`` of
    ``pending`` on ``workers`` spawned processes; yields ``(spec, outcome, error)``
    as they finish (``error``: why the worker itself died, else None)."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    from surprise_lib.experiments.lifetime import watch_driver

    with _pinned_threads():
        pool = ProcessPoolExecutor(
            workers,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=watch_driver,  # a worker stops its run when this driver dies
            initargs=(os.getpid(),),
        )
    with pool:
        futures = {
            pool.submit(execute, spec, out, options, state=state): spec for spec, state in pending
        }
        for future in as_completed(futures):
            try:
                yield futures[future], future.result(), None
            except Exception as err:  # the worker process itself died
                yield futures[future], None, f"worker died: {err!r}"


def init_local_ray(num_cpus: int, **kwargs) -> None:
    """Start a throwaway Ray on this machine with ``num_cpus`` CPUs, without its
    dashboard and with its start-up lines quiet (``kwargs`` go to ``ray.init``).

    Ray's token authentication needs a token. When none is set (no
    ``RAY_AUTH_TOKEN``, ``RAY_AUTH_TOKEN_PATH`` or ``~/.ray/auth_token``), Ray
    would write one to ``~/.ray/auth_token`` and announce it with a line naming
    that path; this gives the local cluster a fresh token in the environment
    instead, which its processes inherit and nothing writes to disk.
    """
    import logging

    import ray

    if not (
        os.environ.get("RAY_AUTH_TOKEN")
        or os.environ.get("RAY_AUTH_TOKEN_PATH")
        or (Path.home() / ".ray" / "auth_token").exists()
    ):
        from ray._private.authentication.authentication_token_generator import (
            generate_new_authentication_token,
        )

        os.environ["RAY_AUTH_TOKEN"] = generate_new_authentication_token()
    options = {"log_to_driver": False, "logging_level": logging.WARNING, **kwargs}
    ray.init(num_cpus=num_cpus, include_dashboard=False, **options)


def ray_tasks(execute, pending, out, options, workers, address, sent_files) -> Iterator:
    """Run ``execute`` as Ray tasks of one CPU each, on the cluster at ``address``
    (at most ``workers`` at a time; None: as many as it has CPUs) or on a
    local Ray with ``workers`` CPUs (None: this machine's cores); yields
    ``(spec, outcome, error)``. Each task gets ``sent_files(spec, out, options)``,
    the driver's copy of its run folder when ``options.gather`` asks for it."""
    import logging

    import ray

    env = {k: "1" for k in THREAD_VARIABLES}
    # The workers' output stays on the workers; Ray's own INFO lines stay quiet.
    quiet = {"log_to_driver": False, "logging_level": logging.WARNING}
    if address:
        ray.init(address=address, runtime_env={"env_vars": env}, **quiet)
    else:
        init_local_ray(workers or os.cpu_count() or 1, runtime_env={"env_vars": env})
    try:
        task = ray.remote(num_cpus=1)(execute)
        queue = list(pending)
        running: dict = {}
        limit = workers if address and workers else len(queue)
        while queue or running:
            while queue and len(running) < limit:
                spec, state = queue.pop(0)
                files = sent_files(spec, out, options)
                # A node that gets the driver's files decides for itself.
                shown = None if files else state
                running[task.remote(spec, str(out), options, files, shown)] = spec
            ready, _ = ray.wait(list(running), num_returns=1)
            spec = running.pop(ready[0])
            try:
                yield spec, ray.get(ready[0]), None
            except Exception as err:
                yield spec, None, f"Ray task failed: {err!r}"
    finally:
        ray.shutdown()
