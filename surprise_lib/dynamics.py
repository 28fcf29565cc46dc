"""Learned dynamics: a probabilistic network giving a Gaussian over the next observation.

Both agents of the paper keep such a model, fitted to their own transitions.
The model follows the probabilistic networks of Chua et al. (2018): an MLP
reads ``(obs, act)`` and outputs the mean and the log-variance of a diagonal
Gaussian over the next observation,

    P_phi(s' | s, a) = N(mu_phi(s, a), diag(sigma_phi(s, a)^2)),

trained by minimising the Gaussian negative log-likelihood (NLL) of observed
transitions. Three choices, each explained in chapter 2 and listed on the
Fidelity notes page, make that work across environments whose observations
differ by orders of magnitude:

- Inputs and targets are standardised with the mean and standard deviation of
  the replay, kept inside the model (buffers, saved with ``state_dict``).
- By default the network predicts the change ``s' - s`` rather than ``s'``:
  over one step the state barely moves, so the change is the informative part.
- The log-variance (in standardised target units) is bent smoothly into fixed
  bounds, so the predicted variance can neither collapse to zero nor explode.

``model(obs, act)`` returns a ``torch.distributions`` distribution in the
original observation units; ``model.fit(obs, act, next_obs)`` stores the
transitions in a bounded replay and takes a few Adam steps on the NLL.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from torch.distributions import Independent, Normal

__all__ = ["GaussianDynamics", "gaussian_nll", "soft_clamp"]

# A standard deviation below this is treated as "this column never varied":
# it is left unscaled rather than divided by almost zero.
_MIN_STD = 1e-6


@contextmanager
def _flush_denormals() -> Iterator[None]:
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


class GaussianDynamics(nn.Module):
    """Probabilistic dynamics model: a diagonal Gaussian over the next observation.

    Args:
        obs_dim: size of an observation vector.
        act_dim: size of an action vector; with ``discrete_actions=True``, the
            number of discrete actions (actions are then integer indices,
            one-hot encoded here).
        hidden_sizes: widths of the hidden ReLU layers. The paper's settings:
            (64, 64, 64) for classic control, (256, 256, 256) for HalfCheetah.
        discrete_actions: whether ``act`` holds integer action indices.
        predict_delta: predict the change ``next_obs - obs`` (default) rather than
            ``next_obs`` itself; the authors' code predicts ``next_obs``.
        log_var_bounds: ``(low, high)`` soft bounds on the log-variance, in
            standardised target units (so one pair suits every environment).
            The default ``(-10, 0.5)`` allows standard deviations from about
            0.007 to 1.3 times the spread of the targets in the replay.
        lr: Adam learning rate; the paper uses 1e-4 (typical range 1e-4 to 1e-3).
        steps_per_fit: Adam steps per call of :meth:`fit`; the paper uses 10
            (typical range 1 to a few hundred).
        batch_size: transitions per Adam step, drawn with replacement from the
            replay; the paper uses 256 (typical range 64 to 1024). While the
            replay holds no more than this, every step uses all of it.
        replay_capacity: the replay keeps this many most recent transitions; the
            paper uses 100,000.
        seed: seeds the weight initialisation and the minibatch draws. ``None``
            draws both from torch's global generator, so ``torch.manual_seed``
            before construction makes the model reproducible.

    Shapes: ``obs`` and ``next_obs`` are (N, obs_dim); ``act`` is (N, act_dim)
    (or (N,) when act_dim is 1) for continuous actions, (N,) or (N, 1) integer
    indices for discrete ones. Numpy arrays and tensors are both accepted.

    Saving: ``state_dict()`` holds the weights, the standardisation statistics
    and the bounds, plus (as extra state) the filled part of the replay, Adam's
    moments and the minibatch generator, so a model rebuilt with the same
    arguments and loaded with ``torch.load(..., weights_only=True)`` predicts
    and trains exactly as the saved one would have.
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        hidden_sizes: Sequence[int] = (64, 64, 64),
        *,
        discrete_actions: bool = False,
        predict_delta: bool = True,
        log_var_bounds: tuple[float, float] = (-10.0, 0.5),
        lr: float = 1e-4,
        steps_per_fit: int = 10,
        batch_size: int = 256,
        replay_capacity: int = 100_000,
        seed: int | None = None,
    ) -> None:
        super().__init__()
        _check_int("obs_dim", obs_dim)
        _check_int("act_dim", act_dim)
        hidden_sizes = tuple(hidden_sizes)
        if not hidden_sizes:
            raise ValueError("hidden_sizes must name at least one hidden layer, got ()")
        for width in hidden_sizes:
            _check_int("each hidden size", width)
        low, high = (float(b) for b in log_var_bounds)
        if not (math.isfinite(low) and math.isfinite(high) and low < high):
            raise ValueError(
                f"log_var_bounds must be finite with low < high, got {log_var_bounds!r}"
            )
        if not (isinstance(lr, int | float) and math.isfinite(lr) and lr >= 0):
            raise ValueError(f"lr must be a finite number >= 0, got {lr!r}")
        _check_int("steps_per_fit", steps_per_fit, minimum=0)
        _check_int("batch_size", batch_size)
        _check_int("replay_capacity", replay_capacity)
        if seed is not None:
            _check_int("seed", seed, minimum=0)

        self.obs_dim = obs_dim
        self.act_dim = act_dim
        self.hidden_sizes = hidden_sizes
        self.discrete_actions = bool(discrete_actions)
        self.predict_delta = bool(predict_delta)
        self.lr = float(lr)
        self.steps_per_fit = steps_per_fit
        self.batch_size = batch_size
        self.replay_capacity = replay_capacity
        in_dim = obs_dim + act_dim

        def build() -> None:
            layers: list[nn.Module] = []
            width_in = in_dim
            for width in hidden_sizes:
                layers += [nn.Linear(width_in, width), nn.ReLU()]
                width_in = width
            self.body = nn.Sequential(*layers)
            self.mean_head = nn.Linear(width_in, obs_dim)
            self.log_var_head = nn.Linear(width_in, obs_dim)

        if seed is None:
            build()
            seed = int(torch.randint(0, 2**62, (1,)).item())
        else:
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(seed)
                build()
        self._generator = torch.Generator().manual_seed(seed + 1)

        # Standardisation statistics (identity until the first fit) and bounds.
        self.register_buffer("log_var_low", torch.full((obs_dim,), low))
        self.register_buffer("log_var_high", torch.full((obs_dim,), high))
        self.register_buffer("input_mean", torch.zeros(in_dim))
        self.register_buffer("input_std", torch.ones(in_dim))
        self.register_buffer("target_mean", torch.zeros(obs_dim))
        self.register_buffer("target_std", torch.ones(obs_dim))

        # Replay: preallocated ring buffer of raw inputs (obs and encoded action)
        # and raw targets. Not buffers: `get_extra_state` saves the filled part.
        self._replay_inputs = torch.zeros(replay_capacity, in_dim)
        self._replay_targets = torch.zeros(replay_capacity, obs_dim)
        self._replay_pos = 0
        self._replay_size = 0

        self.optimizer = torch.optim.Adam(self.parameters(), lr=self.lr)

    # ------------------------------------------------------------------ prediction
    def forward(self, obs: Any, act: Any) -> Independent:
        """The predicted distribution of the next observation.

        Returns:
            ``Independent(Normal(mean, std), 1)`` with batch shape (N,) and event
            shape (obs_dim,), in the original observation units.
        """
        obs_t, act_t = self._check_inputs(obs, act)
        return self._distribution(obs_t, act_t)

    def nll(self, obs: Any, act: Any, next_obs: Any) -> torch.Tensor:
        """Per-transition negative log-likelihood ``-log P_phi(next_obs | obs, act)``, (N,).

        In nats, in the original observation units (this is the Teacher's surprise).
        """
        obs_t, act_t = self._check_inputs(obs, act)
        next_t = self._check_obs("next_obs", next_obs, len(obs_t))
        return -self._distribution(obs_t, act_t).log_prob(next_t)

    @property
    def replay_size(self) -> int:
        """Number of transitions currently held in the replay."""
        return self._replay_size

    def _heads(self, obs: torch.Tensor, act: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and bounded log-variance of the standardised target, each (N, obs_dim)."""
        x = (torch.cat([obs, act], dim=-1) - self.input_mean) / self.input_std
        h = self.body(x)
        log_var = soft_clamp(self.log_var_head(h), self.log_var_low, self.log_var_high)
        return self.mean_head(h), log_var

    def _distribution(self, obs: torch.Tensor, act: torch.Tensor) -> Independent:
        mean_std_units, log_var = self._heads(obs, act)
        mean = self.target_mean + self.target_std * mean_std_units
        if self.predict_delta:
            mean = mean + obs
        std = self.target_std * torch.exp(0.5 * log_var)
        return Independent(Normal(mean, std, validate_args=False), 1, validate_args=False)

    # ------------------------------------------------------------------ training
    def fit(self, obs: Any, act: Any, next_obs: Any, *, n_steps: int | None = None) -> list[float]:
        """Add transitions to the replay, then take Adam steps on the Gaussian NLL.

        The standardisation statistics are recomputed from the whole replay
        first, so predictions change slightly even with ``n_steps=0``.

        Args:
            obs, act, next_obs: a batch of N >= 1 transitions (shapes in the class
                docstring); only finite values are accepted.
            n_steps: number of Adam steps; ``None`` uses ``steps_per_fit``.

        Returns:
            The minibatch loss before each step: mean NLL per transition in nats,
            in the original observation units (comparable with ``nll``).

        Raises:
            ValueError: on wrong shapes, non-finite values or an empty batch; the
                model, its replay and its optimiser are then left untouched.
        """
        obs_t, act_t = self._check_inputs(obs, act)
        next_t = self._check_obs("next_obs", next_obs, len(obs_t))
        if n_steps is None:
            n_steps = self.steps_per_fit
        _check_int("n_steps", n_steps, minimum=0)

        target = next_t - obs_t if self.predict_delta else next_t
        self._store(torch.cat([obs_t, act_t], dim=-1), target)
        self._update_statistics()

        size = self._replay_size
        inputs = self._replay_inputs[:size]
        targets = self._replay_targets[:size]
        # Constant that turns the standardised NLL into the NLL in observation units.
        log_scale = torch.log(self.target_std).sum()
        losses = []
        with _flush_denormals():
            for _ in range(n_steps):
                if size <= self.batch_size:
                    x, y = inputs, targets
                else:
                    idx = torch.randint(size, (self.batch_size,), generator=self._generator)
                    x, y = inputs[idx], targets[idx]
                mean, log_var = self._heads(x[:, : self.obs_dim], x[:, self.obs_dim :])
                y_std_units = (y - self.target_mean) / self.target_std
                loss = gaussian_nll(mean, log_var, y_std_units).mean()
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                self.optimizer.step()
                losses.append(float(loss.detach() + log_scale))
        return losses

    def _store(self, inputs: torch.Tensor, targets: torch.Tensor) -> None:
        """Write rows into the ring buffer, overwriting the oldest ones when full."""
        cap = self.replay_capacity
        n = len(inputs)
        if n >= cap:
            self._replay_inputs[:] = inputs[-cap:]
            self._replay_targets[:] = targets[-cap:]
            self._replay_pos, self._replay_size = 0, cap
            return
        idx = (self._replay_pos + torch.arange(n)) % cap
        self._replay_inputs[idx] = inputs
        self._replay_targets[idx] = targets
        self._replay_pos = (self._replay_pos + n) % cap
        self._replay_size = min(self._replay_size + n, cap)

    def _update_statistics(self) -> None:
        """Standardisation statistics from everything in the replay."""
        inputs = self._replay_inputs[: self._replay_size]
        targets = self._replay_targets[: self._replay_size]
        in_mean, in_std = _mean_std(inputs)
        if self.discrete_actions:
            # One-hot columns are already on a unit scale; leave them as they are.
            in_mean[self.obs_dim :] = 0.0
            in_std[self.obs_dim :] = 1.0
        self.input_mean.copy_(in_mean)
        self.input_std.copy_(in_std)
        t_mean, t_std = _mean_std(targets)
        self.target_mean.copy_(t_mean)
        self.target_std.copy_(t_std)

    # ------------------------------------------------------------------ saving
    def get_extra_state(self) -> dict[str, Any]:
        """Replay contents, optimiser moments and generator state, so that a model
        loaded from ``state_dict`` continues training exactly where it stopped.
        Everything here is tensors, numbers and containers, so
        ``torch.load(..., weights_only=True)`` reads it."""
        size = self._replay_size
        return {
            "replay_inputs": self._replay_inputs[:size].clone(),
            "replay_targets": self._replay_targets[:size].clone(),
            "replay_pos": self._replay_pos,
            "optimizer": self.optimizer.state_dict(),
            "generator": self._generator.get_state(),
        }

    def set_extra_state(self, state: dict[str, Any]) -> None:
        inputs, targets = state["replay_inputs"], state["replay_targets"]
        size = len(inputs)
        if size > self.replay_capacity or inputs.shape[1:] != self._replay_inputs.shape[1:]:
            raise ValueError(
                f"saved replay of shape {tuple(inputs.shape)} does not fit this model "
                f"(capacity {self.replay_capacity}, input size {self._replay_inputs.shape[1]})"
            )
        self._replay_inputs.zero_()
        self._replay_targets.zero_()
        self._replay_inputs[:size] = inputs
        self._replay_targets[:size] = targets
        self._replay_size = size
        self._replay_pos = int(state["replay_pos"])
        self.optimizer.load_state_dict(state["optimizer"])
        self._generator.set_state(state["generator"])

    # ------------------------------------------------------------------ input checks
    def _check_obs(self, name: str, value: Any, n: int | None = None) -> torch.Tensor:
        t = _as_float_tensor(name, value)
        if t.ndim != 2 or t.shape[1] != self.obs_dim:
            raise ValueError(f"{name} must have shape (N, {self.obs_dim}), got {tuple(t.shape)}")
        if n is not None and len(t) != n:
            raise ValueError(f"{name} has {len(t)} rows but obs has {n}")
        if len(t) == 0:
            raise ValueError(f"empty batch: {name} has no rows")
        _check_finite(name, t)
        return t

    def _check_inputs(self, obs: Any, act: Any) -> tuple[torch.Tensor, torch.Tensor]:
        """Validated float32 ``obs`` (N, obs_dim) and encoded ``act`` (N, act_dim)."""
        obs_t = self._check_obs("obs", obs)
        n = len(obs_t)
        if self.discrete_actions:
            a = torch.as_tensor(np.asarray(act) if not torch.is_tensor(act) else act)
            if a.ndim == 2 and a.shape[1] == 1:
                a = a[:, 0]
            if a.ndim != 1:
                raise ValueError(
                    f"discrete act must hold integer indices of shape (N,) or (N, 1), "
                    f"got {tuple(a.shape)}"
                )
            if len(a) != n:
                raise ValueError(f"act has {len(a)} rows but obs has {n}")
            if a.is_floating_point():
                _check_finite("act", a)
                if not torch.equal(a, a.round()):
                    raise ValueError("discrete act must hold integer indices, got fractions")
            elif a.dtype == torch.bool or a.is_complex():
                raise ValueError(f"discrete act must hold integer indices, got dtype {a.dtype}")
            a = a.long()
            if ((a < 0) | (a >= self.act_dim)).any():
                raise ValueError(
                    f"discrete act indices must lie in [0, {self.act_dim - 1}], "
                    f"got values from {int(a.min())} to {int(a.max())}"
                )
            return obs_t, F.one_hot(a, self.act_dim).float()
        a = _as_float_tensor("act", act)
        if a.ndim == 1 and self.act_dim == 1:
            a = a[:, None]
        if a.ndim != 2 or a.shape[1] != self.act_dim:
            raise ValueError(f"act must have shape (N, {self.act_dim}), got {tuple(a.shape)}")
        if len(a) != n:
            raise ValueError(f"act has {len(a)} rows but obs has {n}")
        _check_finite("act", a)
        return obs_t, a

    def extra_repr(self) -> str:
        kind = "discrete" if self.discrete_actions else "continuous"
        return (
            f"obs_dim={self.obs_dim}, act_dim={self.act_dim} ({kind}), "
            f"predict_delta={self.predict_delta}, replay={self._replay_size}/{self.replay_capacity}"
        )


def _as_float_tensor(name: str, value: Any) -> torch.Tensor:
    try:
        if torch.is_tensor(value):
            return value.detach().to(torch.float32)
        return torch.as_tensor(np.asarray(value, dtype=np.float32))
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name} must be a numeric array, got {type(value).__name__}") from err


def _check_finite(name: str, t: torch.Tensor) -> None:
    if not torch.isfinite(t).all():
        raise ValueError(f"{name} contains NaN or inf")


def _check_int(name: str, value: Any, minimum: int = 1) -> None:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")


def _mean_std(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    std, mean = torch.std_mean(x, dim=0, correction=0)
    std = torch.where(std < _MIN_STD, torch.ones_like(std), std)
    return mean, std
