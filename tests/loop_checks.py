"""Checks on the Teacher-Student loop shared by several test modules."""

from __future__ import annotations

import io

import pandas as pd
import torch

from surprise_lib.engine.loop import BatchLoop
from surprise_lib.engine.teaching import TeachingConfig


def assert_resumes_exactly(cfg: TeachingConfig, split: int, ballast: bool = True) -> None:
    """``cfg.epochs`` epochs of a batch of one straight equal ``split`` epochs, a
    state_dict round trip through torch.save / torch.load(weights_only=True)
    into a fresh loop, and the rest."""
    straight = BatchLoop([cfg], ballast)
    for _ in range(cfg.epochs):
        straight.epoch()
    first = BatchLoop([cfg], ballast)
    for _ in range(split):
        first.epoch()
    buffer = io.BytesIO()
    torch.save(first.state_dict(), buffer)
    buffer.seek(0)
    resumed = BatchLoop([cfg], ballast)
    resumed.load_state_dict(torch.load(buffer, weights_only=True))
    for _ in range(cfg.epochs - split):
        resumed.epoch()
    pd.testing.assert_frame_equal(
        straight.histories()[0].drop(columns="wall_time_s"),
        resumed.histories()[0].drop(columns="wall_time_s"),
        check_exact=True,
    )
