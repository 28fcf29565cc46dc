"""The files of one run folder: manifest, history and saved policies.

Layout and formats are those of :mod:`surprise_lib.experiments.results`; every file is
written atomically. :mod:`surprise_lib.experiments.executor` decides when to write what,
and writes the checkpoint.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import pandas as pd

from surprise_lib.experiments import lifetime, results
from surprise_lib.experiments.results import write_atomic
from surprise_lib.experiments.sweeps import RunSpec


def manifest(spec: RunSpec, status: str, **extra: Any) -> dict[str, Any]:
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


def write_json(path: Path, data: dict[str, Any]) -> None:
    import json

    write_atomic(path, json.dumps(data, indent=1, default=str))


def save_policy(run_dir: Path, name: str, policy) -> str:
    """Write ``policy``'s state dict to ``policies/<name>.pt``; returns the file name."""
    import io

    import torch

    buffer = io.BytesIO()
    torch.save(policy.state_dict(), buffer)
    write_atomic(run_dir / "policies" / f"{name}.pt", buffer.getvalue())
    return f"{name}.pt"


def save_snapshot(run_dir: Path, policies: dict[str, Any], epoch: int) -> None:
    """The Teacher's policy of ``policies`` (:meth:`BatchLoop.member_policies
    <surprise_lib.engine.loop.BatchLoop.member_policies>`) as it is after ``epoch``."""
    save_policy(run_dir, f"teacher_epoch{epoch}", policies["teacher"])


def save_final_policies(run_dir: Path, policies: dict[str, Any]) -> list[str]:
    """The trained Teacher's policy and, where there is one, the Student's, kept
    so that a reader can watch them (:mod:`surprise_lib.chapters.render`)."""
    return [save_policy(run_dir, f"{agent}_final", policies[agent]) for agent in policies]


def write_progress(
    run_dir: Path,
    spec: RunSpec,
    rows: list[dict[str, float]],
    status: str,
    started: str,
    **more: Any,
) -> str:
    """history.csv of a member's ``rows``, then the manifest that vouches for it
    (with ``more`` in it); returns the CSV text."""
    from surprise_lib.engine.members import COLUMNS

    text = results.history_csv(pd.DataFrame(rows).reindex(columns=COLUMNS))
    write_atomic(run_dir / "history.csv", text)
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
    write_json(run_dir / "manifest.json", manifest(spec, status, **extra))
    return text


def gathered(run_dir: Path) -> dict[str, bytes]:
    """Every file of a run folder (its checkpoint too, so that an interrupted
    run can resume on another machine), by path relative to the folder."""
    if not run_dir.is_dir():
        return {}
    return {
        p.relative_to(run_dir).as_posix(): p.read_bytes()
        for p in sorted(run_dir.rglob("*"))
        if p.is_file() and not p.name.endswith(".tmp") and p.name != lifetime.LOCK
    }
