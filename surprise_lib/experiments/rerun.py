"""Re-making a committed run and comparing its history bit for bit (``surprise-lib rerun``).

:func:`rerun` trains a finished run again from its ``config.json`` and compares
the result with ``history.csv`` on every column but ``wall_time_s``, value for
value as the CSV holds them (NaN equal to NaN). The code: this process's when
the manifest's ``code_fingerprint`` is this code's, else the run's ``git_commit``
(``surprise_lib/`` and ``pyproject.toml``) in a temporary detached worktree, run
by :data:`SNIPPET` (names every commit has) in a subprocess whose working folder
and ``PYTHONPATH`` are the worktree. A single-path run is re-made with
``teaching.run``; a batched one of :data:`FIXED` or later alone with
``run_batch([config])`` (its history does not depend on its batch-mates), an
older one with its whole batch, in its recorded order. A run made from
uncommitted changes or at a commit not in the repository cannot be re-made
automatically: the error prints the commands that do it by hand.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import os
import shlex
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import pandas as pd
import tyro

import surprise_lib
from surprise_lib.experiments import results
from surprise_lib.experiments.results import ResultsError

__all__ = ["FIXED", "SNIPPET", "Comparison", "RerunCommand", "RerunError", "compare", "rerun"]

FIXED = "a3ddf04"  # the first commit whose batch members train as they would alone
IGNORED = ("wall_time_s",)  # the one column a faithful re-make cannot reproduce
CODE_PATHS = ("surprise_lib", "pyproject.toml")  # all a worktree of another commit needs
REPO = Path(surprise_lib.__file__).resolve().parents[1]
FOLDER = "a run folder holds manifest.json, config.json and history.csv"

#: ``python -c SNIPPET OUT EPOCHS MEMBER RUN_DIR...`` in a checkout of the run's commit
#: writes to OUT the history re-made (member MEMBER of the RUN_DIRs' batch, or "single").
SNIPPET = """\
import dataclasses, json, sys
from pathlib import Path
import surprise_lib
try:
    from surprise_lib.experiments import results
    from surprise_lib.engine import teaching
except ImportError:  # a commit before the library was built in layers
    from surprise_lib import results, teaching
out, epochs, member, *dirs = sys.argv[1:]
if Path.cwd().resolve() not in Path(surprise_lib.__file__).resolve().parents:
    sys.exit(f"surprise_lib was imported from {surprise_lib.__file__}, not from {Path.cwd()}")
configs = [results.read_config(Path(d)) for d in dirs]
if epochs != "all":
    configs = [dataclasses.replace(c, epochs=int(epochs)) for c in configs]
if member == "single":
    history = teaching.run(configs[0], progress=False, torch_threads=1)
else:
    history = teaching.run_batch(configs, progress=False, torch_threads=1)[int(member)]
Path(out).write_text(results.history_csv(history), encoding="utf8")
print(json.dumps({"code_fingerprint": results.code_fingerprint()}))
"""


Flag = tyro.conf.FlagCreatePairsOff[bool]


class RerunError(ValueError):
    """A run that cannot be re-made as asked (bad input: the command exits with 2)."""


@dataclass
class RerunCommand:
    """Re-make a finished run and compare it with its history.csv bit for bit (every
    column but wall_time_s): exit 0 when identical, 1 when they differ, 2 for bad input."""

    run_dir: tyro.conf.Positional[Path]
    """the run's folder (<out>/<experiment>/<method>/<variant>/seed<k>/)"""
    epochs: int | None = None
    """re-make only the first N epochs and compare that prefix; default: every epoch"""
    commit_check: Annotated[Flag, tyro.conf.arg(help_behavior_hint="(the default)")] = False
    """re-make with the code that made the run: here if its code fingerprint is this
    code's, else at its git commit in a temporary worktree"""
    here: Flag = False
    """re-make with this checkout's code, whatever code made the run"""
    remade: Path | None = None
    """compare with this history, re-made elsewhere (by the printed commands), instead"""


@dataclass(frozen=True)
class Run:
    """A finished run folder, checked: manifest, history as read, batch members in order."""

    path: Path
    manifest: dict[str, Any]
    history: pd.DataFrame
    members: tuple[Path, ...] = ()  # () for a single-path run


@dataclass(frozen=True)
class Comparison:
    """A re-made history against the committed one, over ``epochs`` epochs."""

    epochs: int
    columns: tuple[str, ...]
    first: tuple[int, str, float, float] | None = None  # epoch, column, committed, re-made
    largest: tuple[float, int, str] | None = None  # gap, epoch, column
    differing_epochs: int = 0
    problems: tuple[str, ...] = ()  # missing epochs or columns

    @property
    def identical(self) -> bool:
        return self.first is None and not self.problems

    def describe(self) -> str:
        n = _plural(self.epochs)
        if self.identical:
            return f"identical over {n} ({len(self.columns)} columns; wall_time_s not compared)"
        parts = list(self.problems)
        if self.first is not None:
            epoch, column, want, got = self.first
            gap, at, where = self.largest
            parts += [
                f"first at epoch {epoch}, column {column!r} (history.csv {want!r}, "
                f"re-made {got!r})",
                f"largest gap {gap:.6g} in column {where!r} at epoch {at}",
                f"{self.differing_epochs} of {n} differ",
            ]
        return "differs: " + "; ".join(parts)


def _plural(epochs: int) -> str:
    return f"{epochs} epoch{'s' * (epochs != 1)}"


def as_csv(history: pd.DataFrame) -> pd.DataFrame:
    """``history`` as ``history.csv`` holds it: written as the runner writes it, read back."""
    return pd.read_csv(io.StringIO(results.history_csv(history)))


def compare(committed: pd.DataFrame, remade: pd.DataFrame, epochs: int | None = None) -> Comparison:
    """The first ``epochs`` rows (default: all) of two histories, both as read from CSV,
    value for value on every committed column but ``wall_time_s``."""
    n = len(committed) if epochs is None else epochs
    columns = tuple(c for c in committed.columns if c not in IGNORED)
    problems = []
    if len(remade) < n:
        problems.append(f"the re-made history has {len(remade)} epochs, not {n}")
    missing = [c for c in columns if c not in remade.columns]
    if missing:
        problems.append(f"the re-made history lacks column(s) {', '.join(missing)}")
    rows = min(n, len(remade))
    first = largest = None
    bad = np.zeros(rows, dtype=bool)
    for column in (c for c in columns if c not in missing):
        a = committed[column].to_numpy(dtype=float)[:rows]
        b = remade[column].to_numpy(dtype=float)[:rows]
        differs = ~((a == b) | (np.isnan(a) & np.isnan(b)))
        if not differs.any():
            continue
        bad |= differs
        with np.errstate(invalid="ignore"):
            gaps = np.where(np.isnan(a) | np.isnan(b), np.inf, np.abs(a - b))
        gaps = np.where(differs, gaps, -1.0)
        e, k = int(np.argmax(differs)), int(np.argmax(gaps))
        if first is None or e < first[0]:
            first = (e, column, float(a[e]), float(b[e]))
        if largest is None or gaps[k] > largest[0]:
            largest = (float(gaps[k]), k, column)
    return Comparison(n, columns, first, largest, int(bad.sum()), tuple(problems))


# ---------------------------------------------------------------- the run folder
def read_run_folder(run_dir: str | os.PathLike) -> Run:
    """The finished run in ``run_dir``, checked; :class:`RerunError` names what is wrong."""
    path = Path(run_dir)
    if not (path / "manifest.json").is_file():
        what = "no manifest.json" if path.is_dir() else "no such folder"
        raise RerunError(f"{path}: not a run folder ({what}); {FOLDER}")
    try:
        manifest = results.read_manifest(path)
        if (status := manifest["status"]) != "done":
            raise RerunError(f"{path}: status {status!r}; only a finished run ('done') re-makes")
        _check_config(path, manifest)
        if not results.has_history(path):
            raise RerunError(f"{path}: no history.csv (or history.csv.gz) to compare with")
        history = results.read_history(path, manifest)
    except ResultsError as err:
        raise RerunError(str(err)) from None
    return Run(path, manifest, history, _members(path, manifest))


def _check_config(run_dir: Path, manifest: dict[str, Any]) -> None:
    path = run_dir / "config.json"
    if not path.is_file():
        raise RerunError(f"{path}: missing; a run is re-made from its config.json")
    if manifest.get("config_sha256") not in (None, results.sha256(path.read_bytes())):
        raise RerunError(f"{path}: does not match its manifest's config_sha256 (edited?)")


def _members(run_dir: Path, manifest: dict[str, Any]) -> tuple[Path, ...]:
    """A batched run's member folders in batch order (() for a single-path run)."""
    batch = manifest.get("batch")
    if batch is None:
        return ()
    members = batch.get("members") if isinstance(batch, dict) else None
    where = run_dir / "manifest.json"
    if not (isinstance(members, list) and members and all(isinstance(m, str) for m in members)):
        raise RerunError(f"{where}: batch {batch!r} is not {{'members': [run folders], ...}}")
    parts = run_dir.resolve().parts
    own = [m for m in members if parts[-len(Path(m).parts) :] == Path(m).parts]
    if len(own) != 1:
        raise RerunError(f"{where}: batch members {members} do not name this folder once")
    root = run_dir.resolve().parents[len(Path(own[0]).parts) - 1]
    return tuple(root / m for m in members)


def _epochs(run: Run, epochs: int | None) -> int:
    total = len(run.history)
    if epochs is not None and not 1 <= epochs <= total:
        raise RerunError(f"--epochs {epochs}: {run.path} has {total} epochs; give 1 to {total}")
    return total if epochs is None else epochs


# ---------------------------------------------------------------- re-making
def remake(configs: list[Any], member: int | None, epochs: int | None) -> pd.DataFrame:
    """:data:`SNIPPET` with this code: ``epochs`` epochs (None: all) of ``teaching.run``
    (``member`` None) or of member ``member`` of ``run_batch``, as the CSV holds them."""
    from surprise_lib.engine import teaching

    if epochs is not None:
        configs = [dataclasses.replace(c, epochs=epochs) for c in configs]
    if member is None:
        return as_csv(teaching.run(configs[0], progress=False, torch_threads=1))
    return as_csv(teaching.run_batch(configs, progress=False, torch_threads=1)[member])


# ---------------------------------------------------------------- another commit
def _git(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["git", "-C", str(REPO), *args], capture_output=True, text=True)


def _git_says_yes(*args: str) -> bool:
    try:
        return _git(*args).returncode == 0
    except OSError:  # no git
        return False


def _after_fix(commit: str) -> bool:
    """Whether ``commit`` descends from :data:`FIXED` (unknown: no; a whole batch is right)."""
    return _git_says_yes("merge-base", "--is-ancestor", FIXED, commit)


def _snippet_args(run: Run, out: str | Path, epochs: int, whole_batch: bool) -> list[str]:
    """SNIPPET's arguments: OUT EPOCHS MEMBER RUN_DIR..."""
    n, own = "all" if epochs == len(run.history) else str(epochs), run.path.resolve()
    if not whole_batch:
        return [str(out), n, "0" if run.members else "single", str(own)]
    return [str(out), n, str(run.members.index(own)), *map(str, run.members)]


def remake_at(run: Run, commit: str, epochs: int, log=print) -> pd.DataFrame:
    """The run's first ``epochs`` epochs re-made by ``commit``'s code in a temporary
    worktree (removed afterwards), as the CSV holds them."""
    whole = bool(run.members) and not _after_fix(commit)
    how = "alone, with run_batch([config])" if run.members else "with teaching.run"
    for folder in run.members if whole else ():  # each mate's config, vouched for
        try:
            _check_config(folder, results.read_manifest(folder))
        except (RerunError, ResultsError) as err:
            raise RerunError(f"{run.path} is re-made with its whole batch, but {err}") from None
        how = f"with its whole batch of {len(run.members)} (batched before {FIXED})"
    log(f"re-making {_plural(epochs)} at {commit[:7]} in a worktree, {how}")
    with code_at(commit, log) as tree:
        return _run_snippet(run, tree, tree.parent / "history.csv", epochs, whole, log)


@contextlib.contextmanager
def code_at(commit: str, log=print) -> Iterator[Path]:
    """The library's code (:data:`CODE_PATHS`) at ``commit``, checked out in a
    temporary detached git worktree of this repository and removed afterwards;
    yields the worktree's folder (put it first on ``PYTHONPATH``)."""
    with tempfile.TemporaryDirectory(prefix="surprise-code-") as tmp:
        tree = Path(tmp) / "code"
        added = _git("worktree", "add", "--detach", "--no-checkout", str(tree), commit)
        if added.returncode:
            raise RerunError(f"git worktree add {commit} failed: {added.stderr.strip()}")
        try:
            checkout = subprocess.run(
                ["git", "-C", str(tree), "checkout", commit, "--", *CODE_PATHS],
                capture_output=True, text=True,
            )  # fmt: skip
            if checkout.returncode:
                raise RerunError(f"checking out {commit} failed: {checkout.stderr.strip()}")
            yield tree
        finally:
            removed = _git("worktree", "remove", "--force", str(tree))
            if removed.returncode:
                log(f"could not remove the worktree {tree}: {removed.stderr.strip()}")


def _run_snippet(run: Run, tree: Path, out: Path, epochs: int, whole: bool, log) -> pd.DataFrame:
    commit = run.manifest["git_commit"]
    path = os.pathsep.join(p for p in (str(tree), os.environ.get("PYTHONPATH")) if p)
    made = subprocess.run(
        [sys.executable, "-c", SNIPPET, *_snippet_args(run, out, epochs, whole)],
        cwd=tree, env={**os.environ, "PYTHONPATH": path}, stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    if made.returncode:
        raise RerunError(f"the re-make at {commit[:7]} failed (exit {made.returncode}; see above)")
    fingerprint = json.loads(made.stdout.splitlines()[-1])["code_fingerprint"]
    if fingerprint != run.manifest.get("code_fingerprint"):
        log(f"note: the code of {commit[:7]} has fingerprint {fingerprint}, not the manifest's")
    return pd.read_csv(out)


def _by_hand(run: Run, why: str, epochs: int, dirty: bool) -> str:
    """Why a run cannot be re-made automatically and the commands that do it by hand."""
    commit = run.manifest.get("git_commit") or "COMMIT"
    tree, out = f"/tmp/rerun-{commit[:7]}", f"/tmp/rerun-{commit[:7]}-history.csv"
    whole = bool(run.members) and not (commit != "COMMIT" and _after_fix(commit))
    snippet = shlex.join(["-c", SNIPPET, *_snippet_args(run, out, epochs, whole)])
    cli = f"{shlex.quote(sys.executable)} -m surprise_lib"
    prefix = ["--epochs", str(epochs)] if epochs < len(run.history) else []
    again = [str(run.path), "--remade", out, *prefix]
    get = [
        f"git -C {REPO} fetch <a remote that has it> {commit}",
        f"git -C {REPO} worktree add --detach {tree} {commit}",
    ]
    if dirty:
        get = [
            f"# rebuild at {tree} the tree that made it, {commit} and its uncommitted changes,",
            f"# until results.code_fingerprint() there is {run.manifest.get('code_fingerprint')}",
        ]
    steps = [
        *get,
        f"cd {tree}",
        f"PYTHONPATH={tree} {shlex.quote(sys.executable)} {snippet}",
        f"cd {shlex.quote(os.getcwd())}",
        f"{cli} rerun {shlex.join(again)}",
        *([] if dirty else [f"git -C {REPO} worktree remove --force {tree}"]),
    ]
    return (
        f"{run.path}: cannot be re-made automatically: {why}. By hand:\n"
        + "\n".join(f"  {s}" for s in steps)
        + f"\n(or re-make it with this checkout's code: {cli} rerun {run.path} --here)"
    )


def _commit_for(run: Run, epochs: int) -> str:
    """The run's commit, to check out, or a RerunError saying why not and how by hand."""
    m, commit, dirty = run.manifest, run.manifest.get("git_commit"), False
    made = f"it was made by other code (fingerprint {m.get('code_fingerprint')}, this code's "
    made += f"{results.code_fingerprint()})"
    if not commit:
        why = f"{made} and its manifest names no git commit"
    elif m.get("git_dirty"):
        why, dirty = f"{made} with uncommitted changes on top of {commit} (git_dirty)", True
    elif not _git_says_yes("cat-file", "-e", f"{commit}^{{commit}}"):
        why = f"{made} at commit {commit}, which is not in the repository {REPO}"
    else:
        return commit
    raise RerunError(_by_hand(run, why, epochs, dirty))


# ---------------------------------------------------------------- the command
def rerun(
    run_dir: str | os.PathLike,
    *,
    epochs: int | None = None,
    here: bool = False,
    remade: str | os.PathLike | None = None,
    log=print,
) -> Comparison:
    """Re-make the first ``epochs`` epochs of the finished run in ``run_dir`` with the
    code that made it (``here``: this code; ``remade``: take that history file) and
    compare them with history.csv. Writes nothing to the run folder."""
    run = read_run_folder(run_dir)
    n = _epochs(run, epochs)
    if remade is not None:
        try:
            table = pd.read_csv(remade)
        except (OSError, pd.errors.ParserError, pd.errors.EmptyDataError) as err:
            raise RerunError(f"--remade {remade}: not a readable history ({err})") from None
    elif here or run.manifest.get("code_fingerprint") == results.code_fingerprint():
        try:
            config = results.read_config(run.path, run.manifest)
        except ResultsError as err:
            raise RerunError(f"{err} (for this code)") from None
        how = "alone, with run_batch([config])" if run.members else "with teaching.run"
        log(f"re-making {_plural(n)} here (code {results.code_fingerprint()}), {how}")
        table = remake([config], 0 if run.members else None, None if n == len(run.history) else n)
    else:
        table = remake_at(run, _commit_for(run, n), n, log)
    return compare(run.history, table, n)


def command(cmd: RerunCommand) -> int:
    """``surprise-lib rerun``: 0 when identical, 1 when the histories differ."""
    if cmd.here and cmd.commit_check:
        raise RerunError("give --commit-check (the default) or --here, not both")
    comparison = rerun(cmd.run_dir, epochs=cmd.epochs, here=cmd.here, remade=cmd.remade)
    print(f"{cmd.run_dir}: {comparison.describe()}")
    return 0 if comparison.identical else 1
