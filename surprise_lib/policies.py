"""Policy and value networks.

Continuous actions get a Gaussian policy with a state-independent, learned
standard deviation; discrete actions a categorical one. Both return a
``torch.distributions`` object, so the algorithms can ask for log-likelihoods,
entropies and the exact KL between two policies (``kl_divergence``) without
writing a density by hand.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
import torch
from gymnasium import spaces
from torch import nn
from torch.distributions import Categorical, Distribution, Independent, Normal


def mlp(sizes: Sequence[int], activation: type[nn.Module] = nn.Tanh) -> nn.Sequential:
    """A multilayer perceptron ``sizes[0] -> ... -> sizes[-1]`` with ``activation``
    between layers and none after the last one."""
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(activation())
    return nn.Sequential(*layers)


def numpy_mlp(net: nn.Sequential) -> Callable[[np.ndarray], np.ndarray]:
    """A numpy copy of a Linear/Tanh MLP's forward pass (weights frozen now).

    Collecting a batch calls the policy once per step on a handful of rows,
    where torch's per-call overhead is several times the arithmetic; a numpy
    forward pass of the same weights costs a fraction of it. The result equals
    the torch forward pass up to float32 rounding.
    """
    layers = []
    for module in net:
        if isinstance(module, nn.Linear):
            weight = module.weight.detach().numpy().T.copy()
            layers.append((weight, module.bias.detach().numpy().copy(), False))
        elif isinstance(module, nn.Tanh):
            weight, bias, _ = layers[-1]
            layers[-1] = (weight, bias, True)
        else:
            raise TypeError(f"numpy_mlp supports Linear and Tanh layers, got {module}")

    def forward(x: np.ndarray) -> np.ndarray:
        for weight, bias, tanh in layers:
            x = x @ weight + bias
            if tanh:
                np.tanh(x, out=x)
        return x

    return forward


class GaussianPolicy(nn.Module):
    """pi(a|s) = N(mu(s), diag(sigma^2)), mu a tanh MLP, sigma a learned vector.

    Args:
        obs_dim, act_dim: sizes of observation and action.
        hidden_sizes: hidden layers of the mean network, e.g. (128, 128).
        init_std: starting standard deviation (1.0 is garage's default).
    """

    discrete = False

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        hidden_sizes: Sequence[int] = (128, 128),
        init_std: float = 1.0,
    ) -> None:
        super().__init__()
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.mean_net = mlp([obs_dim, *hidden_sizes, act_dim])
        self.log_std = nn.Parameter(torch.full((act_dim,), math.log(init_std)))

    def forward(self, obs: torch.Tensor) -> Distribution:
        """(N, obs_dim) -> distribution with batch shape (N,), event shape (act_dim,)."""
        # Argument validation costs more than the sampling itself at these sizes.
        normal = Normal(self.mean_net(obs), self.log_std.exp(), validate_args=False)
        return Independent(normal, 1, validate_args=False)

    def numpy_sampler(self, rng: np.random.Generator) -> Callable[[np.ndarray], np.ndarray]:
        """``obs (N, obs_dim) float32 -> actions (N, act_dim)`` drawn in numpy with
        the current weights; the rollout's fast path (see :func:`numpy_mlp`)."""
        mean = numpy_mlp(self.mean_net)
        std = self.log_std.detach().exp().numpy().copy()

        def sample(obs: np.ndarray) -> np.ndarray:
            mu = mean(obs)
            return (mu + std * rng.standard_normal(mu.shape, dtype=np.float32)).astype(np.float32)

        return sample


class CategoricalPolicy(nn.Module):
    """pi(a|s) = Categorical(softmax(logits(s))), logits a tanh MLP."""

    discrete = True

    def __init__(self, obs_dim: int, n_actions: int, hidden_sizes: Sequence[int] = (128, 128)):
        super().__init__()
        self.obs_dim, self.n_actions = obs_dim, n_actions
        self.logits_net = mlp([obs_dim, *hidden_sizes, n_actions])

    def forward(self, obs: torch.Tensor) -> Distribution:
        """(N, obs_dim) -> distribution over N integer actions."""
        return Categorical(logits=self.logits_net(obs), validate_args=False)

    def numpy_sampler(self, rng: np.random.Generator) -> Callable[[np.ndarray], np.ndarray]:
        """``obs (N, obs_dim) float32 -> integer actions (N,)`` drawn in numpy by
        inverting the cumulative probabilities (see :func:`numpy_mlp`)."""
        logits_fn = numpy_mlp(self.logits_net)

        def sample(obs: np.ndarray) -> np.ndarray:
            logits = logits_fn(obs)
            probs = np.exp(logits - logits.max(axis=1, keepdims=True))
            cdf = np.cumsum(probs, axis=1)
            u = rng.random((len(obs), 1)) * cdf[:, -1:]
            return np.minimum((u > cdf).sum(axis=1), logits.shape[1] - 1).astype(np.int64)

        return sample


class ValueFunction(nn.Module):
    """V(s), a tanh MLP with one output."""

    def __init__(self, obs_dim: int, hidden_sizes: Sequence[int] = (128, 128)) -> None:
        super().__init__()
        self.net = mlp([obs_dim, *hidden_sizes, 1])

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """(N, obs_dim) -> (N,)."""
        return self.net(obs).squeeze(-1)


def make_policy(
    observation_space: spaces.Space, action_space: spaces.Space, hidden_sizes: Sequence[int]
) -> GaussianPolicy | CategoricalPolicy:
    """The policy that fits a gymnasium Box observation and Box/Discrete action space."""
    if not isinstance(observation_space, spaces.Box) or len(observation_space.shape) != 1:
        raise ValueError(f"observations must be a flat Box, got {observation_space}")
    obs_dim = observation_space.shape[0]
    if isinstance(action_space, spaces.Discrete):
        return CategoricalPolicy(obs_dim, int(action_space.n), hidden_sizes)
    if isinstance(action_space, spaces.Box) and len(action_space.shape) == 1:
        return GaussianPolicy(obs_dim, action_space.shape[0], hidden_sizes)
    raise ValueError(f"actions must be Discrete or a flat Box, got {action_space}")


def flat_params(module: nn.Module) -> torch.Tensor:
    """All parameters of ``module`` as one vector (a copy)."""
    return torch.cat([p.data.reshape(-1) for p in module.parameters()])


def set_flat_params(module: nn.Module, flat: torch.Tensor) -> None:
    """Write a vector made by :func:`flat_params` back into ``module``."""
    offset = 0
    for p in module.parameters():
        n = p.numel()
        p.data.copy_(flat[offset : offset + n].view_as(p))
        offset += n


def env_action(action: np.ndarray, action_space: spaces.Space) -> np.ndarray:
    """What the environment actually applies: Box actions clipped to bounds."""
    if isinstance(action_space, spaces.Box):
        return np.clip(action, action_space.low, action_space.high)
    return action
