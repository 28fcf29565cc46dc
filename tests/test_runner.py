"""The experiment runner: resume after SIGKILL and SIGTERM bit for bit, atomic
writes, refusal of corrupt or foreign files, skipped and failed runs, the
Ray backend against the local one, and the command line's help and errors.

Every run here is tiny (a few epochs of a few hundred steps)."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
import typing
from pathlib import Path

import pandas as pd
import pytest
import torch

from surprise_lib.cli import ShownStatus, main
from surprise_lib.core.settings import nest
from surprise_lib.engine.config import METHODS, PAPER_SETTINGS
from surprise_lib.engine.loop import BatchLoop
from surprise_lib.engine.teaching import TeachingConfig, run
from surprise_lib.envs import EXPERIMENTS
from surprise_lib.experiments import lifetime, results, runner
from surprise_lib.experiments.costs import (
    MEASURED_STEPS_PER_SECOND,
    REFERENCE_CPU,
    estimate_seconds,
    measured_speeds,
    speed_key,
)
from surprise_lib.experiments.results import ResultsError, write_atomic
from surprise_lib.experiments.runner import RunOptions, execute, run_all
from surprise_lib.experiments.status import SHOWN_STATUSES, status_table
from surprise_lib.experiments.sweeps import (
    ETA_GRID_EXPERIMENTS,
    SWEEPS,
    RunSpec,
    Sweep,
    Variant,
    load_sweep,
    sweep_from_dict,
)

torch.set_num_threads(1)
TINY = dict(epochs=4, batch_size=200)
REPO = Path(__file__).resolve().parents[1]


def spec(seed=0, experiment="mountaincar-power", method="ours", **changes) -> RunSpec:
    cfg = TeachingConfig(experiment=experiment, method=method, seed=seed, **{**TINY, **changes})
    return RunSpec(cfg, "tiny")


def history(run_dir: Path) -> pd.DataFrame:
    manifest = results.read_manifest(run_dir)
    return results.read_history(run_dir, manifest).drop(columns="wall_time_s")


def reference(cfg: TeachingConfig) -> pd.DataFrame:
    """The history of the same run done in one go, as written to history.csv."""
    import io

    text = results.history_csv(run(cfg, progress=False))
    return pd.read_csv(io.StringIO(text)).drop(columns="wall_time_s")


# ---------------------------------------------------------------------- resume
def _start(args: list[str], tmp_path: Path) -> subprocess.Popen:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.Popen(
        [sys.executable, "-m", "surprise_lib", "run", *args, "--out", str(tmp_path)],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )


def _wait_for_epochs(run_dir: Path, epochs: int, process: subprocess.Popen) -> None:
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        assert process.poll() is None, process.communicate()
        try:
            if results.read_manifest(run_dir).get("epochs_done", 0) >= epochs:
                return
        except ResultsError:
            pass
        time.sleep(0.05)
    raise AssertionError(f"the run never reached {epochs} epochs")


LONG = ["--experiment", "halfcheetah-headangle", "--epochs", "12", "--batch-size", "500"]
LONG_CFG = TeachingConfig(experiment="halfcheetah-headangle", epochs=12, batch_size=500)


@pytest.mark.parametrize("how", ["SIGKILL", "SIGTERM"])
def test_a_stopped_run_resumes_bit_identically(tmp_path: Path, how: str) -> None:
    """Kill the process mid-run (after its checkpoint at epoch 4); running the
    same command again resumes and gives exactly the uninterrupted history.
    SIGTERM writes a checkpoint, marks the run interrupted and exits 1."""
    args = [*LONG, "--checkpoint-every", "2", "--variant", "v", "--no-progress"]
    process = _start(args, tmp_path)
    run_dir = tmp_path / "halfcheetah-headangle/ours/v/seed0"
    _wait_for_epochs(run_dir, 4, process)
    process.send_signal(getattr(signal, how))
    process.wait(timeout=120)
    manifest = results.read_manifest(run_dir)
    assert (run_dir / "checkpoint.pt").exists()
    assert manifest["epochs_done"] < 12
    if how == "SIGTERM":
        assert process.returncode == 1
        assert manifest["status"] == "interrupted"
    row = status_table(tmp_path).set_index("run").loc["halfcheetah-headangle/ours/v/seed0"]
    assert row.status == {"SIGKILL": "stopped", "SIGTERM": "interrupted"}[how]
    done = manifest["epochs_done"]
    pace = manifest["wall_time_s"] / done * (12 - done) / 60
    assert row.left_min == pytest.approx(pace, abs=0.05) and row.left_min >= 0
    resumed = _start(args, tmp_path)
    resumed.wait(timeout=300)
    assert resumed.returncode == 0, resumed.communicate()
    assert results.read_manifest(run_dir)["status"] == "done"
    assert not (run_dir / "checkpoint.pt").exists()
    pd.testing.assert_frame_equal(history(run_dir), reference(LONG_CFG))


def test_finished_runs_are_skipped_and_snapshots_saved(tmp_path: Path) -> None:
    s = RunSpec(spec().config, "tiny", snapshots=(0, 2, 4))
    first = execute(s, tmp_path)
    assert first.status == "done"
    policies = sorted(p.name for p in (tmp_path / s.path / "policies").iterdir())
    assert policies == [
        "student_final.pt", "teacher_epoch0.pt", "teacher_epoch2.pt", "teacher_epoch4.pt",
        "teacher_final.pt",
    ]  # fmt: skip
    state = torch.load(tmp_path / s.path / "policies/teacher_epoch4.pt", weights_only=True)
    assert "mean_net.0.weight" in state
    final = torch.load(tmp_path / s.path / "policies/teacher_final.pt", weights_only=True)
    assert all(torch.equal(final[k], state[k]) for k in state)  # epoch 4 is the last
    manifest = results.read_manifest(tmp_path / s.path)
    assert manifest["final_policies"] == ["teacher_final.pt", "student_final.pt"]
    stamp = (tmp_path / s.path / "history.csv").stat().st_mtime_ns
    again = execute(s, tmp_path)
    assert again.status == "skipped"
    assert (tmp_path / s.path / "history.csv").stat().st_mtime_ns == stamp
    # Skipping writes nothing, not even a lock (the folder may be read-only).
    with pytest.MonkeyPatch.context() as m:
        m.setattr(lifetime, "claim", lambda run_dir: pytest.fail("a finished run was locked"))
        assert execute(s, tmp_path).status == "skipped"


def test_final_policies_are_the_trained_agents(tmp_path: Path) -> None:
    """The kept policies are the Teacher and Student a run ends with (a
    baseline has no Student, so keeps the Teacher's only)."""
    s = spec(seed=2)
    assert execute(s, tmp_path).status == "done"
    loop = BatchLoop([s.config])
    for _ in range(s.config.epochs):
        loop.epoch()
    folder = tmp_path / s.path / "policies"
    trained = loop.member_policies(0)
    for name, module in (
        ("teacher_final", trained["teacher"]),
        ("student_final", trained["student"]),
    ):
        saved = torch.load(folder / f"{name}.pt", weights_only=True)
        assert saved.keys() == module.state_dict().keys()
        assert all(torch.equal(saved[k], v) for k, v in module.state_dict().items())
    baseline = spec(seed=2, method="trpo")
    assert execute(baseline, tmp_path).status == "done"
    kept = sorted(p.name for p in (tmp_path / baseline.path / "policies").iterdir())
    assert kept == ["teacher_final.pt"]


def test_a_run_folder_is_held_by_one_process(tmp_path: Path, monkeypatch) -> None:
    """While one process holds a run, another asked for it is refused with the
    holder's pid and writes nothing; the lock goes with the finished run."""
    s = spec()
    run_dir = tmp_path / s.path
    with lifetime.claim(run_dir):
        holder = subprocess.run(
            [sys.executable, "-c", CLAIM_FROM_ANOTHER_PROCESS, str(tmp_path)],
            capture_output=True, text=True, timeout=120,
        )  # fmt: skip
        assert holder.returncode == 0, holder.stderr
        said = holder.stdout.splitlines()
        assert said[0].startswith("busy ")  # not a failure of the run: it is running elsewhere
        assert f"in use by another process (pid {os.getpid()})" in said[0]
        assert said[1].startswith("busy ") and f"(pid {os.getpid()})" in said[1]  # the log line
        assert said[2:] == ["logged: busy", "batched: busy"]
        assert not (run_dir / "manifest.json").exists()
    assert execute(s, tmp_path).status == "done"
    assert not (run_dir / runner.LOCK).exists()
    # An interrupted run keeps its lock file, which the next holder locks again.
    monkeypatch.setattr(lifetime, "_PROCESS", lifetime._Process())
    monkeypatch.setattr(lifetime._PROCESS, "driver_pid", -1)  # as if the driver had died
    other = spec(seed=1)
    assert execute(other, tmp_path).message == "not started: its driver is gone"
    assert not (tmp_path / other.path).exists()
    epoch = BatchLoop.epoch
    monkeypatch.setattr(lifetime, "_PROCESS", lifetime._Process())

    def driver_dies_after_one_epoch(loop):
        row = epoch(loop)
        monkeypatch.setattr(lifetime._PROCESS, "driver_pid", -1)
        return row

    monkeypatch.setattr(BatchLoop, "epoch", driver_dies_after_one_epoch)
    stopped = execute(other, tmp_path)
    assert (stopped.status, stopped.message) == (
        "interrupted", "its driver is gone; resumes from its checkpoint"
    )  # fmt: skip
    assert results.read_manifest(tmp_path / other.path)["epochs_done"] == 1
    assert (tmp_path / other.path / runner.LOCK).exists()
    monkeypatch.setattr(BatchLoop, "epoch", epoch)
    monkeypatch.setattr(lifetime, "_PROCESS", lifetime._Process())
    assert execute(other, tmp_path).status == "done"
    pd.testing.assert_frame_equal(history(tmp_path / other.path), reference(other.config))


CLAIM_FROM_ANOTHER_PROCESS = """
import sys
from surprise_lib.experiments.runner import execute
from surprise_lib.experiments.sweeps import RunSpec
from surprise_lib.engine.teaching import TeachingConfig
from surprise_lib.experiments.runner import run_all
from surprise_lib.experiments.batches import run_batches
cfg = TeachingConfig(experiment="mountaincar-power", seed=0, epochs=4, batch_size=200)
spec = RunSpec(cfg, "tiny")
outcome = execute(spec, sys.argv[1])
print(outcome.status, outcome.message)
print("logged:", run_all([spec], sys.argv[1], log=print)[0].status)
print("batched:", run_batches([spec], sys.argv[1], members=2)[0].status)
"""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


@pytest.mark.parametrize("workers, how", [(2, "SIGKILL"), (1, "SIGTERM")])
def test_stopping_a_sweeps_driver_stops_its_runs(tmp_path: Path, workers: int, how: str) -> None:
    """Kill a two-worker sweep's driver (SIGKILL), or stop a one-process sweep
    (SIGTERM), while its first runs train: each stops at its next epoch with a
    checkpoint, marked interrupted, the processes end, and no queued run starts."""
    sweep_file = tmp_path / "slow.toml"
    sweep_file.write_text(
        'name = "slow"\nexperiments = ["halfcheetah-headangle"]\nmethods = ["ours"]\n'
        "seeds = [0, 1, 2, 3]\nbase = { epochs = 12, batch_size = 500 }\n"
    )
    out = tmp_path / "out"
    command = [sys.executable, "-m", "surprise_lib", "sweep", str(sweep_file), "--out", str(out),
               "--workers", str(workers), "--checkpoint-every", "2",
               "--progress", "False"]  # fmt: skip
    driver = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    runs = [out / f"halfcheetah-headangle/ours/default/seed{k}" for k in range(4)]
    started = runs[:workers]
    deadline = time.monotonic() + 120
    while not all((r / "checkpoint.pt").exists() for r in started):
        assert driver.poll() is None and time.monotonic() < deadline, driver.communicate()
        time.sleep(0.05)
    pids = {results.read_manifest(r)["pid"] for r in started}
    driver.send_signal(getattr(signal, how))
    driver.wait(timeout=60)
    deadline = time.monotonic() + 120
    while any(_alive(pid) for pid in pids):
        assert time.monotonic() < deadline, "a run went on after its driver stopped"
        time.sleep(0.1)
    for r in started:
        manifest = results.read_manifest(r)
        assert manifest["status"] == "interrupted" and manifest["epochs_done"] < 12, manifest
        assert (r / "checkpoint.pt").exists()
    assert not any((r / "manifest.json").exists() for r in runs[workers:])


# ---------------------------------------------------------------------- atomic writes, bad files
def test_a_crash_while_writing_leaves_the_old_file(tmp_path: Path, monkeypatch) -> None:
    path = tmp_path / "history.csv"
    write_atomic(path, "old contents\n")

    def crash(*args, **kwargs):
        raise OSError("disk gone")

    monkeypatch.setattr(os, "replace", crash)
    with pytest.raises(OSError, match="disk gone"):
        write_atomic(path, "new contents that never land\n")
    assert path.read_text() == "old contents\n"
    assert [p.name for p in tmp_path.iterdir()] == ["history.csv"]  # no temporary left


def test_corrupt_partial_or_foreign_files_are_named(tmp_path: Path) -> None:
    s = spec()
    execute(s, tmp_path)
    run_dir = tmp_path / s.path
    csv = run_dir / "history.csv"
    good = csv.read_bytes()
    csv.write_bytes(good[: len(good) // 2])  # truncated
    with pytest.raises(ResultsError, match=r"history\.csv.*hash"):
        results.load(tmp_path)
    csv.write_bytes(good)
    results.load(tmp_path)  # restored: fine again
    manifest = json.loads((run_dir / "manifest.json").read_text())
    (run_dir / "manifest.json").write_text(json.dumps({**manifest, "format": "other/1"}))
    with pytest.raises(ResultsError, match=r"manifest\.json.*not a surprise_lib run manifest"):
        results.load(tmp_path)
    (run_dir / "manifest.json").write_text("{not json")
    with pytest.raises(ResultsError, match="not valid JSON"):
        results.load(tmp_path)
    # A manifest of another configuration: its config hash does not match.
    other = spec(seed=1)
    execute(other, tmp_path)
    other_manifest = (tmp_path / other.path / "manifest.json").read_text()
    (run_dir / "manifest.json").write_text(other_manifest)
    with pytest.raises(ResultsError, match=r"config\.json.*does not match"):
        results.load(tmp_path)


def test_compact_packs_finished_histories_that_read_back_the_same(tmp_path: Path) -> None:
    """`surprise-lib compact` gzips a finished run's history.csv: the table, the
    hash check and the runner's skip are unchanged, packing is idempotent and
    byte-stable, an unfinished run keeps its plain file, and a packed file that
    is damaged is named."""
    import gzip

    from surprise_lib.cli import main

    s, unfinished = spec(), spec(seed=1)
    execute(s, tmp_path)
    execute(unfinished, tmp_path)
    before = results.load(tmp_path)
    manifest = json.loads((tmp_path / unfinished.path / "manifest.json").read_text())
    (tmp_path / unfinished.path / "manifest.json").write_text(
        json.dumps({**manifest, "status": "interrupted"})
    )
    assert main(["compact", str(tmp_path)]) == 0
    run_dir = tmp_path / s.path
    assert not (run_dir / "history.csv").exists()
    packed = (run_dir / "history.csv.gz").read_bytes()
    assert (tmp_path / unfinished.path / "history.csv").exists()  # not finished: kept
    after = results.load(tmp_path)
    pd.testing.assert_frame_equal(after, before[before.seed == s.config.seed])
    assert results.compact(tmp_path) == []  # nothing left to pack
    assert execute(s, tmp_path).status == "skipped"  # the runner still knows it is done
    (run_dir / "history.csv.gz").write_bytes(gzip.compress(b"epoch\n0\n", mtime=0))
    with pytest.raises(ResultsError, match=r"history\.csv\.gz.*hash"):
        results.load(tmp_path)
    (run_dir / "history.csv.gz").write_bytes(packed[:20])
    with pytest.raises(ResultsError, match=r"history\.csv\.gz.*not a readable gzip"):
        results.load(tmp_path)
    (run_dir / "history.csv.gz").write_bytes(packed)
    results.load(tmp_path)


def test_checkpoint_of_another_config_is_refused(tmp_path: Path) -> None:
    s = spec()
    run_dir = tmp_path / s.path
    stopped = RunSpec(TeachingConfig(**{**s.config.to_dict(), "eta0_student": 0.2}), "tiny")
    # Put another configuration's checkpoint in this run's folder.
    execute(RunSpec(stopped.config, "other"), tmp_path, RunOptions(checkpoint_every=1))
    from surprise_lib.experiments.executor import CHECKPOINT, save_checkpoint

    run_dir.mkdir(parents=True)
    save_checkpoint(run_dir / CHECKPOINT, [stopped], BatchLoop([stopped.config]))
    outcome = execute(s, tmp_path)
    assert outcome.status == "failed"
    assert "another configuration" in outcome.message and "restart" in outcome.message
    (run_dir / "checkpoint.pt").write_bytes(b"\x00garbage")
    assert "cannot be read" in execute(s, tmp_path).message
    assert execute(s, tmp_path, RunOptions(restart=True)).status == "done"
    # restart discards only what another configuration left: this run is kept.
    assert execute(s, tmp_path, RunOptions(restart=True)).status == "skipped"


def test_a_folder_of_another_configuration_is_refused(tmp_path: Path) -> None:
    s = spec()
    execute(s, tmp_path)
    changed = RunSpec(TeachingConfig(**{**s.config.to_dict(), "eta0_student": 0.2}), "tiny")
    outcome = execute(changed, tmp_path)
    assert outcome.status == "failed" and "another configuration" in outcome.message


def test_a_failing_run_is_recorded_and_the_others_finish(tmp_path: Path, monkeypatch) -> None:
    original = BatchLoop.epoch

    def epoch(self):
        if self.configs[0].seed == 1 and self.epochs_done == 2:
            raise RuntimeError("injected failure")
        return original(self)

    monkeypatch.setattr(BatchLoop, "epoch", epoch)
    specs = [spec(0), spec(1), spec(2)]
    outcomes = {o.path: o.status for o in run_all(specs, tmp_path)}
    assert sorted(outcomes.values()) == ["done", "done", "failed"]
    manifest = results.read_manifest(tmp_path / specs[1].path)
    assert manifest["status"] == "failed" and "injected failure" in manifest["error"]
    table = results.load(tmp_path)
    assert sorted(table.seed.unique()) == [0, 2]
    assert {"experiment", "method", "seed", "variant", "run"} <= set(table.columns)


def test_sweep_exit_status_and_status_table(tmp_path: Path, capsys) -> None:
    sweep_file = tmp_path / "tiny.toml"
    sweep_file.write_text(
        'name = "tiny"\nexperiments = ["cartpole"]\nmethods = ["ours"]\nseeds = [0]\n'
        "base = { epochs = 2, batch_size = 100 }\n"
        '[[variants]]\nlabel = "track-1.8"\nchanges = { student_env_kwargs = { x_limit = 1.8 } }\n'
    )
    out = tmp_path / "out"
    assert main(["sweep", str(sweep_file), "--out", str(out), "--workers", "1"]) == 0
    config = results.read_config(out / "cartpole/ours/track-1.8/seed0")
    assert config.student_env_kwargs == {"x_limit": 1.8}
    assert main(["status", str(out)]) == 0
    assert "cartpole/ours/track-1.8/seed0" in capsys.readouterr().out
    assert main(["status", str(out), "--only", "done", "--match", "cartpole/*/track-1.8/*"]) == 0
    listed = capsys.readouterr().out
    assert "cartpole/ours/track-1.8/seed0" in listed and "(shown:" not in listed
    assert main(["status", str(out), "--only", "running", "failed"]) == 0
    assert "no run matches" in (listed := capsys.readouterr().out) and "(shown: 0 of 1" in listed
    assert main(["status", str(out), "--match", "mountaincar/*"]) == 0
    assert "no run matches" in capsys.readouterr().out
    with pytest.raises(SystemExit) as refused:
        main(["status", str(out), "--only", "finished"])
    assert refused.value.code == 2
    err = capsys.readouterr().err
    assert "finished" in err and all(s in err for s in SHOWN_STATUSES)
    assert "tiny" in (out / "logs" / "tiny.log").read_text()
    assert main(["sweep", str(sweep_file), "--out", str(out), "--dry-run"]) == 0
    listed = capsys.readouterr().out
    assert re.search(r"cartpole/ours/track-1\.8/seed0 +done", listed)
    assert "1 runs, 1 done; 0 to run" in listed
    assert main(["sweep", str(sweep_file), "--out", str(tmp_path / "new"), "--dry-run"]) == 0
    assert "1 runs, 0 done; 1 to run" in capsys.readouterr().out
    assert main(["sweep", str(sweep_file), "--workers", "0", "--dry-run"]) == 2
    assert "--workers must be at least 1, got 0" in capsys.readouterr().err
    assert main(["sweep", "fig1", "--experiments", "cartpole", "--dry-run"]) == 0
    assert "40 runs" in capsys.readouterr().out
    assert main(["sweep", "fig1", "--experiments", "cartpol", "--dry-run"]) == 2
    assert "cartpol" in capsys.readouterr().err


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_ray_backend_gives_the_local_histories(tmp_path: Path) -> None:
    """Two tiny runs on a local Ray of 2 CPUs equal the same runs done locally,
    with the files written by the tasks and, with gather, by the driver."""
    pytest.importorskip("ray")
    specs = [spec(0, experiment="cartpole-xlimit"), spec(1, experiment="cartpole-xlimit")]
    run_all(specs, tmp_path / "local")
    run_all(specs, tmp_path / "ray", backend="ray", workers=2)
    for s in specs:
        pd.testing.assert_frame_equal(
            history(tmp_path / "local" / s.path), history(tmp_path / "ray" / s.path)
        )


# ---------------------------------------------------------------------- the command line
def _every_field(cls, prefix=""):
    import dataclasses
    import typing

    from surprise_lib.core.settings import Settings

    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        hint = hints[f.name]
        if isinstance(hint, type) and issubclass(hint, Settings):
            yield from _every_field(hint, f"{prefix}{f.name}.")
        else:
            yield f"{prefix}{f.name}".replace("_", "-")


def test_a_local_ray_starts_quietly_and_writes_nothing_to_home(tmp_path: Path) -> None:
    """On a fresh HOME Ray would write ~/.ray/auth_token and print a line naming
    it; the local Ray the backend starts has its token in the environment."""
    code = (
        "import ray\n"
        "from surprise_lib.experiments.backends import init_local_ray\n"
        "init_local_ray(1)\n"
        "assert ray.get(ray.remote(lambda: 7).remote()) == 7\n"
        "ray.shutdown()\n"
    )
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_AUTH")}
    env.update(HOME=str(tmp_path), RAY_LOGGER_LEVEL="warning")
    done = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr
    assert "auth_token" not in done.stderr + done.stdout, done.stderr
    assert not (tmp_path / ".ray").exists()


def test_help_lists_every_configuration_field(capsys) -> None:
    os.environ["COLUMNS"] = "200"
    with pytest.raises(SystemExit) as exit_info:
        main(["run", "--help"])
    assert exit_info.value.code == 0
    text = capsys.readouterr().out
    flags = set(re.findall(r"--([a-z0-9.-]+)", text))
    missing = [name for name in _every_field(TeachingConfig) if name not in flags]
    assert not missing, missing


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--experiment", "moutaincar"], "moutaincar"),
        (["--eta0-student", "-0.1"], "eta0_student"),
        (["--eta0-teacher", "nan"], "eta0_teacher"),
        (["--experiment", "cartpole", "--student-env-kwargs", "power", "2"], "power"),
        (["--experiment", "cartpole", "--student-env-kwargs", "x_limit", "-1"], "x_limit"),
        (["--teacher.trpo.max-kl", "0"], "max_kl"),
    ],
)
def test_bad_values_exit_with_a_message_naming_them(args, needle, tmp_path, capsys) -> None:
    code = None
    try:
        code = main(["run", *args, "--out", str(tmp_path)])
    except SystemExit as exit_info:  # tyro rejects what it cannot parse
        code = exit_info.code
    assert code == 2
    captured = capsys.readouterr()
    assert needle in captured.err + captured.out
    assert not any(tmp_path.iterdir())


def test_named_sweeps_expand_and_share_folders() -> None:
    fig2 = {s.path: s for s in load_sweep("fig2").runs()}
    fidelity = {s.path: s for s in load_sweep("model-fidelity").runs()}
    shared = set(fig2) & set(fidelity)
    assert len(shared) == 20  # mountaincar-power x ours, surprise x 10 seeds
    for path in shared:
        assert fig2[path].config == fidelity[path].config
    assert len(fidelity) == 60
    code_fit = [s.config.dynamics for s in fidelity.values() if s.variant == "authors-fit"]
    assert len(code_fit) == 20
    assert all(
        d.fresh_optimizer and (d.steps_per_fit, d.minibatch_size) == (30, 64) for d in code_fit
    )
    assert all(not d.predict_delta and not d.standardise for d in code_fit)
    assert len(load_sweep("fig1").runs()) == 2 * 4 * 10 + 4 * 5
    reward = load_sweep("halfcheetah-reward").runs()
    vime = [s for s in reward if s.config.teacher_env_kwargs.get("forward_only")]
    assert len(reward) == 40 and len(vime) == 20
    assert all(s.config.student_env_kwargs == s.config.teacher_env_kwargs for s in vime)
    assert {s.path for s in reward} - {s.path for s in vime} <= {
        s.path for s in load_sweep("fig1").runs()
    }
    grid = load_sweep("eta-grid").runs()
    assert len(grid) == 2 * 25 * 3
    for experiment in ETA_GRID_EXPERIMENTS:
        paper = PAPER_SETTINGS[EXPERIMENTS[experiment].env_id]
        cells = {
            (s.config.eta0_teacher, s.config.eta0_student)
            for s in grid
            if s.config.experiment == experiment
        }
        assert len(cells) == 25 and (paper.eta0_teacher, paper.eta0_student) in cells
        assert (0.0, 0.0) in cells and (10 * paper.eta0_teacher, 10 * paper.eta0_student) in cells
    # No two named sweeps put different configurations in one folder.
    by_path: dict[Path, TeachingConfig] = {}
    for name in SWEEPS:
        for spec in load_sweep(name).runs():
            assert by_path.setdefault(spec.path, spec.config) == spec.config, (name, spec.path)
    with pytest.raises(ValueError, match="sweep must be one of"):
        load_sweep("fig9")
    with pytest.raises(ValueError, match="experiment"):
        Sweep("bad", ("moutaincar",), ("ours",)).runs()


def test_the_authors_baseline_plans_train_each_method_their_way() -> None:
    cartpole = load_sweep("plans/authors-baselines-cartpole.toml").runs()
    assert {(s.config.method, s.variant) for s in cartpole} == {
        ("trpo", "authors"),
        ("ppo", "authors"),
    }
    assert len(cartpole) == 40
    for spec in cartpole:
        t = spec.config.teacher
        assert (spec.config.epochs, t.gamma) == (500, 0.95)
        assert t.center_advantages == (spec.config.method == "ppo")
    mountaincar = load_sweep("plans/authors-baselines-mountaincar.toml").runs()
    assert len(mountaincar) == 20
    assert all(
        not s.config.teacher.center_advantages and s.config.teacher.gamma == 0.99
        for s in mountaincar
    )


def test_a_variant_limited_to_methods_and_its_bad_forms() -> None:
    data = {
        "name": "v",
        "experiments": ["cartpole"],
        "methods": ["trpo", "ppo"],
        "seeds": [0],
        "variants": [
            {"label": "x", "methods": ["trpo"], "changes": {"teacher.gamma": 0.9}},
            {"label": "x", "methods": ["ppo"], "changes": {"teacher.gamma": 0.8}},
        ],
    }
    runs = sweep_from_dict(data).runs()
    assert {(s.config.method, s.config.teacher.gamma) for s in runs} == {
        ("trpo", 0.9),
        ("ppo", 0.8),
    }
    same = {**data, "variants": [{"label": "x"}, {"label": "x", "methods": ["ppo"]}]}
    with pytest.raises(ValueError, match="label 'x' is given twice"):
        sweep_from_dict(same)
    with pytest.raises(ValueError, match="method"):
        sweep_from_dict({**data, "variants": [{"label": "x", "methods": ["trop"]}]})
    with pytest.raises(ValueError, match="methods must be a list"):
        sweep_from_dict({**data, "variants": [{"label": "x", "methods": "trpo"}]})


def test_cost_estimate_follows_the_measured_speeds() -> None:
    """A run's estimate is its Teacher steps over the speed measured for its task
    and method; a given speed of this machine's runs wins over the table."""

    def config(experiment: str, method: str = "ours", **changes) -> TeachingConfig:
        base = {"experiment": experiment, "method": method, "epochs": 10, "batch_size": 500}
        return TeachingConfig.from_dict(nest({**base, **changes}))

    plain = config("cartpole-xlimit")
    table = MEASURED_STEPS_PER_SECOND
    assert estimate_seconds(plain) == pytest.approx(10 * 500 / table[(plain.env_id, "ours")])
    surprise = config("cartpole", "surprise")
    assert estimate_seconds(surprise) == pytest.approx(5000 / table[(plain.env_id, "surprise")])
    trpo, ppo = config("cartpole", "trpo"), config("cartpole", "ppo")
    assert estimate_seconds(trpo) < estimate_seconds(ppo)  # the methods' own speeds
    mine = {speed_key(plain): (250.0, 3)}
    assert estimate_seconds(plain, mine) == pytest.approx(20.0)
    assert estimate_seconds(surprise, mine) == estimate_seconds(surprise)


def test_the_speed_table_is_the_committed_runs_median() -> None:
    """Every entry measured on the reference machine is the median speed of the
    committed runs of its kind there, to 50 steps a second; the table covers
    every method on every task on the default path."""
    measured = measured_speeds(REPO / "results", cpu=REFERENCE_CPU)
    assert len(measured) >= 10
    for key, (speed, runs) in measured.items():
        assert runs >= 5 and MEASURED_STEPS_PER_SECOND[key] == 50 * round(speed / 50), key
    envs = {EXPERIMENTS[e].env_id for e in EXPERIMENTS}
    assert {(e, m) for e in envs for m in METHODS} <= set(MEASURED_STEPS_PER_SECOND)


def test_measured_speeds_come_from_finished_runs_on_one_cpu(tmp_path: Path, capsys) -> None:
    """The dry run prefers the speed of this machine's finished runs of the same
    kind, and says which estimates used it; unreadable folders are left out."""
    out = tmp_path / "out"
    first = spec(0, "cartpole", epochs=2, batch_size=100)
    assert execute(first, out).status == "done"
    manifest = results.read_manifest(out / first.path)
    (out / "junk" / "seed0").mkdir(parents=True)
    (out / "junk" / "seed0" / "manifest.json").write_text("{not json")
    speeds = measured_speeds(out)
    assert list(speeds) == [speed_key(first.config)]
    speed, runs = speeds[speed_key(first.config)]
    assert runs == 1 and speed == pytest.approx(200 / manifest["wall_time_s"])
    assert measured_speeds(out, cpu="no such cpu") == {} == measured_speeds(tmp_path / "none")
    # A run trained in a batch: its wall time is the batch's, not a run alone's.
    # It counts towards the batch share instead: its wall time over the batch's size.
    from surprise_lib.experiments.costs import measured_batch_shares

    batched = spec(2, "cartpole", epochs=2, batch_size=100)
    assert execute(batched, out).status == "done"
    path = out / batched.path / "manifest.json"
    made = json.loads(path.read_text())
    members = {"name": "b", "members": ["a", "b", "c", "d"]}
    path.write_text(json.dumps({**made, "batch": members}))
    assert measured_speeds(out)[speed_key(first.config)][1] == 1
    share, runs = measured_batch_shares(out)[speed_key(first.config)]
    alone = 200 / manifest["wall_time_s"]
    assert runs == 1 and share == pytest.approx(alone / (4 * 200 / made["wall_time_s"]))
    sweep_file = tmp_path / "two.toml"
    sweep_file.write_text(
        'name = "two"\nexperiments = ["cartpole"]\nmethods = ["ours", "trpo"]\n'
        "seeds = [1]\nbase = { epochs = 2, batch_size = 100 }\n"
    )
    assert main(["sweep", str(sweep_file), "--out", str(out), "--dry-run"]) == 0
    listed = capsys.readouterr().out
    assert re.search(r"cartpole/ours/default/seed1 +[0-9.]+ min\*", listed)
    assert re.search(r"cartpole/trpo/default/seed1 +[0-9.]+ min\n", listed)
    assert "* 1 of 2 estimates from the speed of 1 finished runs" in listed
    args = ["sweep", str(sweep_file), "--out", str(out), "--dry-run", "--members", "4"]
    assert main(args) == 0
    assert "(1 of 2 at shares measured on this CPU)" in capsys.readouterr().out


def test_status_choices_are_the_shown_statuses() -> None:
    """``status --only`` offers exactly the statuses the table can show."""
    assert typing.get_args(ShownStatus) == SHOWN_STATUSES


def test_folders_without_a_manifest_are_reported(tmp_path: Path, capsys) -> None:
    """A run killed before its first manifest (config and lock only) or one whose
    manifest was deleted shows as unreadable with the reason, and load skips it
    with one warning that names it."""
    done = spec(seed=0)
    assert execute(done, tmp_path).status == "done"
    killed = tmp_path / "mountaincar-power/ours/tiny/seed1"
    killed.mkdir(parents=True)
    (killed / "config.json").write_text(spec(seed=1).config.to_json())
    (killed / "run.lock").write_text("123\n")
    assert main(["status", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert re.search(r"mountaincar-power/ours/tiny/seed1 +unreadable", out)
    assert "no manifest.json (holds config.json, run.lock)" in out
    assert "1 done, 1 unreadable" in out
    with pytest.warns(UserWarning, match=r"skipped 1 run folder.*ours/tiny/seed1"):
        table = results.load(tmp_path)
    assert set(table.seed) == {0}
    (tmp_path / done.path / "manifest.json").unlink()
    with pytest.warns(UserWarning, match="skipped 2 run folder"):
        with pytest.raises(ResultsError, match="no finished runs"):
            results.load(tmp_path)


def test_results_of_the_first_format_load_under_the_new_names(tmp_path: Path) -> None:
    """A committed run of format 1, whose settings had their old names
    (dynamics.batch_size, the value fit's and cloning's epochs), reads as the
    configuration it was, is recognised as finished by its sweep, and loads."""
    import shutil

    committed = REPO / "results/mountaincar-power/ours/authors-fit/seed0"
    manifest = json.loads((committed / "manifest.json").read_text())
    old = json.loads((committed / "config.json").read_text())
    assert manifest["format"] == "surprise_lib.run/1" and "batch_size" in old["dynamics"]
    config = results.read_config(committed)
    assert config.dynamics.minibatch_size == old["dynamics"]["batch_size"] == 64
    assert config.teacher.value.passes == old["teacher"]["value"]["epochs"]
    assert config.student.passes == old["student"]["epochs"]
    (found,) = [
        s
        for s in SWEEPS["model-fidelity"].runs()
        if s.path == Path(committed.relative_to(REPO / "results"))
    ]
    assert runner.inspect(found, committed).kind == "done"
    copy = tmp_path / found.path
    shutil.copytree(committed, copy)
    table = results.load(tmp_path)
    assert table.run.unique().tolist() == [found.path.as_posix()]
    assert results.read_manifest(copy)["changes"]["dynamics"]["minibatch_size"] == 64


def test_the_eta_grid_as_a_sweep_file_is_the_named_one() -> None:
    """The committed TOML file, and the same data as JSON, give the named sweep."""
    import tomllib

    path = REPO / "sweeps" / "eta-grid.toml"
    assert load_sweep(str(path)) == SWEEPS["eta-grid"]
    data = tomllib.loads(path.read_text())
    assert sweep_from_dict(json.loads(json.dumps(data))) == SWEEPS["eta-grid"]
    assert set(data["variants_by_experiment"]) == set(ETA_GRID_EXPERIMENTS)
    with pytest.raises(ValueError, match="variants_by_experiment must be a table"):
        sweep_from_dict({**data, "variants_by_experiment": [1]})


def test_a_resumed_run_says_from_which_epoch(tmp_path: Path, monkeypatch, capsys) -> None:
    s = spec(seed=4)
    monkeypatch.setattr(lifetime, "_PROCESS", lifetime._Process())
    epoch = BatchLoop.epoch

    def stop_after_two(loop):
        row = epoch(loop)
        if loop.epochs_done == 2:
            lifetime._PROCESS.stop.set()
        return row

    with monkeypatch.context() as m:
        m.setattr(BatchLoop, "epoch", stop_after_two)
        assert execute(s, tmp_path).status == "interrupted"
    monkeypatch.setattr(lifetime, "_PROCESS", lifetime._Process())
    capsys.readouterr()
    outcome = execute(s, tmp_path)
    assert (outcome.status, outcome.message) == ("done", "resumed from its epoch-2 checkpoint")
    assert f"resuming {s.path} from its epoch-2 checkpoint" in capsys.readouterr().err


def test_every_named_sweep_is_documented() -> None:
    """The README, the appendix's table and ``sweep --help`` name every named sweep."""
    import surprise_lib.cli

    root = Path(__file__).resolve().parents[1]
    readme = " ".join((root / "README.md").read_text().split())
    appendix = (root / "book" / "reproducing.md").read_text()
    helptext = " ".join(surprise_lib.cli.SweepCommand.__doc__.split())
    for name in SWEEPS:
        assert name in readme and f"| `{name}` |" in appendix and name in helptext, name


def test_a_closed_pipe_ends_quietly(tmp_path: Path) -> None:
    """`surprise-lib status | head` must not end in a traceback when head leaves."""
    read, write = os.pipe()
    os.close(read)
    done = subprocess.run(
        [sys.executable, "-m", "surprise_lib", "status", str(tmp_path)],
        stdout=write,
        stderr=subprocess.PIPE,
        text=True,
    )
    os.close(write)
    assert done.returncode == 1 and done.stderr == "", done.stderr


def test_load_only_the_named_run_folders(tmp_path: Path) -> None:
    """A figure reads its sweep's runs: ``only`` leaves later seeds out."""
    specs = [spec(seed=0), spec(seed=1)]
    run_all(specs, tmp_path)
    figure = Sweep("figure", ("mountaincar-power",), ("ours",), (0,), variants=(Variant("tiny"),))
    assert figure.paths() == {specs[0].path.as_posix()}
    table = results.load(tmp_path, only=figure.paths())
    assert set(table.seed) == {0}
    assert set(results.load(tmp_path).seed) == {0, 1}
