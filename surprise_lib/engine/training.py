"""The one epoch loop: advance a run (or a batch of runs) to its last epoch.

:func:`train` drives a :class:`~surprise_lib.engine.loop.BatchLoop` (or any loop
with ``epoch()`` and ``epochs_done``) with one progress bar and calls
``on_epoch(loop)`` after every epoch; :func:`surprise_lib.engine.teaching.run`,
:func:`surprise_lib.engine.teaching.run_batch`, the runner (which checkpoints from
``on_epoch``) and chapter 11's live control all train through it.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from tqdm.auto import tqdm


def _returns(rows: dict | list[dict], column: str) -> float:
    values = [r.get(column, np.nan) for r in (rows if isinstance(rows, list) else [rows])]
    values = [v for v in values if v == v]
    return float(np.mean(values)) if values else float("nan")


def train(
    loop: Any,
    epochs: int,
    *,
    on_epoch: Callable[[Any], None] | None = None,
    progress: bool = False,
    desc: str = "",
) -> None:
    """Run ``loop.epoch()`` until ``loop.epochs_done == epochs``; after each epoch
    call ``on_epoch(loop)`` (which may raise to stop). ``progress`` shows a tqdm
    bar (notebook or terminal) with the epoch's mean Teacher and Student returns."""
    with tqdm(
        total=epochs, initial=loop.epochs_done, desc=desc, disable=not progress, leave=False
    ) as bar:
        while loop.epochs_done < epochs:
            rows = loop.epoch()
            bar.update()
            bar.set_postfix(
                T=f"{_returns(rows, 'teacher_return'):.1f}",
                S=f"{_returns(rows, 'student_return'):.1f}",
            )
            if on_epoch is not None:
                on_epoch(loop)
