"""Policy and value networks.

Continuous actions get a Gaussian policy with a state-independent, learned
standard deviation; discrete actions a categorical one. Both return a
``torch.distributions`` object, so the algorithms can ask for log-likelihoods,
entropies and the exact KL between two policies (``kl_divergence``) without
writing a density by hand.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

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


class GaussianPolicy(nn.Module):
    """pi(a|s) = N(mu(s), diag(sigma^2)), mu a tanh MLP, sigma a learned vector.

    Args:
        obs_dim, act_dim: sizes of observation and action.
        hidden_sizes: hidden layers of the mean network (the settings say which).
        init_std: starting standard deviation (1.0 is garage's default).
    """

    discrete = False

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        hidden_sizes: Sequence[int],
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


class CategoricalPolicy(nn.Module):
    """pi(a|s) = Categorical(softmax(logits(s))), logits a tanh MLP."""

    discrete = True

    def __init__(self, obs_dim: int, n_actions: int, hidden_sizes: Sequence[int]) -> None:
        super().__init__()
        self.obs_dim, self.n_actions = obs_dim, n_actions
        self.logits_net = mlp([obs_dim, *hidden_sizes, n_actions])

    def forward(self, obs: torch.Tensor) -> Distribution:
        """(N, obs_dim) -> distribution over N integer actions."""
        return Categorical(logits=self.logits_net(obs), validate_args=False)


class ValueFunction(nn.Module):
    """V(s), a tanh MLP with one output."""

    def __init__(self, obs_dim: int, hidden_sizes: Sequence[int]) -> None:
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
