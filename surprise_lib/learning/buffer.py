"""A bounded replay of transitions for the dynamics models: a ring buffer.

Rows are stored as preallocated tensors of model inputs (observation and
encoded action) and targets; once full, the oldest rows are overwritten.
"""

from __future__ import annotations

from typing import Any

import torch


class Replay:
    """The ``capacity`` most recent ``(input, target)`` rows.

    Args:
        capacity: rows kept.
        input_dim, target_dim: widths of an input row and a target row.
    """

    def __init__(self, capacity: int, input_dim: int, target_dim: int) -> None:
        self.capacity = capacity
        self._inputs = torch.zeros(capacity, input_dim)
        self._targets = torch.zeros(capacity, target_dim)
        self._pos = 0
        self.size = 0

    def add(self, inputs: torch.Tensor, targets: torch.Tensor) -> None:
        """Write rows, overwriting the oldest ones when full."""
        cap, n = self.capacity, len(inputs)
        if n >= cap:
            self._inputs[:] = inputs[-cap:]
            self._targets[:] = targets[-cap:]
            self._pos, self.size = 0, cap
            return
        idx = (self._pos + torch.arange(n)) % cap
        self._inputs[idx] = inputs
        self._targets[idx] = targets
        self._pos = (self._pos + n) % cap
        self.size = min(self.size + n, cap)

    @property
    def inputs(self) -> torch.Tensor:
        """The filled rows of inputs, (size, input_dim) (a view)."""
        return self._inputs[: self.size]

    @property
    def targets(self) -> torch.Tensor:
        """The filled rows of targets, (size, target_dim) (a view)."""
        return self._targets[: self.size]

    def state_dict(self) -> dict[str, Any]:
        """The filled part and the write position (tensors and ints only)."""
        return {
            "inputs": self.inputs.clone(),
            "targets": self.targets.clone(),
            "pos": self._pos,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        inputs, targets = state["inputs"], state["targets"]
        size = len(inputs)
        if size > self.capacity or inputs.shape[1:] != self._inputs.shape[1:]:
            raise ValueError(
                f"saved replay of shape {tuple(inputs.shape)} does not fit this one "
                f"(capacity {self.capacity}, input size {self._inputs.shape[1]})"
            )
        self._inputs.zero_()
        self._targets.zero_()
        self._inputs[:size] = inputs
        self._targets[:size] = targets
        self.size = size
        self._pos = int(state["pos"])
