"""What runs cost: Teacher environment steps per second, and a run's wall time.

``surprise-lib sweep --dry-run`` lists each run's estimated minutes, and the
runner starts the longest runs first; both read :func:`estimate_seconds`,
which prefers the speeds of finished runs on the machine at hand
(:func:`measured_speeds`) to the library's table.
"""

from __future__ import annotations

import statistics
from collections.abc import Iterator
from pathlib import Path

from surprise_lib.engine.config import TeachingConfig
from surprise_lib.envs import CARTPOLE, HALFCHEETAH, MOUNTAINCAR

__all__ = [
    "BATCH_SHARE",
    "MEASURED_STEPS_PER_SECOND",
    "measured_batch_shares",
    "REFERENCE_CPU",
    "estimate_seconds",
    "measured_speeds",
    "speed_key",
]

# Teacher env steps per second of one run, measured with this library's runner
# on a 2-core Intel Xeon running two runs at once: the median over the
# committed results' runs on that machine (``measured_speeds(results_folder,
# cpu=REFERENCE_CPU)``, rounded to 50). Keyed by (environment, method).
# HalfCheetah's TRPO and PPO never ran on that machine; they get the speed of
# ours, which overstates their cost (on a slower machine, two runs each, they
# ran at 1.6 and 1.2 times it).
# Only used to estimate a sweep's cost before it runs; ``--dry-run`` prefers the
# speeds of finished runs on the machine it runs on (:func:`measured_speeds`).
REFERENCE_CPU = "Intel(R) Xeon(R) Processor"
MEASURED_STEPS_PER_SECOND = {
    (MOUNTAINCAR, "ours"): 1900.0,
    (MOUNTAINCAR, "surprise"): 2050.0,
    (MOUNTAINCAR, "trpo"): 2650.0,
    (MOUNTAINCAR, "ppo"): 1650.0,
    (CARTPOLE, "ours"): 2350.0,
    (CARTPOLE, "surprise"): 2700.0,
    (CARTPOLE, "trpo"): 5250.0,
    (CARTPOLE, "ppo"): 3900.0,
    (HALFCHEETAH, "ours"): 3550.0,
    (HALFCHEETAH, "surprise"): 3550.0,
    (HALFCHEETAH, "trpo"): 3550.0,
    (HALFCHEETAH, "ppo"): 3550.0,
}

SpeedKey = tuple[str, str]


def speed_key(config: TeachingConfig) -> SpeedKey:
    """The (environment, method) a run's speed is looked up by."""
    return config.env_id, config.method


def _finished_rates(root: str | Path, cpu: str | None) -> Iterator[tuple[SpeedKey, float, int]]:
    """(kind, Teacher env steps per wall-clock second, members) of each
    finished run under ``root`` (on ``cpu`` only, when given). A batched run's
    manifest holds the whole batch's wall time, so its rate is one member's
    steps over it, and ``members`` is the batch's size; a run alone has 0.
    Folders that cannot be read as a finished run are skipped, and so are runs
    of a retired code path (:data:`surprise_lib.experiments.results.RETIRED`)."""
    from surprise_lib.experiments import results

    root = Path(root)
    for run_dir in results.run_dirs(root) if root.is_dir() else []:
        try:
            manifest = results.read_manifest(run_dir)
            if manifest["status"] != "done" or (cpu is not None and manifest.get("cpu") != cpu):
                continue
            config = results.read_config(run_dir, manifest)
        except results.ResultsError:
            continue
        if results.retired_settings(run_dir):
            continue
        wall = manifest.get("wall_time_s")
        if isinstance(wall, int | float) and wall > 0:
            steps = (manifest.get("epochs_done") or config.epochs) * config.batch_size
            batch = manifest.get("batch")
            size = len(batch.get("members", ())) if isinstance(batch, dict) else 0
            yield speed_key(config), steps / wall, size


def measured_speeds(
    root: str | Path, *, cpu: str | None = None
) -> dict[SpeedKey, tuple[float, int]]:
    """Median Teacher env steps per second of the finished runs under ``root``.

    Keyed like :data:`MEASURED_STEPS_PER_SECOND`; each value is (median speed,
    number of runs). With ``cpu``, only runs whose manifest names that CPU
    model count (a speed measured on another machine says little about this
    one). Runs trained in a batch are left out: their wall time is the whole
    batch's, not a run alone's. So are folders that cannot be read as a
    finished run.
    """
    speeds: dict[SpeedKey, list[float]] = {}
    for key, rate, size in _finished_rates(root, cpu):
        if size == 0:
            speeds.setdefault(key, []).append(rate)
    return {k: (statistics.median(v), len(v)) for k, v in sorted(speeds.items())}


def estimate_seconds(
    config: TeachingConfig, speeds: dict[SpeedKey, tuple[float, int]] | None = None
) -> float:
    """Estimated single-core wall time of a run: its Teacher steps over a speed.

    The speed is ``speeds[key]`` when given and present (see
    :func:`measured_speeds`), else :data:`MEASURED_STEPS_PER_SECOND`'s.
    """
    key = speed_key(config)
    rate = speeds[key][0] if speeds and key in speeds else MEASURED_STEPS_PER_SECOND[key]
    return config.epochs * config.batch_size / rate


#: Seconds per epoch of one member of a batch of k runs, as a share of a run
#: alone's, on MountainCar: measured with ``benchmarks/batch.py`` on a 2-core AMD
#: EPYC busy with other runs (the cart-pole shares are close; the ratios vary
#: with the machine's load by about a third). Larger batches take the share of
#: the largest size measured below them.
BATCH_SHARE = {1: 2.0, 4: 0.8, 16: 0.6, 32: 0.5}


def measured_batch_shares(
    root: str | Path, *, cpu: str | None = None
) -> dict[SpeedKey, tuple[float, int]]:
    """Per kind of run: a batched member's seconds per step as a share of a run
    alone's, both medians over the finished runs under ``root`` (on ``cpu``
    only, when given), and the number of batched runs behind it.

    A batched run's manifest holds the whole batch's wall time; each member's
    share of it is that over the batch's size. Kinds without finished runs of
    both sorts are left out.
    """
    alone = measured_speeds(root, cpu=cpu)
    batched: dict[SpeedKey, list[float]] = {}
    for key, rate, size in _finished_rates(root, cpu):
        if size >= 2:
            batched.setdefault(key, []).append(rate * size)
    return {
        key: (alone[key][0] / statistics.median(rates), len(rates))
        for key, rates in sorted(batched.items())
        if key in alone
    }
