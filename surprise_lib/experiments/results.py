"""Results that describe themselves: one folder per run, written atomically.

A run's folder (``<out>/<experiment>/<method>/<variant>/seed<k>/``) holds

- ``config.json``: the full :class:`~surprise_lib.engine.teaching.TeachingConfig`,
  enough to rerun it exactly;
- ``history.csv``: the per-epoch table of :func:`surprise_lib.engine.teaching.run`
  (``history.csv.gz`` once :func:`compact` has packed a finished run: the
  same bytes, gzip-compressed, read back transparently);
- ``manifest.json``: status, what made the run (code fingerprint, git commit,
  dirty tree or not, package versions, platform, CPU, the batch it trained
  in), when, how far, and the SHA-256 of ``config.json`` and ``history.csv``,
  so a truncated or foreign file is caught on reading;
- ``policies/teacher_epoch<k>.pt``: Teacher-policy snapshots, if asked for;
- ``checkpoint.pt``: the state to resume from (git-ignored, not a result;
  :mod:`surprise_lib.experiments.executor`).

Every file is written through :func:`write_atomic` (temporary file, flush,
fsync, ``os.replace``): a crash at any instant leaves the old file or the
new one, never half of one. :func:`load` reads a whole tree back as one long
table and refuses anything it cannot vouch for.
"""

from __future__ import annotations

import datetime
import functools
import gzip
import hashlib
import io
import json
import os
import platform
import subprocess
import tempfile
import warnings
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import pandas as pd

import surprise_lib
from surprise_lib.core.settings import flatten, nest
from surprise_lib.engine.config import TeachingConfig

__all__ = ["MANIFEST_FORMAT", "ResultsError", "code_fingerprint", "environment_info", "load"]
__all__ += ["read_manifest", "read_run", "write_atomic"]

MANIFEST_FORMAT = "surprise_lib.run/2"
#: Formats this version reads; a run of format 1 names its settings as below.
READABLE_FORMATS = ("surprise_lib.run/1", MANIFEST_FORMAT)
#: Settings renamed since format 1 (old dotted name -> new): results written
#: before a rename load under the new names.
RENAMED = {
    "dynamics.batch_size": "dynamics.minibatch_size",
    "teacher.value.epochs": "teacher.value.passes",
    "teacher.ppo.epochs": "teacher.ppo.passes",
    "student.epochs": "student.passes",
}
#: Settings of retired code paths (``fast`` loops), dropped when old configs load.
RETIRED = ("fast",)
STATUSES = ("pending", "running", "done", "failed", "interrupted")
_REQUIRED = ("format", "status", "experiment", "method", "seed", "variant", "epochs")


class ResultsError(ValueError):
    """A result file is missing, corrupt, partial or not one of ours."""


def write_atomic(path: Path, data: str | bytes) -> None:
    """Replace ``path`` by ``data`` in one step: the old file or the new one, never half."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = data.encode("utf8") if isinstance(data, str) else data
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(payload)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def sha256(data: str | bytes) -> str:
    return hashlib.sha256(data.encode("utf8") if isinstance(data, str) else data).hexdigest()


def history_csv(history: pd.DataFrame) -> str:
    """The exact text written to ``history.csv``: floats to 10 significant
    digits, which holds every float32 quantity of the table exactly."""
    return history.to_csv(index=False, float_format="%.10g")


@functools.cache
def code_fingerprint() -> str:
    """SHA-256 (first 16 hex digits) of the library's source files: a checkpoint
    or result made by other code has another fingerprint."""
    root = Path(surprise_lib.__file__).parent
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        digest.update(path.relative_to(root).as_posix().encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def _git(*args: str) -> str | None:
    root = Path(surprise_lib.__file__).resolve().parents[1]
    try:
        out = subprocess.run(
            ["git", *args], cwd=root, capture_output=True, text=True, timeout=10, check=True
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip()


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


@functools.cache
def environment_info() -> dict[str, Any]:
    """What made a run: code, packages, machine (recorded in every manifest)."""
    import gymnasium
    import mujoco
    import numpy
    import torch

    commit = _git("rev-parse", "HEAD")
    status = _git("status", "--porcelain", "--untracked-files=no")
    return {
        "library_version": surprise_lib.__version__,
        "code_fingerprint": code_fingerprint(),
        "git_commit": commit,
        "git_dirty": None if status is None else bool(status),
        "versions": {
            "python": platform.python_version(),
            "torch": torch.__version__,
            "numpy": numpy.__version__,
            "gymnasium": gymnasium.__version__,
            "mujoco": mujoco.__version__,
        },
        "platform": platform.platform(),
        "cpu": _cpu(),
        "host": platform.node(),
    }


def now() -> str:
    return datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")


# ---------------------------------------------------------------------- reading
def read_manifest(run_dir: Path) -> dict[str, Any]:
    """The manifest of a run folder, checked for format and required fields."""
    path = Path(run_dir) / "manifest.json"
    try:
        manifest = json.loads(path.read_text(encoding="utf8"))
    except FileNotFoundError:
        raise ResultsError(f"{path}: missing") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ResultsError(f"{path}: not valid JSON ({err})") from None
    if not isinstance(manifest, dict) or manifest.get("format") not in READABLE_FORMATS:
        found = manifest.get("format") if isinstance(manifest, dict) else type(manifest).__name__
        raise ResultsError(
            f"{path}: not a surprise_lib run manifest (format {found!r}, "
            f"expected one of {', '.join(map(repr, READABLE_FORMATS))})"
        )
    manifest["changes"] = upgrade_changes(manifest.get("changes") or {})
    missing = [k for k in _REQUIRED if k not in manifest]
    if missing:
        raise ResultsError(f"{path}: missing field(s) {', '.join(missing)}")
    if manifest["status"] not in STATUSES:
        raise ResultsError(
            f"{path}: status {manifest['status']!r} is not one of {', '.join(STATUSES)}"
        )
    return manifest


def read_config(run_dir: Path, manifest: dict[str, Any] | None = None) -> TeachingConfig:
    """``config.json`` as a :class:`TeachingConfig`, checked against the manifest."""
    path = Path(run_dir) / "config.json"
    try:
        text = path.read_text(encoding="utf8")
    except FileNotFoundError:
        raise ResultsError(f"{path}: missing") from None
    if manifest is not None and manifest.get("config_sha256") not in (None, sha256(text)):
        raise ResultsError(f"{path}: does not match its manifest (another run's config?)")
    try:
        return TeachingConfig.from_dict(upgrade_config(json.loads(text)))
    except (json.JSONDecodeError, ValueError, TypeError, AttributeError) as err:
        raise ResultsError(f"{path}: not a valid TeachingConfig ({err})") from None


def _renamed(flat: dict[str, Any]) -> dict[str, Any]:
    return {RENAMED.get(k, k): v for k, v in flat.items() if k.rsplit(".")[-1] not in RETIRED}


def upgrade_config(data: dict[str, Any]) -> dict[str, Any]:
    """A configuration's data with the settings of :data:`RENAMED` under their new
    names, and without those of :data:`RETIRED`."""
    return nest(_renamed(flatten(data)))


def retired_settings(run_dir: Path) -> list[str]:
    """The settings of :data:`RETIRED` that a run's ``config.json`` sets true."""
    data = json.loads((Path(run_dir) / "config.json").read_text(encoding="utf8"))
    return [k for k, v in flatten(data).items() if k.rsplit(".")[-1] in RETIRED and v is True]


def upgrade_changes(changes: dict[str, Any]) -> dict[str, Any]:
    """A manifest's ``changes`` (dotted names, or whole groups of settings) with
    the settings of :data:`RENAMED` under their new names."""
    out = {}
    for key, value in changes.items():
        if isinstance(value, dict) and not key.endswith("kwargs"):
            value = nest(_renamed(flatten(value, f"{key}.")))
            for part in key.split("."):
                value = value[part]
        out[RENAMED.get(key, key)] = value
    return out


HISTORY = "history.csv"
#: A finished run's history after :func:`compact`: the same text, gzip-compressed.
PACKED_HISTORY = "history.csv.gz"


def has_history(run_dir: Path) -> bool:
    """Whether ``run_dir`` holds a history, plain or packed."""
    return any((Path(run_dir) / name).exists() for name in (HISTORY, PACKED_HISTORY))


def _history_bytes(run_dir: Path) -> tuple[Path, bytes]:
    """The history's text as written (the plain file first, else the packed one)."""
    plain, packed = Path(run_dir) / HISTORY, Path(run_dir) / PACKED_HISTORY
    try:
        return plain, plain.read_bytes()
    except FileNotFoundError:
        pass
    try:
        return packed, gzip.decompress(packed.read_bytes())
    except FileNotFoundError:
        raise ResultsError(f"{plain}: missing") from None
    except (OSError, EOFError, gzip.BadGzipFile) as err:
        raise ResultsError(f"{packed}: not a readable gzip file ({err})") from None


def read_history(run_dir: Path, manifest: dict[str, Any]) -> pd.DataFrame:
    """``history.csv`` (or its packed ``history.csv.gz``), checked against the
    manifest's hash and epoch count."""
    from surprise_lib.engine.teaching import COLUMNS

    path, data = _history_bytes(run_dir)
    if manifest.get("history_sha256") not in (None, sha256(data)):
        raise ResultsError(
            f"{path}: its contents do not match the manifest's hash (truncated, edited or "
            "from another run)"
        )
    try:
        table = pd.read_csv(io.BytesIO(data))
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as err:
        raise ResultsError(f"{path}: not a readable CSV ({err})") from None
    missing = [c for c in COLUMNS if c not in table.columns]
    if missing:
        raise ResultsError(f"{path}: missing column(s) {', '.join(missing)}")
    done = manifest.get("epochs_done")
    if done is not None and len(table) != done:
        raise ResultsError(f"{path}: {len(table)} rows but the manifest says {done} epochs")
    if len(table) and table.epoch.tolist() != list(range(len(table))):
        raise ResultsError(f"{path}: epochs are not 0, 1, 2, ... in order")
    return table


def compact(root: str | os.PathLike) -> list[Path]:
    """Pack the ``history.csv`` of every finished run under ``root`` into
    ``history.csv.gz`` (about a third of the size); returns the folders packed.

    A history is packed only once it reads back whole against its manifest,
    the packed file is written atomically and checked byte for byte before
    the plain one is removed, and the gzip header carries no time stamp, so
    packing the same history twice gives the same bytes. Runs still running,
    interrupted or failed keep their plain file (a resumed run rewrites it).
    """
    root = Path(root)
    if not root.is_dir():
        raise ResultsError(f"{root}: no such results folder")
    packed = []
    for run_dir in run_dirs(root):
        plain = run_dir / HISTORY
        if not plain.exists():
            continue
        manifest = read_manifest(run_dir)
        if manifest["status"] != "done":
            continue
        read_history(run_dir, manifest)  # whole and vouched for, or an error naming it
        data = plain.read_bytes()
        write_atomic(run_dir / PACKED_HISTORY, gzip.compress(data, compresslevel=9, mtime=0))
        if gzip.decompress((run_dir / PACKED_HISTORY).read_bytes()) != data:
            raise ResultsError(f"{run_dir / PACKED_HISTORY}: does not read back as {plain}")
        plain.unlink()
        packed.append(run_dir)
    return packed


def read_run(run_dir: Path) -> tuple[dict[str, Any], TeachingConfig, pd.DataFrame]:
    """Manifest, configuration and history of one run folder, all checked."""
    manifest = read_manifest(run_dir)
    config = read_config(run_dir, manifest)
    for key in ("experiment", "method", "seed"):
        if manifest[key] != getattr(config, key):
            raise ResultsError(
                f"{Path(run_dir) / 'manifest.json'}: {key} {manifest[key]!r} but config.json "
                f"says {getattr(config, key)!r}"
            )
    return manifest, config, read_history(run_dir, manifest)


def run_dirs(root: Path) -> list[Path]:
    """Every run folder under ``root`` (a folder holding a manifest.json)."""
    return sorted(p.parent for p in Path(root).rglob("manifest.json"))


# What a run writes before its first manifest (or keeps after losing it).
_RUN_FILES = ("config.json", HISTORY, PACKED_HISTORY, "checkpoint.pt", "run.lock")


def orphan_dirs(root: Path) -> dict[Path, list[str]]:
    """Folders under ``root`` that hold a run's files but no manifest.json (a run
    killed before it wrote one, or a manifest deleted), with the files they hold."""
    found: dict[Path, list[str]] = {}
    for name in _RUN_FILES:
        for path in Path(root).rglob(name):
            if not (path.parent / "manifest.json").exists():
                found.setdefault(path.parent, []).append(name)
    return dict(sorted(found.items()))


def load(
    root: str | os.PathLike,
    *,
    include_unfinished: bool = False,
    only: Iterable[str] | None = None,
) -> pd.DataFrame:
    """One long table of every finished run under ``root`` (with ``only``: of
    the run folders it names, relative to ``root``, e.g. a sweep's
    :meth:`~surprise_lib.experiments.sweeps.Sweep.paths`, so that a figure shows the runs of
    its sweep and no later seeds).

    Each row is one epoch of one run, with the history's columns plus
    ``experiment``, ``method``, ``seed``, ``variant``, ``run`` (the folder,
    relative to ``root``) and one column per changed setting of the run's
    variant (e.g. ``eta0_student``; NaN for runs that did not change it).
    ``include_unfinished`` adds the rows of runs still running, interrupted
    or failed (with a ``status`` column to tell them apart).

    Raises :class:`ResultsError` naming the file and the problem when a
    manifest, config or history is missing, corrupt, partial or foreign.
    """
    root = Path(root)
    if not root.is_dir():
        raise ResultsError(f"{root}: no such results folder")
    orphans = orphan_dirs(root)
    if orphans:
        names = ", ".join(p.relative_to(root).as_posix() for p in orphans)
        warnings.warn(
            f"{root}: skipped {len(orphans)} run folder(s) without a manifest.json: {names}",
            stacklevel=2,
        )
    frames = []
    wanted = None if only is None else {Path(p).as_posix() for p in only}
    for run_dir in run_dirs(root):
        if wanted is not None and run_dir.relative_to(root).as_posix() not in wanted:
            continue
        manifest = read_manifest(run_dir)
        if manifest["status"] != "done" and not include_unfinished:
            continue
        if manifest["status"] == "pending":
            continue
        _, config, history = read_run(run_dir)
        table = history.copy()
        for key in ("experiment", "method", "seed", "variant", "status"):
            table[key] = manifest[key]
        table["run"] = run_dir.relative_to(root).as_posix()
        for key, value in (manifest.get("changes") or {}).items():
            table[key] = json.dumps(value) if isinstance(value, dict | list) else value
        frames.append(table)
    if not frames:
        raise ResultsError(f"{root}: no finished runs found")
    return pd.concat(frames, ignore_index=True)
