"""M dynamics models of :mod:`surprise_lib.learning.dynamics` as one stacked model.

:class:`StackedDynamics` is built from M :class:`~surprise_lib.learning.dynamics.GaussianDynamics`
of one configuration (their current weights, buffers and minibatch
generators are taken over) and predicts and fits them together: inputs are
(M, N, ...) tensors, member m's data in row m, and each member keeps its own
replay, standardisation statistics, Adam moments and minibatch draws. The
mathematics is that of :class:`~surprise_lib.learning.dynamics.GaussianDynamics`
(read that class first); only the layout differs.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from typing import Any

import torch
from torch import nn
from torch.distributions import Independent, Normal

from surprise_lib.learning import transitions
from surprise_lib.learning.dynamics import GaussianDynamics, add_and_fit
from surprise_lib.learning.gaussian import gaussian_nll, mean_std, soft_clamp
from surprise_lib.learning.stacked import StackedMLP, take_rows


class StackedReplay:
    """M replays of one capacity that always hold the same number of rows
    (every member adds a batch of the same size each epoch)."""

    def __init__(self, members: int, capacity: int, input_dim: int, target_dim: int) -> None:
        self.capacity = capacity
        self._inputs = torch.zeros(members, capacity, input_dim)
        self._targets = torch.zeros(members, capacity, target_dim)
        self._pos = 0
        self.size = 0

    def add(self, inputs: torch.Tensor, targets: torch.Tensor) -> None:
        """Write (M, n, ...) rows, overwriting the oldest ones when full."""
        cap, n = self.capacity, inputs.shape[1]
        if n >= cap:
            self._inputs[:] = inputs[:, -cap:]
            self._targets[:] = targets[:, -cap:]
            self._pos, self.size = 0, cap
            return
        idx = (self._pos + torch.arange(n)) % cap
        self._inputs[:, idx] = inputs
        self._targets[:, idx] = targets
        self._pos = (self._pos + n) % cap
        self.size = min(self.size + n, cap)

    def rows(self, idx: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Member m's inputs and targets at its rows ``idx[m]`` (M, K), each below
        :attr:`size`; read from the whole buffers, so the (non-contiguous)
        first :attr:`size` rows are not copied first."""
        return take_rows(self._inputs, idx), take_rows(self._targets, idx)

    @property
    def inputs(self) -> torch.Tensor:
        return self._inputs[:, : self.size]

    @property
    def targets(self) -> torch.Tensor:
        return self._targets[:, : self.size]

    def state_dict(self) -> dict[str, Any]:
        return {"inputs": self.inputs.clone(), "targets": self.targets.clone(), "pos": self._pos}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        inputs, targets = state["inputs"], state["targets"]
        if inputs.shape[0] != self._inputs.shape[0] or inputs.shape[1] > self.capacity:
            raise ValueError(
                f"saved replay of shape {tuple(inputs.shape)} does not fit this one "
                f"({self._inputs.shape[0]} members, capacity {self.capacity})"
            )
        self._inputs.zero_()
        self._targets.zero_()
        self.size = inputs.shape[1]
        self._inputs[:, : self.size] = inputs
        self._targets[:, : self.size] = targets
        self._pos = int(state["pos"])


class StackedDynamics(nn.Module):
    """M Gaussian dynamics models trained together (see the module docstring)."""

    def __init__(self, members: Sequence[GaussianDynamics]) -> None:
        super().__init__()
        first = members[0]
        if any(type(m) is not GaussianDynamics or m.settings != first.settings for m in members):
            raise ValueError("stacked dynamics models must be GaussianDynamics of one settings")
        if any(m.replay_size for m in members):
            raise ValueError("stack dynamics models before they have been fitted")
        self.settings = first.settings
        self.obs_dim, self.act_dim = first.obs_dim, first.act_dim
        self.discrete_actions = first.discrete_actions
        self.body = StackedMLP([m.body for m in members], activate_last=True)
        self.mean_head = StackedMLP([nn.Sequential(m.mean_head) for m in members])
        self.log_var_head = StackedMLP([nn.Sequential(m.log_var_head) for m in members])
        for name in ("log_var_low", "log_var_high", "input_mean", "input_std"):
            self.register_buffer(name, torch.stack([getattr(m, name) for m in members]))
        for name in ("target_mean", "target_std"):
            self.register_buffer(name, torch.stack([getattr(m, name) for m in members]))
        self.generators = [m._generator for m in members]
        in_dim = self.obs_dim + self.act_dim
        self.replay = StackedReplay(
            len(members), self.settings.replay_capacity, in_dim, self.obs_dim
        )
        self.optimizer = self._new_optimizer()

    def _new_optimizer(self) -> torch.optim.Adam:
        return torch.optim.Adam(self.parameters(), lr=self.settings.lr)

    @property
    def members(self) -> int:
        return self.body.members

    # ------------------------------------------------------------------ prediction
    def encode(self, obs: Any, act: Any) -> tuple[torch.Tensor, torch.Tensor]:
        """Validated (M, N, obs_dim) observations and (M, N, act_dim) encoded actions."""
        obs = torch.as_tensor(obs)
        m, n = obs.shape[:2]
        obs_t = transitions.observations("obs", obs.reshape(m * n, -1), self.obs_dim)
        flat_act = torch.as_tensor(act).reshape(m * n, *torch.as_tensor(act).shape[2:])
        if self.discrete_actions:
            act_t = transitions.one_hot_actions(flat_act, self.act_dim, m * n)
        else:
            act_t = transitions.box_actions(flat_act, self.act_dim, m * n)
        return obs_t.reshape(m, n, -1), act_t.reshape(m, n, -1)

    def _heads(self, obs: torch.Tensor, act: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = (
            torch.cat([obs, act], dim=-1) - self.input_mean.unsqueeze(1)
        ) / self.input_std.unsqueeze(1)
        h = self.body(x)
        low, high = self.log_var_low.unsqueeze(1), self.log_var_high.unsqueeze(1)
        return self.mean_head(h), soft_clamp(self.log_var_head(h), low, high)

    def distribution(self, obs: torch.Tensor, act: torch.Tensor) -> Independent:
        """The predicted next-observation distribution, batch shape (M, N), from
        :meth:`encode`'s outputs."""
        mean_std_units, log_var = self._heads(obs, act)
        t_mean, t_std = self.target_mean.unsqueeze(1), self.target_std.unsqueeze(1)
        mean = t_mean + t_std * mean_std_units
        if self.settings.predict_delta:
            mean = mean + obs
        std = t_std * torch.exp(0.5 * log_var)
        return Independent(Normal(mean, std, validate_args=False), 1, validate_args=False)

    def forward(self, obs: Any, act: Any) -> Independent:
        return self.distribution(*self.encode(obs, act))

    def nll(self, obs: Any, act: Any, next_obs: Any) -> torch.Tensor:
        """``-log P_phi(next_obs | obs, act)`` of every member's transitions, (M, N)
        (:meth:`GaussianDynamics.nll <surprise_lib.learning.dynamics.GaussianDynamics.nll>`
        for M models)."""
        obs_t, act_t = self.encode(obs, act)
        m, n = obs_t.shape[:2]
        next_flat = torch.as_tensor(next_obs).reshape(m * n, -1)
        next_t = transitions.observations("next_obs", next_flat, self.obs_dim).reshape(m, n, -1)
        return -self.distribution(obs_t, act_t).log_prob(next_t)

    def member(self, m: int) -> GaussianDynamics:
        """Member ``m`` now, as a new single model (:meth:`write_member`)."""
        model = GaussianDynamics(
            self.obs_dim,
            self.act_dim,
            discrete_actions=self.discrete_actions,
            settings=self.settings,
            seed=0,
        )
        self.write_member(m, model)
        return model

    @torch.no_grad()
    def write_member(self, m: int, model: GaussianDynamics) -> None:
        """Copy member ``m`` into ``model`` (one of the same settings and spaces):
        its weights, standardisation statistics and replay. Adam's moments and
        the minibatch generator stay here, so ``model`` predicts as member m
        does; it is a snapshot to look at, not a twin that trains on in step."""
        self.body.write_member(m, model.body)
        self.mean_head.write_member(m, nn.Sequential(model.mean_head))
        self.log_var_head.write_member(m, nn.Sequential(model.log_var_head))
        for name, buffer in self.named_buffers():
            getattr(model, name).copy_(buffer[m])
        model.replay.load_state_dict(
            {
                "inputs": self.replay.inputs[m],
                "targets": self.replay.targets[m],
                "pos": self.replay._pos,
            }
        )

    # ------------------------------------------------------------------ training
    def fit(self, obs: Any, act: Any, next_obs: Any) -> torch.Tensor:
        """Add each member's (N) transitions to its replay and take
        ``steps_per_fit`` Adam steps; the loss before each step, (M, steps)."""
        obs_t, act_t = self.encode(obs, act)
        m, n = obs_t.shape[:2]
        next_flat = torch.as_tensor(next_obs).reshape(m * n, -1)
        next_t = transitions.observations("next_obs", next_flat, self.obs_dim).reshape(m, n, -1)
        return add_and_fit(self, obs_t, act_t, next_t, self.settings.steps_per_fit)

    def _minibatches(self, n_steps: int) -> Iterator[tuple[torch.Tensor, torch.Tensor]]:
        inputs, targets = self.replay.inputs, self.replay.targets
        size, rows = self.replay.size, self.settings.minibatch_size
        for _ in range(n_steps):
            if size <= rows:  # contiguous, as a lone member's would be
                yield inputs.contiguous(), targets.contiguous()
            else:
                idx = torch.stack(
                    [torch.randint(size, (rows,), generator=g) for g in self.generators]
                )
                yield self.replay.rows(idx)

    def _steps(self, n_steps: int) -> torch.Tensor:
        log_scale = torch.log(self.target_std).sum(dim=1)
        t_mean, t_std = self.target_mean.unsqueeze(1), self.target_std.unsqueeze(1)
        losses = []
        for x, y in self._minibatches(n_steps):
            mean, log_var = self._heads(x[..., : self.obs_dim], x[..., self.obs_dim :])
            loss = gaussian_nll(mean, log_var, (y - t_mean) / t_std).mean(dim=1)
            self.optimizer.zero_grad(set_to_none=True)
            loss.sum().backward()
            self.optimizer.step()
            losses.append(loss.detach() + log_scale)
        return torch.stack(losses, dim=1) if losses else torch.zeros(self.members, 0)

    def _update_statistics(self) -> None:
        for m in range(self.members):
            in_mean, in_std = mean_std(self.replay.inputs[m])
            if self.discrete_actions:
                in_mean[self.obs_dim :] = 0.0
                in_std[self.obs_dim :] = 1.0
            self.input_mean[m].copy_(in_mean)
            self.input_std[m].copy_(in_std)
            t_mean, t_std = mean_std(self.replay.targets[m])
            self.target_mean[m].copy_(t_mean)
            self.target_std[m].copy_(t_std)

    # ------------------------------------------------------------------ saving
    def get_extra_state(self) -> dict[str, Any]:
        return {
            "replay": self.replay.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "generators": [g.get_state() for g in self.generators],
        }

    def set_extra_state(self, state: dict[str, Any]) -> None:
        self.replay.load_state_dict(state["replay"])
        self.optimizer.load_state_dict(state["optimizer"])
        for g, saved in zip(self.generators, state["generators"], strict=True):
            g.set_state(saved)
