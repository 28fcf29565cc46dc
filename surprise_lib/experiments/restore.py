"""Restoring the final policies of a finished run by training it again.

Runs made before the runner kept final policies have no
``policies/teacher_final.pt`` or ``student_final.pt`` to watch
(:mod:`surprise_lib.chapters.render`). :func:`restore_final_policies` is
``surprise-lib rerun --here`` (:mod:`surprise_lib.experiments.rerun`) plus writing the
policies: it trains such a run again with this code from its ``config.json``
(a batched run as a batch of one, as ``rerun`` re-makes it) and writes the
policies only if the new history equals the committed ``history.csv``
(:func:`surprise_lib.experiments.rerun.compare`), so a restored policy is the one the
committed numbers came from; otherwise :class:`HistoryMismatch` says where the
histories part and nothing is written. It trains in this process, whose
agents it keeps, so a run made by other code restores only if this code
re-makes it bit for bit. Runs of the single-run loop that came before the one
engine restore with the last version that has that loop
(:data:`LAST_SINGLE_LOOP`): the error of such a run prints the commands.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import pandas as pd

__all__ = ["LAST_SINGLE_LOOP", "HistoryMismatch", "restore_final_policies"]

#: The last commit whose code trains a run on the single-run loop (``TeachingLoop``),
#: which made the runs whose manifests do not name the engine.
LAST_SINGLE_LOOP = "5f8fed8"


class HistoryMismatch(ValueError):
    """The retrained history differs from the committed one; nothing was written."""


def _retrain(
    config: Any,
    committed: pd.DataFrame,
    *,
    name: str,
    progress: bool,
    stop_at_difference: bool,
) -> tuple[Any, pd.DataFrame]:
    """The retrained loop (a :class:`~surprise_lib.engine.loop.BatchLoop` of one, the
    ballast on as the runner trains) and its history as the CSV holds it; with
    ``stop_at_difference`` training stops after the first epoch whose row
    differs from ``committed``."""
    import torch

    from surprise_lib.engine.loop import COLUMNS, BatchLoop
    from surprise_lib.experiments.rerun import as_csv, compare

    # One thread, as the runner trains: more threads can sum floats in
    # another order and so change the history.
    previous_threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        loop = BatchLoop([config])
        rows = loop.rows[0]
        for epoch in range(len(committed)):
            loop.epoch()
            row = as_csv(pd.DataFrame([rows[-1]]).reindex(columns=COLUMNS))
            if stop_at_difference and not compare(committed.iloc[[epoch]], row).identical:
                break
            if progress:
                print(f"\r{name}: epoch {epoch + 1}/{len(committed)} matches", end="")
    finally:
        torch.set_num_threads(previous_threads)
    return loop, as_csv(pd.DataFrame(rows).reindex(columns=COLUMNS))


def restore_final_policies(
    run_dir: str | Path, *, progress: bool = False, stop_at_difference: bool = True
) -> dict[str, Any]:
    """Train the finished run in ``run_dir`` again from its ``config.json`` and,
    only if every epoch's row equals its committed ``history.csv`` on every
    column but ``wall_time_s`` (as the CSV holds them, NaN equal to NaN;
    :func:`surprise_lib.experiments.rerun.compare`), write ``policies/teacher_final.pt``
    and, for runs with a Student, ``student_final.pt``, and
    ``policies/restored.json`` saying how.

    Float results can differ across CPUs, library versions and code versions;
    then nothing is written and :class:`HistoryMismatch` names the first epoch
    that differs and the largest difference in that row, with its column (with
    ``stop_at_difference=False`` the run goes on and the largest difference
    over the whole history is reported). A folder that is not a finished run
    raises :class:`surprise_lib.experiments.rerun.RerunError` (a ``ValueError``). Returns a
    report: the files written, epochs checked, the retraining's wall time,
    this machine's CPU and the run's recorded one.
    """
    from surprise_lib.experiments import rerun, results
    from surprise_lib.experiments.runfolder import save_final_policies

    run = rerun.read_run_folder(run_dir)
    run_dir, manifest, committed = run.path, run.manifest, run.history
    config = results.read_config(run_dir, manifest)
    start = time.perf_counter()
    # Runs of the one engine (their manifests name it) and batched runs retrain as
    # a batch of one; runs of the older single-run loop need that loop's code.
    if not (run.members or "engine" in manifest):
        raise rerun.RerunError(_single_loop_commands(run_dir))
    loop, remade = _retrain(
        config,
        committed,
        name=run_dir.name,
        progress=progress,
        stop_at_difference=stop_at_difference,
    )
    seconds = time.perf_counter() - start
    comparison = rerun.compare(committed, remade, len(remade))
    if not comparison.identical:
        where = comparison.describe()
        if comparison.first is not None:
            gap, _, column = comparison.largest
            where = (
                f"first at epoch {comparison.first[0]}; largest difference {gap:.3g} in "
                f"column {column!r}{' of that epoch' if stop_at_difference else ''}"
            )
        raise HistoryMismatch(
            f"{run_dir}: the retrained history differs from history.csv ({where}); recorded "
            f"on {manifest.get('cpu')!r}, retrained on {results._cpu()!r}; nothing written"
        )
    policies = loop.member_policies(0)
    written = save_final_policies(run_dir, policies)
    columns = list(comparison.columns)
    return _write_report(run_dir, manifest, written, len(committed), columns, seconds)


def _single_loop_commands(run_dir: Path) -> str:
    """Why a run of the single-run loop cannot be restored here, and how it can."""
    import shlex
    import sys

    from surprise_lib.experiments.rerun import REPO

    tree = f"/tmp/restore-{LAST_SINGLE_LOOP}"
    call = (
        "from surprise_lib.restore import restore_final_policies as r; "  # that commit's path
        f"print(r({str(run_dir.resolve())!r}))"
    )
    steps = [
        f"git -C {REPO} worktree add --detach {tree} {LAST_SINGLE_LOOP}",
        f"cd {tree} && PYTHONPATH={tree} {shlex.quote(sys.executable)} -c {shlex.quote(call)}",
        f"git -C {REPO} worktree remove --force {tree}",
    ]
    return (
        f"{run_dir}: made by the single-run loop, which this code no longer has (the one "
        f"engine trains every run); restore it with the last code that has that loop, "
        f"{LAST_SINGLE_LOOP}:\n" + "\n".join(f"  {s}" for s in steps)
    )


def _write_report(
    run_dir: Path,
    manifest: dict[str, Any],
    written: list[str],
    epochs: int,
    columns: list[str],
    seconds: float,
) -> dict[str, Any]:
    """Write ``policies/restored.json``: how the policies were got back, so a
    reader can tell a restored policy from one the run saved itself."""
    from surprise_lib.experiments import results
    from surprise_lib.experiments.runfolder import write_json

    report = {
        "restored_by": "surprise_lib.experiments.restore.restore_final_policies",
        "files": written,
        "epochs_checked": epochs,
        "columns_checked": columns,
        "history_sha256": manifest.get("history_sha256"),
        "code_fingerprint": results.code_fingerprint(),
        "recorded_cpu": manifest.get("cpu"),
        "cpu": results._cpu(),
        "retrain_seconds": round(seconds, 1),
        "date": results.now(),
    }
    write_json(run_dir / "policies" / "restored.json", report)
    return report
