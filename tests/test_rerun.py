"""`surprise-lib rerun`: a committed run re-made and compared bit for bit, with the
code that made it (here, or at its commit in a temporary worktree), and clear
refusals of what is not a finished run; `restore` re-makes a batched run as
`rerun` does. Every run here is tiny (two epochs of 200 steps)."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from surprise_lib.cli import main
from surprise_lib.engine.teaching import TeachingConfig
from surprise_lib.experiments import rerun, results
from surprise_lib.experiments.batches import BatchJob, execute_batch
from surprise_lib.experiments.runner import execute
from surprise_lib.experiments.sweeps import RunSpec

torch.set_num_threads(1)
REPO = Path(__file__).resolve().parents[1]
SINGLE = "mountaincar/ours/single/seed0"
MEMBER = "mountaincar/ours/batched/seed2"  # the second member of a batch of two


def config(seed: int) -> TeachingConfig:
    return TeachingConfig(
        experiment="mountaincar", method="ours", seed=seed, epochs=2, batch_size=200, num_envs=2
    )


@pytest.fixture(scope="module")
def made(tmp_path_factory) -> Path:
    """A results folder with a single-path run and a batch of two, made once."""
    out = tmp_path_factory.mktemp("made")
    assert execute(RunSpec(config(0), "single"), out).status == "done"
    job = BatchJob(tuple(RunSpec(config(s), "batched") for s in (1, 2)))
    assert [o.status for o in execute_batch(job, out)] == ["done", "done"]
    return out


@pytest.fixture
def out(made: Path, tmp_path: Path) -> Path:
    """A copy of ``made`` for a test to edit."""
    return Path(shutil.copytree(made, tmp_path / "results"))


def files(run_dir: Path) -> dict[str, bytes]:
    return {p.relative_to(run_dir).as_posix(): p.read_bytes() for p in run_dir.rglob("*")
            if p.is_file()}  # fmt: skip


def edit_manifest(run_dir: Path, **fields) -> None:
    manifest = json.loads((run_dir / "manifest.json").read_text())
    manifest.update(fields)
    (run_dir / "manifest.json").write_text(json.dumps(manifest))


def edit_history(run_dir: Path, epoch: int, column: str, by: float) -> None:
    """Change one value of history.csv, vouched for by the manifest's hash."""
    table = results.read_history(run_dir, results.read_manifest(run_dir))
    table.loc[epoch, column] += by
    text = results.history_csv(table)
    (run_dir / "history.csv").write_text(text)
    edit_manifest(run_dir, history_sha256=results.sha256(text))


@pytest.mark.parametrize("run", [SINGLE, MEMBER])
def test_a_run_reruns_identically_and_its_folder_is_untouched(made: Path, run, capsys) -> None:
    run_dir = made / run
    before = files(run_dir)
    assert main(["rerun", str(run_dir)]) == 0
    text = capsys.readouterr().out
    assert "re-making 2 epochs here" in text
    assert f"{run_dir}: identical over 2 epochs (20 columns; wall_time_s not compared)" in text
    assert main(["rerun", str(run_dir), "--epochs", "1"]) == 0
    assert "identical over 1 epoch (" in capsys.readouterr().out
    assert files(run_dir) == before


def test_an_edited_history_differs_at_its_epoch_and_column(out: Path, capsys) -> None:
    run_dir = out / MEMBER
    edit_history(run_dir, 1, "teacher_surprise", 0.25)
    before = files(run_dir)
    assert main(["rerun", str(run_dir)]) == 1
    text = capsys.readouterr().out
    assert "differs: first at epoch 1, column 'teacher_surprise'" in text
    assert "largest gap 0.25 in column 'teacher_surprise' at epoch 1; 1 of 2 epochs differ" in text
    assert main(["rerun", str(run_dir), "--epochs", "1"]) == 0  # the prefix is untouched
    assert files(run_dir) == before


def test_compare_reads_values_as_the_csv_holds_them() -> None:
    committed = pd.DataFrame(
        {"epoch": [0, 1], "wall_time_s": [1.0, 2.0], "a": [np.nan, 0.5], "b": [1.0, 2.0]}
    )
    same = committed.assign(wall_time_s=[7.0, 9.0])  # wall time is not compared
    assert rerun.compare(committed, same).identical
    other = committed.assign(a=[3.0, 0.5], b=[1.0, 2.5])
    found = rerun.compare(committed, other)
    assert found.first[:2] == (0, "a") and found.largest == (np.inf, 0, "a")
    assert found.differing_epochs == 2
    short = rerun.compare(committed, committed.iloc[:1].drop(columns="b"))
    assert not short.identical
    assert short.problems == (
        "the re-made history has 1 epochs, not 2",
        "the re-made history lacks column(s) b",
    )
    assert rerun.compare(committed, committed.iloc[:1], epochs=1).identical


def _foreign(run_dir: Path) -> None:
    (run_dir / "manifest.json").write_text(json.dumps({"format": "other-tool/3"}))


def _stray(run_dir: Path) -> None:
    edit_manifest(run_dir, batch={"name": "b", "members": ["mountaincar/ours/batched/seed7"]})


BAD = {
    "no such folder": (lambda d: shutil.rmtree(d), [], "not a run folder (no such folder)"),
    "no manifest": (
        lambda d: (d / "manifest.json").unlink(),
        [],
        "not a run folder (no manifest.json); a run folder holds manifest.json, config.json",
    ),
    "foreign format": (
        _foreign,
        [],
        "not a surprise_lib run manifest (format 'other-tool/3', expected one of",
    ),
    "unfinished": (
        lambda d: edit_manifest(d, status="running"),
        [],
        "status 'running'; only a finished run ('done') re-makes",
    ),
    "no history": (lambda d: (d / "history.csv").unlink(), [], "no history.csv"),
    "edited config": (
        lambda d: (d / "config.json").write_text((d / "config.json").read_text() + " "),
        [],
        "config.json: does not match its manifest's config_sha256",
    ),
    "stray batch": (_stray, [], "do not name this folder once"),
    "too many epochs": (lambda d: None, ["--epochs", "3"], "has 2 epochs; give 1 to 2"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_what_is_not_a_finished_run_exits_2_naming_it(out: Path, case, capsys) -> None:
    spoil, args, needle = BAD[case]
    run_dir = out / MEMBER
    spoil(run_dir)
    before = files(run_dir) if run_dir.exists() else {}
    assert main(["rerun", str(run_dir), *args]) == 2
    err = capsys.readouterr().err
    assert needle in err and str(run_dir) in err
    assert (files(run_dir) if run_dir.exists() else {}) == before


def test_a_run_of_other_code_without_its_commit_says_how_by_hand(out: Path, capsys) -> None:
    run_dir = out / SINGLE
    edit_manifest(run_dir, code_fingerprint="0" * 16, git_commit="f" * 40, git_dirty=False)
    assert main(["rerun", str(run_dir), "--epochs", "1"]) == 2
    err = capsys.readouterr().err
    assert f"commit {'f' * 40}, which is not in the repository" in err
    for step in ("worktree add --detach /tmp/rerun-fffffff", "-c 'import dataclasses",
                 "--remade /tmp/rerun-fffffff-history.csv --epochs 1", "--here"):  # fmt: skip
        assert step in err, step
    assert main(["rerun", str(run_dir), "--here", "--commit-check"]) == 2
    assert "give --commit-check (the default) or --here, not both" in capsys.readouterr().err
    edit_manifest(run_dir, git_commit="e" * 40, git_dirty=True)
    assert main(["rerun", str(run_dir)]) == 2
    assert "with uncommitted changes on top of eeee" in capsys.readouterr().err
    # The last step by hand: compare with a history re-made elsewhere.
    remade = out / "remade.csv"
    shutil.copy(run_dir / "history.csv", remade)
    assert main(["rerun", str(run_dir), "--remade", str(remade)]) == 0
    assert "identical over 2 epochs" in capsys.readouterr().out
    # With this checkout's code instead of the run's.
    assert main(["rerun", str(run_dir), "--here"]) == 0


def _head() -> str | None:
    try:
        found = subprocess.run(["git", "-C", str(REPO), "rev-parse", "HEAD"],
                               capture_output=True, text=True)  # fmt: skip
    except OSError:
        return None
    return found.stdout.strip() if found.returncode == 0 else None


@pytest.mark.skipif(_head() is None, reason="no git history here (a source download)")
@pytest.mark.parametrize("run", [SINGLE, MEMBER])
def test_a_run_of_another_commit_is_remade_in_a_worktree(out: Path, run, monkeypatch, capsys):
    """The commit path, on HEAD: a fingerprint that is not this code's sends the
    re-make to a temporary worktree of the manifest's commit (the member with its
    whole batch, as for a commit before the batching fix); the worktree is gone after."""
    run_dir = out / run
    edit_manifest(run_dir, code_fingerprint="0" * 16, git_commit=_head(), git_dirty=False)
    monkeypatch.setattr(rerun, "_after_fix", lambda commit: False)
    code = main(["rerun", str(run_dir)])
    text = capsys.readouterr().out
    assert f"re-making 2 epochs at {_head()[:7]} in a worktree" in text
    assert ("whole batch of 2" in text) == (run == MEMBER)
    # HEAD's code made the re-make; it equals this code's unless the tree has changes.
    head_code = text.split("has fingerprint ")[1].split(",")[0]
    if head_code == results.code_fingerprint():
        assert code == 0 and "identical over 2 epochs" in text
    else:
        assert code in (0, 1) and f"{run_dir}: " in text
    listed = subprocess.run(["git", "-C", str(REPO), "worktree", "list"],
                            capture_output=True, text=True).stdout  # fmt: skip
    assert "surprise-rerun-" not in listed
