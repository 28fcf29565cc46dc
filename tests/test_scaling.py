"""What chapter 12 relies on: the process pool and Ray (with gather) give the
histories of one process, the gathered files are the files on disk, and a
sweep sent again is skipped.

Every run here is tiny (a few epochs of a few hundred steps)."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest

from surprise_lib import results
from surprise_lib.runner import RunOptions, run_all
from surprise_lib.sweeps import Sweep, Variant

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
        assert "checkpoint.pt" not in outcome.files
        for name, data in outcome.files.items():
            assert (tmp_path / "ray" / outcome.path / name).read_bytes() == data
    again = run_all(specs, tmp_path / "ray")
    assert [o.status for o in again] == ["skipped", "skipped"]
