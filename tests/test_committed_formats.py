"""Old results keep their meaning: one committed run of every kind still loads.

The committed runs were made by many code versions: manifests of format 1
(settings under their old names) and format 2, the single-run loop, batches
made before and after the fix of a3ddf04, the retired ``fast`` loops of the
eta grid, and the one engine. This test picks one finished run of each
(format, commit, how it trained) and reads it with today's code, so that a
change that silently stops an old kind of run from loading fails here, naming
it, rather than dropping that run from the claims.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from surprise_lib.experiments import results

RESULTS = Path(__file__).resolve().parents[1] / "results"


def _kind(manifest: dict, config: dict) -> tuple:
    how = "engine" if "engine" in manifest else "batched" if "batch" in manifest else "alone"
    fast = "fast loops" if json.dumps(config).count('"fast": true') else ""
    return manifest.get("format"), manifest.get("git_commit"), how, fast


def _one_run_of_each_kind() -> dict[tuple, Path]:
    kinds: dict[tuple, Path] = {}
    for path in sorted(RESULTS.glob("**/manifest.json")):
        manifest = json.loads(path.read_text())
        if manifest.get("status") != "done":
            continue
        config = json.loads((path.parent / "config.json").read_text())
        kinds.setdefault(_kind(manifest, config), path.parent)
    return kinds


KINDS = _one_run_of_each_kind()


def test_the_committed_runs_span_several_kinds() -> None:
    """The sample is not vacuous: old formats, both loops and the fast grid are in it."""
    formats = {k[0] for k in KINDS}
    hows = {k[2] for k in KINDS}
    assert {"surprise_lib.run/1", "surprise_lib.run/2"} <= formats, formats
    assert {"alone", "batched"} <= hows, hows
    assert any(k[3] for k in KINDS), "no run of the retired fast loops found"


@pytest.mark.parametrize("kind", sorted(KINDS, key=str), ids=lambda k: "-".join(map(str, k)))
def test_one_run_of_each_kind_loads(kind: tuple) -> None:
    run_dir = KINDS[kind]
    manifest, config, history = results.read_run(run_dir)
    assert len(history) == manifest["epochs_done"] == config.epochs
    assert history["teacher_return"].notna().any()
    table = results.load(RESULTS, only=[str(run_dir.relative_to(RESULTS))])
    assert len(table) == len(history)
