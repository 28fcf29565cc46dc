"""Checks and conversions of the transitions a dynamics model reads.

Numpy arrays and tensors are both accepted; every function returns float32
tensors (one-hot rows for discrete actions) or raises ``ValueError`` naming
the argument, its shape or its bad values.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
import torch.nn.functional as F


def as_float_tensor(name: str, value: Any) -> torch.Tensor:
    try:
        if torch.is_tensor(value):
            return value.detach().to(torch.float32)
        return torch.as_tensor(np.asarray(value, dtype=np.float32))
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name} must be a numeric array, got {type(value).__name__}") from err


def check_finite(name: str, t: torch.Tensor) -> None:
    if not torch.isfinite(t).all():
        raise ValueError(f"{name} contains NaN or inf")


def observations(name: str, value: Any, obs_dim: int, n: int | None = None) -> torch.Tensor:
    """A non-empty, finite (N, obs_dim) batch; ``n`` (if given) is the expected N."""
    t = as_float_tensor(name, value)
    if t.ndim != 2 or t.shape[1] != obs_dim:
        raise ValueError(f"{name} must have shape (N, {obs_dim}), got {tuple(t.shape)}")
    if n is not None and len(t) != n:
        raise ValueError(f"{name} has {len(t)} rows but obs has {n}")
    if len(t) == 0:
        raise ValueError(f"empty batch: {name} has no rows")
    check_finite(name, t)
    return t


def one_hot_actions(act: Any, n_actions: int, n: int) -> torch.Tensor:
    """Integer action indices of shape (N,) or (N, 1) as (N, n_actions) one-hot rows."""
    a = torch.as_tensor(np.asarray(act) if not torch.is_tensor(act) else act)
    if a.ndim == 2 and a.shape[1] == 1:
        a = a[:, 0]
    if a.ndim != 1:
        raise ValueError(
            f"discrete act must hold integer indices of shape (N,) or (N, 1), got {tuple(a.shape)}"
        )
    if len(a) != n:
        raise ValueError(f"act has {len(a)} rows but obs has {n}")
    if a.is_floating_point():
        check_finite("act", a)
        if not torch.equal(a, a.round()):
            raise ValueError("discrete act must hold integer indices, got fractions")
    elif a.dtype == torch.bool or a.is_complex():
        raise ValueError(f"discrete act must hold integer indices, got dtype {a.dtype}")
    a = a.long()
    if ((a < 0) | (a >= n_actions)).any():
        raise ValueError(
            f"discrete act indices must lie in [0, {n_actions - 1}], "
            f"got values from {int(a.min())} to {int(a.max())}"
        )
    return F.one_hot(a, n_actions).float()


def box_actions(act: Any, act_dim: int, n: int) -> torch.Tensor:
    """Continuous actions as a finite (N, act_dim) tensor ((N,) allowed when act_dim is 1)."""
    a = as_float_tensor("act", act)
    if a.ndim == 1 and act_dim == 1:
        a = a[:, None]
    if a.ndim != 2 or a.shape[1] != act_dim:
        raise ValueError(f"act must have shape (N, {act_dim}), got {tuple(a.shape)}")
    if len(a) != n:
        raise ValueError(f"act has {len(a)} rows but obs has {n}")
    check_finite("act", a)
    return a
