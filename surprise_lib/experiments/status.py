"""What a results folder holds: one line per run (``surprise-lib status``)."""

from __future__ import annotations

import os
import platform
from pathlib import Path

import pandas as pd

from surprise_lib.experiments import results
from surprise_lib.experiments.results import ResultsError

__all__ = ["SHOWN_STATUSES", "status_table"]


def _alive(pid: int | None) -> bool:
    if not pid:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _last(history: pd.DataFrame, column: str) -> float:
    values = history[column].dropna() if column in history else pd.Series(dtype=float)
    return float(values.iloc[-1]) if len(values) else float("nan")


SHOWN_STATUSES = (*results.STATUSES, "stopped", "unreadable")


def _left_min(manifest: dict, status: str) -> float:
    """Minutes still to run at the run's own pace so far (NaN when done or not begun)."""
    done, wall = manifest.get("epochs_done") or 0, manifest.get("wall_time_s") or 0.0
    if status == "done" or done <= 0 or wall <= 0:
        return float("nan")
    return round(wall / done * (manifest["epochs"] - done) / 60, 1)


def status_table(root: str | os.PathLike) -> pd.DataFrame:
    """One row per run folder under ``root``: run, status, epochs done of all,
    wall time, minutes left at the run's pace so far, last Teacher and Student
    returns. A run whose manifest says running but whose process on this host
    is gone shows as "stopped"; a folder that cannot be read shows as
    "unreadable" with the reason."""
    rows = []
    root = Path(root)
    for run_dir in results.run_dirs(root) if root.is_dir() else []:
        name = run_dir.relative_to(root).as_posix()
        try:
            manifest = results.read_manifest(run_dir)
            status = manifest["status"]
            history = (
                results.read_history(run_dir, manifest)
                if results.has_history(run_dir)
                else pd.DataFrame()
            )
        except ResultsError as err:
            rows.append({"run": name, "status": "unreadable", "note": str(err)})
            continue
        here = manifest.get("host") == platform.node()
        if status == "running" and here and not _alive(manifest.get("pid")):
            status = "stopped"
        rows.append(
            {
                "run": name,
                "status": status,
                "epochs": f"{manifest.get('epochs_done') or 0}/{manifest['epochs']}",
                "wall_time_min": round((manifest.get("wall_time_s") or 0.0) / 60, 1),
                "left_min": _left_min(manifest, status),
                "teacher_return": _last(history, "teacher_return"),
                "student_return": _last(history, "student_return"),
                "note": (manifest.get("error") or "").strip().splitlines()[-1:][0:1],
            }
        )
    for run_dir, files in results.orphan_dirs(root).items() if root.is_dir() else ():
        note = f"no manifest.json (holds {', '.join(files)}): killed before its first one?"
        rows.append({"run": run_dir.relative_to(root).as_posix(), "status": "unreadable",
                     "note": note})  # fmt: skip
    table = pd.DataFrame(rows)
    if not table.empty:
        table = table.sort_values("run", kind="stable", ignore_index=True)
    if "note" in table:
        table["note"] = table["note"].map(
            lambda n: n[0] if isinstance(n, list) and n else (n or "")
        )
    return table
