r"""Where many runs execute: a local process pool or Ray tasks.

Both yield :class:`~surprise_lib.runner.Outcome`\ s as runs finish. Every
worker gets one torch and one BLAS thread: the thread variables are set in
the environment the workers start with, before they import numpy or torch,
so two runs on two cores do not fight over them.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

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


def process_pool(specs, out, options, workers) -> Iterator:
    """Run ``specs`` on ``workers`` spawned processes."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    from surprise_lib.runner import Outcome, execute, watch_driver

    with _pinned_threads():
        pool = ProcessPoolExecutor(
            workers,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=watch_driver,  # a worker stops its run when this driver dies
            initargs=(os.getpid(),),
        )
    with pool:
        futures = {pool.submit(execute, spec, out, options): spec for spec in specs}
        for future in as_completed(futures):
            try:
                yield future.result()
            except Exception as err:  # the worker process itself died
                yield Outcome(str(futures[future].path), "failed", f"worker died: {err!r}")


def ray_tasks(specs, out, options, workers, address) -> Iterator:
    """Run ``specs`` as Ray tasks of one CPU each, on the cluster at ``address``
    (at most ``workers`` at a time; None: as many as it has CPUs) or on a
    local Ray with ``workers`` CPUs (None: this machine's cores). With
    ``options.gather`` each task gets the driver's copy of its run folder."""
    import ray

    from surprise_lib.runner import Outcome, execute, sent_files

    env = {k: "1" for k in THREAD_VARIABLES}
    if address:
        ray.init(address=address, runtime_env={"env_vars": env}, log_to_driver=False)
    else:
        ray.init(
            num_cpus=workers or os.cpu_count() or 1,
            runtime_env={"env_vars": env},
            log_to_driver=False,
            include_dashboard=False,
        )
    try:
        task = ray.remote(num_cpus=1)(execute)
        queue = list(specs)
        pending: dict = {}
        limit = workers if address and workers else len(queue)
        while queue or pending:
            while queue and len(pending) < limit:
                spec = queue.pop(0)
                files = sent_files(spec, out, options)
                pending[task.remote(spec, str(out), options, files)] = spec
            ready, _ = ray.wait(list(pending), num_returns=1)
            spec = pending.pop(ready[0])
            try:
                outcome = ray.get(ready[0])
            except Exception as err:
                outcome = Outcome(str(spec.path), "failed", f"Ray task failed: {err!r}")
            yield outcome
    finally:
        ray.shutdown()
