"""Learned dynamics: a probabilistic network giving a Gaussian over the next observation.

Both agents of the paper keep such a model, fitted to their own transitions.
The model follows the probabilistic networks of Chua et al. (2018): an MLP
reads ``(obs, act)`` and outputs the mean and the log-variance of a diagonal
Gaussian over the next observation,

    P_phi(s' | s, a) = N(mu_phi(s, a), diag(sigma_phi(s, a)^2)),

trained by minimising the Gaussian negative log-likelihood (NLL) of observed
transitions. The log-variance is bent smoothly into fixed bounds
(:func:`soft_clamp`), so the predicted variance can neither collapse to zero
nor explode. :class:`DynamicsSettings` chooses between two regressors, both
listed on the Fidelity notes page:

- the authors' (the default, :data:`AUTHORS_MODEL`): the network predicts the
  next observation itself from raw inputs, with the log-variance bounded to
  [-2, 2] in raw units, so no predicted standard deviation is below 0.37;
- the book's sharper variant (:data:`BOOK_MODEL`, taught in chapter 2):
  inputs and targets standardised with the replay's statistics (kept inside
  the model as buffers), the change ``s' - s`` as target, and bounds of
  [-10, 0.5] in standardised units, which lets the model become confident.

Both are fitted on the schedule of the authors' configuration files (10 Adam
steps on minibatches of 256; the paper states no schedule), but with one
optimiser kept across fits where the authors' regressor makes a new Adam on
every call. :data:`AUTHORS_CODE_FIT` is the authors' regressor on the schedule
of an earlier revision of their code (30 steps of 64, a new optimiser for
every fit).

``model(obs, act)`` returns a ``torch.distributions`` distribution in the
original observation units; ``model.fit(obs, act, next_obs)`` stores the
transitions in a bounded replay and takes a few Adam steps on the NLL.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, replace
from typing import Any

import torch
from torch import nn
from torch.distributions import Independent, Normal

from surprise_lib.core import checks, seeding
from surprise_lib.core.settings import Settings, setting
from surprise_lib.learning import transitions
from surprise_lib.learning.buffer import Replay
from surprise_lib.learning.gaussian import flush_denormals, gaussian_nll, mean_std, soft_clamp

__all__ = [
    "AUTHORS_CODE_FIT",
    "AUTHORS_MODEL",
    "BOOK_MODEL",
    "DynamicsSettings",
    "GaussianDynamics",
    "gaussian_nll",
    "soft_clamp",
]


@dataclass(frozen=True)
class DynamicsSettings(Settings):
    """A dynamics model's network, targets, variance bounds and fitting schedule.

    The defaults are the authors' regressor; :data:`BOOK_MODEL` is the
    book's sharper variant.
    """

    hidden_sizes: tuple[int, ...] | None = setting(None, checks.widths)
    """hidden ReLU layers; derived: 3 x 64 classic control, 3 x 256 HalfCheetah"""
    predict_delta: bool = False
    """predict the change s' - s (book) instead of s' itself (authors' code)"""
    standardise: bool = False
    """standardise inputs and targets with the replay's statistics (book) or not (authors)"""
    log_var_bounds: tuple[float, float] = setting((-2.0, 2.0), checks.bounds)
    """soft bounds of the log-variance, in the units the network predicts; authors (-2, 2)"""
    lr: float = setting(1e-4, checks.non_negative)
    """Adam learning rate (0 freezes the weights); the authors' 1e-4 (typical 1e-4 to 1e-3)"""
    steps_per_fit: int = setting(10, checks.non_negative_integer)
    """Adam steps per fit; 10, the authors' config files (an earlier code revision: 30)"""
    minibatch_size: int = setting(256, checks.integer)
    """transitions per Adam step, drawn with replacement from the replay; 256 (authors' config)"""
    replay_capacity: int = setting(100_000, checks.integer)
    """the replay keeps this many most recent transitions; 100,000"""
    fresh_optimizer: bool = False
    """start every fit with a new Adam, as the authors' code does (default: one Adam kept)"""


#: The authors' regressor (raw next state, log-variance in [-2, 2]); the default.
AUTHORS_MODEL = DynamicsSettings()
#: The book's sharper model: standardised, change of state, bounds [-10, 0.5].
BOOK_MODEL = DynamicsSettings(predict_delta=True, standardise=True, log_var_bounds=(-10.0, 0.5))
#: The authors' model fitted on the schedule of an earlier revision of their
#: code (its ``fit`` took 30 steps by default, on its replay's default minibatch
#: of 64, with a new Adam every call) instead of the default's 10 x 256 with one
#: Adam kept. Their current code takes 10 x 256 from its config files, with a
#: new Adam every call.
AUTHORS_CODE_FIT = DynamicsSettings(steps_per_fit=30, minibatch_size=64, fresh_optimizer=True)


def add_and_fit(
    model: Any, obs: torch.Tensor, act: torch.Tensor, next_obs: torch.Tensor, n_steps: int
) -> Any:
    """The fit both model classes share: add the checked transitions (leading
    dimensions alike) to ``model.replay``, refresh the standardisation and the
    optimiser as the settings ask, then take ``n_steps`` Adam steps (``model._steps``)."""
    target = next_obs - obs if model.settings.predict_delta else next_obs
    model.replay.add(torch.cat([obs, act], dim=-1), target)
    if model.settings.standardise:
        model._update_statistics()
    if model.settings.fresh_optimizer:
        model.optimizer = model._new_optimizer()
    with flush_denormals():
        return model._steps(n_steps)


class GaussianDynamics(nn.Module):
    """Probabilistic dynamics model: a diagonal Gaussian over the next observation.

    Args:
        obs_dim: size of an observation vector.
        act_dim: size of an action vector; with ``discrete_actions=True``, the
            number of discrete actions (actions are then integer indices,
            one-hot encoded here).
        hidden_sizes: widths of the hidden ReLU layers; ``None`` takes
            ``settings.hidden_sizes``, or (64, 64, 64) when that is None too.
        discrete_actions: whether ``act`` holds integer action indices.
        settings: a :class:`DynamicsSettings` (default: the authors' model).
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
        hidden_sizes: Sequence[int] | None = None,
        *,
        discrete_actions: bool = False,
        settings: DynamicsSettings | None = None,
        seed: int | None = None,
    ) -> None:
        super().__init__()
        settings = settings if settings is not None else DynamicsSettings()
        if not isinstance(settings, DynamicsSettings):
            raise TypeError(f"settings must be a DynamicsSettings, got {type(settings).__name__}")
        hidden = hidden_sizes if hidden_sizes is not None else settings.hidden_sizes
        settings = replace(settings, hidden_sizes=hidden if hidden is not None else (64,) * 3)
        self.settings = settings
        self.obs_dim = checks.integer("obs_dim", obs_dim)
        self.act_dim = checks.integer("act_dim", act_dim)
        if not isinstance(discrete_actions, bool):
            raise ValueError(f"discrete_actions must be True or False, got {discrete_actions!r}")
        self.discrete_actions = discrete_actions
        if seed is not None:
            checks.integer("seed", seed, minimum=0)
        in_dim = obs_dim + act_dim

        def build() -> None:
            layers: list[nn.Module] = []
            width_in = in_dim
            for width in settings.hidden_sizes:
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
        self._generator = torch.Generator().manual_seed(seeding.companion_seed(seed))

        # Standardisation statistics (identity unless settings.standardise) and bounds.
        low, high = settings.log_var_bounds
        self.register_buffer("log_var_low", torch.full((obs_dim,), low))
        self.register_buffer("log_var_high", torch.full((obs_dim,), high))
        self.register_buffer("input_mean", torch.zeros(in_dim))
        self.register_buffer("input_std", torch.ones(in_dim))
        self.register_buffer("target_mean", torch.zeros(obs_dim))
        self.register_buffer("target_std", torch.ones(obs_dim))
        self.replay = Replay(settings.replay_capacity, in_dim, obs_dim)
        self.optimizer = self._new_optimizer()

    def _new_optimizer(self) -> torch.optim.Adam:
        return torch.optim.Adam(self.parameters(), lr=self.settings.lr)

    @property
    def hidden_sizes(self) -> tuple[int, ...]:
        return self.settings.hidden_sizes

    @property
    def predict_delta(self) -> bool:
        return self.settings.predict_delta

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
        return self.replay.size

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
        n_steps = self.settings.steps_per_fit if n_steps is None else n_steps
        checks.non_negative_integer("n_steps", n_steps)

        return add_and_fit(self, obs_t, act_t, next_t, n_steps)

    def _minibatches(self, n_steps: int) -> Iterator[tuple[torch.Tensor, torch.Tensor]]:
        """``n_steps`` minibatches (inputs, targets) from the replay: all of it while
        it holds at most ``minibatch_size`` rows, else rows drawn with replacement."""
        inputs, targets = self.replay.inputs, self.replay.targets
        size, rows = self.replay.size, self.settings.minibatch_size
        for _ in range(n_steps):
            if size <= rows:
                yield inputs, targets
            else:
                idx = torch.randint(size, (rows,), generator=self._generator)
                yield inputs[idx], targets[idx]

    def _steps(self, n_steps: int) -> list[float]:
        """``n_steps`` Adam steps on the Gaussian NLL of replay minibatches, through
        autograd; the loss of each minibatch before its step, in observation units."""
        # Constant that turns the standardised NLL into the NLL in observation units.
        log_scale = torch.log(self.target_std).sum()
        losses = []
        for x, y in self._minibatches(n_steps):
            mean, log_var = self._heads(x[:, : self.obs_dim], x[:, self.obs_dim :])
            y_std_units = (y - self.target_mean) / self.target_std
            loss = gaussian_nll(mean, log_var, y_std_units).mean()
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            self.optimizer.step()
            losses.append(float(loss.detach() + log_scale))
        return losses

    def _update_statistics(self) -> None:
        """Standardisation statistics from everything in the replay."""
        in_mean, in_std = mean_std(self.replay.inputs)
        if self.discrete_actions:
            # One-hot columns are already on a unit scale; leave them as they are.
            in_mean[self.obs_dim :] = 0.0
            in_std[self.obs_dim :] = 1.0
        self.input_mean.copy_(in_mean)
        self.input_std.copy_(in_std)
        t_mean, t_std = mean_std(self.replay.targets)
        self.target_mean.copy_(t_mean)
        self.target_std.copy_(t_std)

    # ------------------------------------------------------------------ saving
    def get_extra_state(self) -> dict[str, Any]:
        """Replay contents, optimiser moments and generator state, so that a model
        loaded from ``state_dict`` continues training exactly where it stopped.
        Everything here is tensors, numbers and containers, so
        ``torch.load(..., weights_only=True)`` reads it."""
        return {
            "replay": self.replay.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "generator": self._generator.get_state(),
        }

    def set_extra_state(self, state: dict[str, Any]) -> None:
        self.replay.load_state_dict(state["replay"])
        self.optimizer.load_state_dict(state["optimizer"])
        self._generator.set_state(state["generator"])

    # ------------------------------------------------------------------ input checks
    def _check_obs(self, name: str, value: Any, n: int | None = None) -> torch.Tensor:
        return transitions.observations(name, value, self.obs_dim, n)

    def _check_inputs(self, obs: Any, act: Any) -> tuple[torch.Tensor, torch.Tensor]:
        """Validated float32 ``obs`` (N, obs_dim) and encoded ``act`` (N, act_dim)."""
        obs_t = self._check_obs("obs", obs)
        if self.discrete_actions:
            return obs_t, transitions.one_hot_actions(act, self.act_dim, len(obs_t))
        return obs_t, transitions.box_actions(act, self.act_dim, len(obs_t))

    def extra_repr(self) -> str:
        kind = "discrete" if self.discrete_actions else "continuous"
        return (
            f"obs_dim={self.obs_dim}, act_dim={self.act_dim} ({kind}), "
            f"predict_delta={self.predict_delta}, standardise={self.settings.standardise}, "
            f"replay={self.replay.size}/{self.replay.capacity}"
        )
