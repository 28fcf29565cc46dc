"""What chapter 12 relies on: the process pool and Ray (with gather) give the
histories of one process, the gathered files are the files on disk, and a
sweep sent again is skipped.

Every run here is tiny (a few epochs of a few hundred steps)."""

from __future__ import annotations

import contextlib
from dataclasses import replace
from pathlib import Path

import pandas as pd
import pytest

from surprise_lib.engine.loop import BatchLoop
from surprise_lib.experiments import backends, lifetime, results, runner
from surprise_lib.experiments.runner import RunOptions, run_all
from surprise_lib.experiments.sweeps import Sweep, Variant

TINY = Sweep(
    "tiny",
    experiments=("mountaincar-power",),
    methods=("ours",),
    seeds=(0, 1),
    variants=(Variant("tiny", {"epochs": 3, "batch_size": 200}),),
)


def histories(root: Path) -> pd.DataFrame:
    table = results.load(root).sort_values(["run", "epoch"], ignore_index=True)
    return table.drop(columns="wall_time_s")


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_pool_and_gathering_ray_give_one_process_histories(tmp_path: Path) -> None:
    pytest.importorskip("ray")
    specs = TINY.runs()
    run_all(specs, tmp_path / "one")
    pool = run_all(specs, tmp_path / "pool", workers=2)
    gathered = run_all(
        specs, tmp_path / "ray", backend="ray", workers=2, options=RunOptions(gather=True)
    )
    assert {o.status for o in pool + gathered} == {"done"}
    reference = histories(tmp_path / "one")
    assert len(reference) == 2 * 3
    for other in ("pool", "ray"):
        pd.testing.assert_frame_equal(reference, histories(tmp_path / other))
    for outcome in gathered:
        assert {"config.json", "history.csv", "manifest.json"} <= set(outcome.files)
        assert "checkpoint.pt" not in outcome.files  # a finished run keeps none
        for name, data in outcome.files.items():
            assert (tmp_path / "ray" / outcome.path / name).read_bytes() == data
    again = run_all(specs, tmp_path / "ray")
    assert [o.status for o in again] == ["skipped", "skipped"]


# ------------------------------------------------- a cluster without a shared disk
class RemoteNodes:
    """Stands in for ``backends.ray_tasks`` on a cluster whose nodes do not
    share the driver's disk: every task runs on a fresh, empty folder, gets
    what the driver sends (``runner.sent_files``) and returns its files."""

    def __init__(self, root: Path, during=None) -> None:
        self.root, self.during, self.sent = root, during, []

    def __call__(self, execute, pending, out, options, workers, address, sent_files):
        for spec, _ in pending:
            self.sent.append(str(spec.path))
            node = self.root / f"node{len(self.sent)}"
            files = sent_files(spec, out, options)
            if self.during is not None:
                self.during(spec)
            yield spec, execute(spec, node, options, files), None


def _interrupt_after_one_epoch(monkeypatch) -> None:
    monkeypatch.setattr(lifetime, "_PROCESS", lifetime._Process())

    @contextlib.contextmanager
    def stop_at_once():
        lifetime._PROCESS.stop.set()  # as if SIGTERM arrived during the first epoch
        yield

    monkeypatch.setattr(lifetime, "catch_signals", stop_at_once)


def test_gather_resumes_on_another_node_and_skips_what_the_driver_has(
    tmp_path: Path, monkeypatch
) -> None:
    """Without a shared disk, an interrupted run's checkpoint travels to the node
    that resumes it, the resumed history equals an uninterrupted one, the
    driver's stale checkpoint goes, and runs the driver holds are not sent again."""
    spec = TINY.runs()[0]
    driver = tmp_path / "driver"
    run_all([spec], tmp_path / "straight")
    with monkeypatch.context() as m:
        _interrupt_after_one_epoch(m)
        assert runner.execute(spec, driver).status == "interrupted"
    assert (driver / spec.path / "checkpoint.pt").exists()
    nodes = RemoteNodes(tmp_path / "nodes")
    monkeypatch.setattr(backends, "ray_tasks", nodes)
    epochs = []
    epoch = BatchLoop.epoch
    monkeypatch.setattr(BatchLoop, "epoch", lambda loop: epochs.append(1) or epoch(loop))
    gather = RunOptions(gather=True)
    outcomes = run_all([spec], driver, backend="ray", workers=2, options=gather)
    assert [o.status for o in outcomes] == ["done"]
    assert len(epochs) == 2  # resumed after epoch 1, not started afresh
    resumed = histories(driver)
    assert len(resumed) == 3
    pd.testing.assert_frame_equal(resumed, histories(tmp_path / "straight"))
    assert not (driver / spec.path / "checkpoint.pt").exists()
    again = run_all(TINY.runs(), driver, backend="ray", workers=2, options=gather)
    assert sorted(o.status for o in again) == ["done", "skipped"]
    assert nodes.sent == [str(spec.path), str(TINY.runs()[1].path)]


def test_gather_never_overwrites_another_configuration(tmp_path: Path, monkeypatch) -> None:
    """A driver folder of another configuration is refused before anything is
    sent, and files that come back to a folder that changed meanwhile are not
    written; the driver's folder keeps its run."""
    spec, other_spec = TINY.runs()[0], TINY.runs()[1]
    driver = tmp_path / "driver"
    changed = Variant("tiny", {"epochs": 3, "batch_size": 200, "eta0_student": 0.5})
    foreign = Sweep("other", ("mountaincar-power",), ("ours",), (0,), variants=(changed,))
    run_all(foreign.runs(), driver)
    before = (driver / spec.path / "history.csv").read_bytes()
    nodes = RemoteNodes(tmp_path / "nodes")
    monkeypatch.setattr(backends, "ray_tasks", nodes)
    gather = RunOptions(gather=True)
    (outcome,) = run_all([spec], driver, backend="ray", options=gather)
    assert outcome.status == "failed" and "another configuration" in outcome.message
    assert nodes.sent == []

    def meanwhile(sent_spec) -> None:  # another driver fills the folder during the run
        run_all(
            [replace(foreign.runs()[0], config=replace(foreign.runs()[0].config, seed=1))],
            driver,
        )

    late = RemoteNodes(tmp_path / "late", during=meanwhile)
    monkeypatch.setattr(backends, "ray_tasks", late)
    (outcome,) = run_all([other_spec], driver, backend="ray", options=gather)
    assert outcome.status == "failed" and outcome.message.startswith("files not written")
    assert results.read_config(driver / other_spec.path).eta0_student == 0.5
    assert (driver / spec.path / "history.csv").read_bytes() == before
