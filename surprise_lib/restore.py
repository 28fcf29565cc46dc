"""Restoring the final policies of a finished run by training it again.

Runs made before the runner kept final policies have no
``policies/teacher_final.pt`` or ``student_final.pt`` to watch
(:mod:`surprise_lib.render`). :func:`restore_final_policies` trains such a
run again from its ``config.json`` and writes the policies only if the new
history equals the committed ``history.csv``, so a restored policy is the one
the committed numbers came from; otherwise :class:`HistoryMismatch` says where
the histories part and nothing is written.
"""

from __future__ import annotations

import io
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["HistoryMismatch", "restore_final_policies"]


class HistoryMismatch(ValueError):
    """The retrained history differs from the committed one; nothing was written."""


def _csv_value(value: Any) -> float:
    """A number as ``history.csv`` holds it (10 significant digits)."""
    value = float(value)
    return value if np.isnan(value) else float(f"{value:.10g}")


def _worst_gap(
    row: dict[str, Any],
    want: Any,
    columns: list[str],
    epoch: int,
    worst: tuple[float, int, str] | None,
) -> tuple[float, int, str] | None:
    """``worst`` (gap, epoch, column) updated with the differences between a
    retrained ``row`` and the committed row ``want``, compared as the CSV
    holds them (NaN equals NaN; NaN against a number is an infinite gap)."""
    for column in columns:
        a, b = _csv_value(row.get(column, float("nan"))), _csv_value(want[column])
        if a == b or (np.isnan(a) and np.isnan(b)):
            continue
        gap = float("inf") if np.isnan(a) != np.isnan(b) else abs(a - b)
        if worst is None or gap > worst[0]:
            worst = (gap, epoch, column)
    return worst


def _retrain(
    config: Any,
    committed: Any,
    columns: list[str],
    *,
    name: str,
    progress: bool,
    stop_at_difference: bool,
) -> tuple[Any, tuple[float, int, str] | None]:
    """The retrained :class:`~surprise_lib.teaching.TeachingLoop` and the
    largest difference from ``committed`` (None if every epoch matches)."""
    import torch

    from surprise_lib.teaching import TeachingLoop

    # One thread, as the runner trains: more threads can sum floats in
    # another order and so change the history.
    previous_threads = torch.get_num_threads()
    torch.set_num_threads(1)
    worst: tuple[float, int, str] | None = None
    try:
        loop = TeachingLoop(config)
        for epoch in range(len(committed)):
            worst = _worst_gap(loop.epoch(), committed.iloc[epoch], columns, epoch, worst)
            if worst is not None and stop_at_difference:
                break
            if progress:
                print(f"\r{name}: epoch {epoch + 1}/{len(committed)} matches", end="")
    finally:
        torch.set_num_threads(previous_threads)
    return loop, worst


def restore_final_policies(
    run_dir: str | Path, *, progress: bool = False, stop_at_difference: bool = True
) -> dict[str, Any]:
    """Train the finished run in ``run_dir`` again from its ``config.json`` and,
    only if every epoch's row equals its committed ``history.csv`` on every
    column but ``wall_time_s`` (as the CSV holds them, 10 significant digits,
    NaN equal to NaN), write ``policies/teacher_final.pt`` and, for runs with a
    Student, ``student_final.pt``, and ``policies/restored.json`` saying how.

    Float results can differ across CPUs and library versions; then nothing is
    written and :class:`HistoryMismatch` names the first epoch that differs,
    its column and the largest difference in that row (with
    ``stop_at_difference=False`` the run goes on and the largest difference
    over the whole history is reported). Returns a report: the files written,
    epochs checked, the retraining's wall time, this machine's CPU and the
    run's recorded one.
    """
    from surprise_lib import results

    run_dir = Path(run_dir)
    manifest = results.read_manifest(run_dir)
    if manifest["status"] != "done":
        raise ValueError(
            f"{run_dir}: status {manifest['status']!r}; only a finished run "
            "(status 'done') can be restored"
        )
    config = results.read_config(run_dir, manifest)
    committed = results.read_history(run_dir, manifest)
    # Wall time is the one column a faithful retraining cannot reproduce.
    columns = [c for c in committed.columns if c != "wall_time_s"]
    start = time.perf_counter()
    loop, worst = _retrain(
        config,
        committed,
        columns,
        name=run_dir.name,
        progress=progress,
        stop_at_difference=stop_at_difference,
    )
    seconds = time.perf_counter() - start
    if worst is not None:
        gap, epoch, column = worst
        raise HistoryMismatch(
            f"{run_dir}: the retrained history differs from history.csv (first at epoch "
            f"{epoch}; largest difference {gap:.3g} in column {column!r}"
            f"{' of that epoch' if stop_at_difference else ''}); recorded on "
            f"{manifest.get('cpu')!r}, retrained on {results._cpu()!r}; nothing written"
        )
    written = [_write_policy(run_dir, "teacher_final", loop.teacher.policy)]
    if loop.student is not None:
        written.append(_write_policy(run_dir, "student_final", loop.student))
    return _write_report(run_dir, manifest, written, len(committed), columns, seconds)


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
    from surprise_lib import results

    report = {
        "restored_by": "surprise_lib.restore.restore_final_policies",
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
    (run_dir / "policies" / "restored.json").write_text(
        json.dumps(report, indent=1) + "\n", encoding="utf8"
    )
    return report


def _write_policy(run_dir: Path, name: str, policy: Any) -> str:
    import torch

    folder = run_dir / "policies"
    folder.mkdir(exist_ok=True)
    buffer = io.BytesIO()
    torch.save(policy.state_dict(), buffer)
    (folder / f"{name}.pt").write_bytes(buffer.getvalue())
    return f"{name}.pt"
