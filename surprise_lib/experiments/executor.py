"""The one way runs are trained into their folders: a job of K members.

A lone run is a job of one member; a batched sweep (``--members K``) forms
jobs of up to K. Either way :func:`train_job` trains the members as one
:class:`~surprise_lib.engine.loop.BatchLoop`, always with its ballast, so that a
member's history depends only on its configuration and the code version
(any committed run can be re-made alone, ``surprise-lib rerun``). It writes
each member's folder (history, manifest, snapshots, final policies) through
:mod:`surprise_lib.experiments.runfolder`'s atomic writers, and one checkpoint for the
job, ``checkpoint.pt`` in its first member's folder, every
``checkpoint_every`` epochs and on SIGTERM or SIGINT.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

from surprise_lib.engine.training import train
from surprise_lib.experiments import lifetime, results, runfolder
from surprise_lib.experiments.sweeps import RunSpec

CHECKPOINT = "checkpoint.pt"


class Stopped(Exception):
    """Raised between epochs once the process must stop (its checkpoint is written)."""


def load_checkpoint(path: Path, specs: list[RunSpec], restart: bool) -> dict[str, Any] | None:
    """The saved loop state at ``path`` if it was written for exactly these
    members by this code; None if there is none. A checkpoint of other
    members or code (the single-run loop of older code versions included) or
    a torn file raise :class:`~surprise_lib.experiments.results.ResultsError`, or are
    deleted with ``restart``."""
    import torch

    if not path.exists():
        return None
    try:
        saved = torch.load(path, weights_only=True)
        problem = None
        if "config_json" in saved:
            problem = (
                "was written by the single-run loop of an older code version, which this "
                "engine cannot resume (finish the run at the commit its manifest names)"
            )
        elif saved.get("configs") != [s.config.to_json() for s in specs]:
            problem = "was written by another configuration (or for other batch members)"
        elif saved.get("code_fingerprint") != results.code_fingerprint():
            problem = (
                f"was written by other code (fingerprint {saved.get('code_fingerprint')}, "
                f"this code {results.code_fingerprint()})"
            )
    except Exception as err:  # a torn or foreign file: torch raises many kinds
        problem = f"cannot be read ({type(err).__name__}: {err})"
    if problem is None:
        return saved["loop"]
    if restart:
        path.unlink()
        return None
    raise results.ResultsError(f"{path} {problem}; pass restart to discard it and start again")


def save_checkpoint(path: Path, specs: list[RunSpec], loop) -> None:
    import torch

    buffer = io.BytesIO()
    state = {
        "configs": [s.config.to_json() for s in specs],
        "code_fingerprint": results.code_fingerprint(),
        "loop": loop.state_dict(),
    }
    torch.save(state, buffer)
    results.write_atomic(path, buffer.getvalue())


def _started(run_dir: Path, fallback: str) -> str:
    try:
        return results.read_manifest(run_dir).get("started") or fallback
    except results.ResultsError:
        return fallback


def train_job(
    specs: list[RunSpec], dirs: list[Path], checkpoint_every: int, restart: bool, progress: bool
) -> str:
    """Train the members ``specs`` into ``dirs`` to their last epoch; returns how
    the job began ("" or "resumed ..."). Raises :class:`Stopped` when the
    process is told to stop (after writing a checkpoint)."""
    import torch

    from surprise_lib.engine.loop import BatchLoop

    torch.set_num_threads(1)
    loop = BatchLoop([s.config for s in specs], ballast=True)
    checkpoint = dirs[0] / CHECKPOINT
    saved = load_checkpoint(checkpoint, specs, restart)
    now = results.now()
    began, started = "", [now] * len(specs)
    if saved is not None:
        loop.load_state_dict(saved)
        began = f"resumed from its epoch-{loop.epochs_done} checkpoint"
        started = [_started(d, now) for d in dirs]
    batch = {"name": job_name(specs), "members": [str(s.path) for s in specs]}
    more = {"engine": {"ballast": True, "members": len(specs)}}
    if len(specs) > 1:
        more["batch"] = batch
    epochs = specs[0].config.epochs

    def write(status: str, **extra) -> None:
        for m, (spec, run_dir) in enumerate(zip(specs, dirs, strict=True)):
            if status == "done":
                policies = loop.member_policies(m)
                extra["final_policies"] = runfolder.save_final_policies(run_dir, policies)
            rows = loop.rows[m]
            runfolder.write_progress(run_dir, spec, rows, status, started[m], **more, **extra)

    def snapshots() -> None:
        for m, (spec, run_dir) in enumerate(zip(specs, dirs, strict=True)):
            if loop.epochs_done in spec.snapshots:
                runfolder.save_snapshot(run_dir, loop.member_policies(m), loop.epochs_done)

    write("running")
    last_saved = loop.epochs_done
    snapshots()

    def after_epoch(loop) -> None:
        nonlocal last_saved
        stopping = lifetime.stop_reason() is not None
        snapshots()
        if stopping or loop.epochs_done - last_saved >= checkpoint_every:
            save_checkpoint(checkpoint, specs, loop)
            last_saved = loop.epochs_done
            if stopping and loop.epochs_done < epochs:
                write("interrupted")
                raise Stopped
            write("running")

    train(loop, epochs, on_epoch=after_epoch, progress=progress, desc=_describe(specs))
    write("done")
    checkpoint.unlink(missing_ok=True)
    return began


def _describe(specs: list[RunSpec]) -> str:
    cfg = specs[0].config
    if len(specs) == 1:
        return f"{cfg.experiment}/{cfg.method}/{specs[0].variant}/seed{cfg.seed}"
    return f"{cfg.experiment}: batch of {len(specs)}"


def job_name(specs: list[RunSpec]) -> str:
    """A name that depends only on the member folders (so a rerun finds its checkpoint)."""
    import hashlib

    digest = hashlib.sha256("\n".join(str(s.path) for s in specs).encode()).hexdigest()
    return f"batch-{digest[:12]}"
