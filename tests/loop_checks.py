"""Checks on the Teacher-Student loop shared by several test modules."""

from __future__ import annotations

import io

import pandas as pd
import torch

from surprise_lib.teaching import TeachingConfig, TeachingLoop


def assert_resumes_exactly(cfg: TeachingConfig, split: int) -> None:
    """``cfg.epochs`` epochs straight equal ``split`` epochs, a state_dict round
    trip through torch.save / torch.load(weights_only=True) into a fresh loop,
    and the rest. One loop at a time: the Monte-Carlo KL draws from torch's
    global generator."""
    straight = TeachingLoop(cfg)
    for _ in range(cfg.epochs):
        straight.epoch()
    first = TeachingLoop(cfg)
    for _ in range(split):
        first.epoch()
    buffer = io.BytesIO()
    torch.save(first.state_dict(), buffer)
    buffer.seek(0)
    resumed = TeachingLoop(cfg)
    resumed.load_state_dict(torch.load(buffer, weights_only=True))
    for _ in range(cfg.epochs - split):
        resumed.epoch()
    pd.testing.assert_frame_equal(
        straight.history().drop(columns="wall_time_s"),
        resumed.history().drop(columns="wall_time_s"),
    )
