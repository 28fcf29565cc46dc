"""Batched sweeps: members write their own folders, resume after SIGKILL, skip what is done."""

from __future__ import annotations

import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest
import torch

from surprise_lib.cli import main
from surprise_lib.engine.loop import run_batch
from surprise_lib.engine.teaching import TeachingConfig
from surprise_lib.experiments import results
from surprise_lib.experiments.batches import group
from surprise_lib.experiments.executor import CHECKPOINT as BATCH_CHECKPOINT
from surprise_lib.experiments.results import ResultsError
from surprise_lib.experiments.sweeps import RunSpec, Sweep, load_sweep

torch.set_num_threads(1)
SWEEP = (
    'name = "pair"\nexperiments = ["cartpole-polemass"]\nmethods = ["ours", "surprise"]\n'
    "seeds = [0, 1]\nbase = { epochs = {epochs}, batch_size = 200 }\n"
)
RUNS = [f"cartpole-polemass/{m}/default/seed{s}" for m in ("ours", "surprise") for s in (0, 1)]


def sweep_file(tmp_path: Path, epochs: int = 3) -> Path:
    path = tmp_path / "pair.toml"
    path.write_text(SWEEP.replace("{epochs}", str(epochs)))
    return path


def history(run_dir: Path) -> pd.DataFrame:
    manifest = results.read_manifest(run_dir)
    return results.read_history(run_dir, manifest).drop(columns="wall_time_s")


def reference(path: Path) -> dict[str, pd.DataFrame]:
    """Each run's history trained alone, as history.csv would hold it."""
    import io

    out = {}
    for spec in load_sweep(path).runs():
        text = results.history_csv(run_batch([spec.config], progress=False)[0])
        out[str(spec.path)] = pd.read_csv(io.StringIO(text)).drop(columns="wall_time_s")
    return out


def test_a_batched_sweep_writes_every_members_folder(tmp_path: Path) -> None:
    path, out = sweep_file(tmp_path), tmp_path / "out"
    # Two batches (of three runs and of one) on a pool of two processes.
    assert main(["sweep", str(path), "--out", str(out), "--members", "3", "--workers", "2"]) == 0
    alone = reference(path)
    names = set()
    for run in RUNS:
        manifest = results.read_manifest(out / run)
        assert manifest["status"] == "done"
        assert manifest["final_policies"] == ["teacher_final.pt", "student_final.pt"]
        # Every run names its engine; a batch of more than one also names its batch.
        members = manifest["engine"]["members"]
        assert manifest["engine"]["ballast"] is True and members in (1, 3)
        if members == 3:
            assert run in manifest["batch"]["members"]
            names.add(manifest["batch"]["name"])
        else:
            assert "batch" not in manifest
        pd.testing.assert_frame_equal(history(out / run), alone[run])
        assert not (out / run / BATCH_CHECKPOINT).exists()
        assert not (out / run / "run.lock").exists()
    assert len(names) == 1  # a batch of three (and one of one)
    # A finished member is skipped; a batch whose members are partly done trains the rest.
    shutil.rmtree(out / RUNS[1])
    before = (out / RUNS[0] / "manifest.json").read_text()
    assert main(["sweep", str(path), "--out", str(out), "--members", "3", "--workers", "1"]) == 0
    assert (out / RUNS[0] / "manifest.json").read_text() == before
    pd.testing.assert_frame_equal(history(out / RUNS[1]), alone[RUNS[1]])
    remade = results.read_manifest(out / RUNS[1])
    assert remade["engine"]["members"] == 1 and "batch" not in remade


def test_a_killed_batch_resumes_bit_for_bit(tmp_path: Path) -> None:
    path, out = sweep_file(tmp_path, epochs=8), tmp_path / "out"
    command = [sys.executable, "-m", "surprise_lib", "sweep", str(path), "--out", str(out),
               "--members", "4", "--workers", "1", "--checkpoint-every", "2",
               "--progress", "False"]  # fmt: skip
    driver = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    first = out / sorted(RUNS)[0]
    deadline = time.monotonic() + 180
    while True:
        assert driver.poll() is None and time.monotonic() < deadline, driver.communicate()
        try:
            if results.read_manifest(first).get("epochs_done", 0) >= 4:
                break
        except ResultsError:
            pass
        time.sleep(0.05)
    driver.send_signal(signal.SIGKILL)
    driver.wait(timeout=60)
    assert (first / BATCH_CHECKPOINT).exists()
    assert results.read_manifest(first)["epochs_done"] < 8
    resumed = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert resumed.returncode == 0, resumed.stderr
    assert "resumed from its epoch-" in (out / "logs" / "pair.log").read_text()
    for run, expected in reference(path).items():
        pd.testing.assert_frame_equal(history(out / run), expected)


def test_batches_are_formed_from_runs_that_may_share_one() -> None:
    def spec(method="ours", seed=0, **changes) -> RunSpec:
        cfg = TeachingConfig(
            experiment="mountaincar", method=method, seed=seed, epochs=2, **changes
        )
        return RunSpec(cfg, "v")

    specs = [spec(seed=s) for s in range(5)] + [spec("surprise", s) for s in range(2)]
    specs += [spec("trpo", s) for s in range(2)] + [spec(seed=9, batch_size=400)]
    jobs = group(specs, members=4)
    assert sorted(len(j.specs) for j in jobs) == [1, 2, 3, 4]
    for job in jobs:
        methods = {s.config.method for s in job.specs}
        assert methods <= {"ours", "surprise"} or methods == {"trpo"}
    assert [j.name for j in group(list(reversed(specs)), members=4)] == [j.name for j in jobs]
    with pytest.raises(ValueError, match="--members must be at least 1, got 0"):
        group(specs, members=0)
    # HalfCheetah's 5000 steps per epoch: at most four members to a batch.
    cheetahs = [
        RunSpec(TeachingConfig(experiment="halfcheetah-headangle", seed=s, epochs=2), "v")
        for s in range(10)
    ]
    assert [len(j.specs) for j in group(cheetahs, members=16)] == [4, 4, 2]


def test_a_folder_of_the_retired_fast_path_loads_but_is_never_resumed(tmp_path) -> None:
    """A configuration written when the hand-written ``fast`` loops existed loads
    without them (the run stays readable and judged), but neither the lone nor
    the batched runner trains into its folder: it is a closed code version."""
    import json

    from surprise_lib.experiments.batches import run_batches

    sweep = Sweep("f", ("mountaincar",), ("trpo",), seeds=(0, 1),
                  base={"epochs": 1, "batch_size": 200, "num_envs": 2})  # fmt: skip
    specs = sweep.runs()
    assert [o.status for o in run_batches(specs, tmp_path, members=2)] == ["done", "done"]
    old = tmp_path / specs[0].path
    data = json.loads((old / "config.json").read_text())
    data["teacher"]["value"]["fast"] = True
    text = json.dumps(data, indent=1)
    (old / "config.json").write_text(text)
    manifest = json.loads((old / "manifest.json").read_text())
    manifest.update(config_sha256=results.sha256(text), status="interrupted")
    (old / "manifest.json").write_text(json.dumps(manifest))
    assert results.read_config(old) == specs[0].config
    assert results.retired_settings(old) == ["teacher.value.fast"]
    outcomes = run_batches(specs, tmp_path, members=2)
    assert [o.status for o in outcomes] == ["failed", "skipped"]
    assert "retired code path (teacher.value.fast = true)" in outcomes[0].message
