"""The Gaussian pieces a dynamics model is built from: its likelihood, the soft
bounds of its log-variance, the statistics that standardise its data, and the
float mode its fits run in."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import torch
import torch.nn.functional as F
from torch.distributions import Independent, Normal

__all__ = ["flush_denormals", "gaussian_nll", "mean_std", "soft_clamp"]

# A standard deviation below this is treated as "this column never varied":
# it is left unscaled rather than divided by almost zero.
_MIN_STD = 1e-6


def soft_clamp(
    x: torch.Tensor, low: torch.Tensor | float, high: torch.Tensor | float
) -> torch.Tensor:
    """Bend ``x`` smoothly into ``(low, high)``.

    Two softplus hinges (Chua et al. 2018): near the middle of the interval the
    map is close to the identity, near an edge it flattens, so the gradient
    never vanishes abruptly as it would with ``torch.clamp``.
    """
    x = high - F.softplus(high - x)
    return low + F.softplus(x - low)


def gaussian_nll(mean: torch.Tensor, log_var: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Negative log-likelihood of ``target`` under a diagonal Gaussian.

    Args:
        mean, log_var, target: (N, D) tensors (any leading batch shape works).

    Returns:
        (N,) tensor, ``-log N(target; mean, diag(exp(log_var)))`` in nats,
        i.e. ``0.5 * sum_j [(target_j - mean_j)^2 / var_j + log var_j + log 2 pi]``.
        This is half the paper's loss (its Mahalanobis term plus log-determinant)
        plus a constant, so both have the same minimiser.
    """
    normal = Normal(mean, torch.exp(0.5 * log_var), validate_args=False)
    return -Independent(normal, 1, validate_args=False).log_prob(target)


def mean_std(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Column means and standard deviations of ``x`` (N, D); a column that never
    varied gets a standard deviation of 1 (left unscaled)."""
    std, mean = torch.std_mean(x, dim=0, correction=0)
    std = torch.where(std < _MIN_STD, torch.ones_like(std), std)
    return mean, std


@contextmanager
def flush_denormals() -> Iterator[None]:
    """Treat subnormal floats as zero inside the block.

    Adam's moment estimates for a unit that stopped receiving gradient decay
    geometrically into the subnormal range, where CPU arithmetic is up to a
    hundred times slower; flushing them keeps every fit equally fast. The
    previous setting (probed, as torch has no getter) is restored afterwards.
    """
    was_on = bool((torch.tensor([1e-39]) * 1.0).item() == 0.0)
    torch.set_flush_denormal(True)
    try:
        yield
    finally:
        if not was_on:
            torch.set_flush_denormal(False)
