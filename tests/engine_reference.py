"""Per-member reference implementations of the stacked engine's updates.

Each function here works on ONE member: its parameters are a plain dict of
tensors, ``{name: tensor}``, with the names of the stacked module's
parameters and the member's own slice of each (:func:`member_params`). Every
update is written from its equation in plain torch, without stacking, so
that ``tests/test_engine_reference.py`` can hold each member of the
engine's updates (:mod:`surprise_lib.learning.trpo`, :mod:`surprise_lib.learning.ppo`,
:mod:`surprise_lib.learning.values`, :mod:`surprise_lib.learning.bc`,
:mod:`surprise_lib.learning.stacked_dynamics`) and of :mod:`surprise_lib.engine.loop`
to it one by one.

Nothing here calls the library's updates; only its
settings objects are read, for their numbers.

Differences from the engine that change rounding only:

- ``torch.tanh`` here, the engine's ``2 sigmoid(2x) - 1`` (within 2e-7 of it);
- plain matrix products here, ``baddbmm`` there (other orders of summation);
- TRPO's Fisher-vector product here is the Hessian-vector product of the mean
  KL by forward-over-reverse differentiation; the engine forms ``J^T H J``,
  which is the same matrix at the old policy, where the KL's gradient in the
  distribution's parameters vanishes;
- Adam here is Kingma and Ba's update written out; the engine steps with
  torch's fused kernel (:class:`~surprise_lib.learning.stacked.MemberAdam`)
  or, for the dynamics models, torch's default Adam;
- the engine accumulates the losses it returns in float32 whatever the
  parameters' precision.

Differences of design, which the tests keep clear of: the dynamics replay
here keeps rows in arrival order, the engine's ring buffer overwrites the
oldest ones once full (so past the capacity the rows drawn would differ);
the engine's dynamics fits flush subnormal floats to zero, which only
matters once Adam's moments decay that far.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch.distributions import Categorical, Independent, Normal

Params = dict[str, torch.Tensor]


# --------------------------------------------------------------------- plumbing
def member_params(module: torch.nn.Module, m: int) -> Params:
    """Member ``m``'s slice of every parameter of a stacked module (copies)."""
    return {name: p.detach()[m].clone() for name, p in module.named_parameters()}


def member_buffers(module: torch.nn.Module, m: int) -> Params:
    """Member ``m``'s slice of every buffer of a stacked module (copies)."""
    return {name: b[m].clone() for name, b in module.named_buffers()}


def copy_generator(generator: torch.Generator) -> torch.Generator:
    """A new generator in the same state, so a reference draws what the engine draws."""
    twin = torch.Generator()
    twin.set_state(generator.get_state())
    return twin


def flatten(params: Params) -> torch.Tensor:
    """All parameters in one vector, in the dict's order."""
    return torch.cat([p.reshape(-1) for p in params.values()])


def unflatten(theta: torch.Tensor, like: Params) -> Params:
    """The inverse of :func:`flatten`: ``theta`` cut into tensors shaped like ``like``."""
    out, start = {}, 0
    for name, p in like.items():
        out[name] = theta[start : start + p.numel()].reshape(p.shape)
        start += p.numel()
    return out


def gradients(loss_fn, params: Params) -> tuple[torch.Tensor, Params]:
    """``loss_fn(params)`` and its gradient with respect to every parameter."""
    leaves = {k: v.detach().requires_grad_() for k, v in params.items()}
    loss = loss_fn(leaves)
    grads = torch.autograd.grad(loss, list(leaves.values()))
    return loss.detach(), dict(zip(leaves, grads, strict=True))


# --------------------------------------------------------------------- networks
def mlp(params: Params, prefix: str, x: torch.Tensor, activation=torch.tanh, last=False):
    """``x`` (N, in) through layers ``prefix + "weights.i"`` / ``"biases.i"``:
    ``x <- act(x W_i^T + b_i)``, with no activation after the last layer
    unless ``last``."""
    count = sum(name.startswith(prefix + "weights.") for name in params)
    for i in range(count):
        x = x @ params[f"{prefix}weights.{i}"].T + params[f"{prefix}biases.{i}"]
        if i < count - 1 or last:
            x = activation(x)
    return x


def policy_distribution(params: Params, obs: torch.Tensor):
    """pi(.|obs): a diagonal Gaussian N(mu(obs), exp(log_std)^2) when the member
    has a ``log_std``, else a categorical over softmax(logits(obs))."""
    out = mlp(params, "net.", obs)
    if "log_std" in params:
        return Independent(Normal(out, params["log_std"].exp(), validate_args=False), 1)
    return Categorical(logits=out, validate_args=False)


def policy_kl(p, q) -> torch.Tensor:
    """KL(p || q) per row of two policies' distributions, in closed form:
    ``sum_a p(a) (log p(a) - log q(a))`` for categoricals, :func:`gaussian_kl`
    for diagonal Gaussians."""
    if isinstance(p, Categorical):
        log_p, log_q = p.logits.log_softmax(-1), q.logits.log_softmax(-1)
        return (log_p.exp() * (log_p - log_q)).sum(-1)
    return gaussian_kl(p.base_dist.loc, p.base_dist.scale, q.base_dist.loc, q.base_dist.scale)


def value(params: Params, obs: torch.Tensor) -> torch.Tensor:
    """V(obs), (N,)."""
    return mlp(params, "net.", obs).squeeze(-1)


# --------------------------------------------------------------------- Adam
class Adam:
    """Adam (Kingma and Ba 2015) for one member, written out; torch's
    defaults beta = (0.9, 0.999), eps = 1e-8, which the library keeps.

    ``m <- b1 m + (1 - b1) g``, ``v <- b2 v + (1 - b2) g^2`` and
    ``theta <- theta - lr * (m / (1 - b1^t)) / (sqrt(v / (1 - b2^t)) + eps)``.
    """

    def __init__(self, lr: float, betas=(0.9, 0.999), eps: float = 1e-8) -> None:
        self.lr, self.betas, self.eps = lr, betas, eps
        self.t, self.m, self.v = 0, {}, {}

    def step(self, params: Params, grads: Params) -> Params:
        self.t += 1
        b1, b2 = self.betas
        new = {}
        for name, g in grads.items():
            self.m[name] = b1 * self.m.get(name, torch.zeros_like(g)) + (1 - b1) * g
            self.v[name] = b2 * self.v.get(name, torch.zeros_like(g)) + (1 - b2) * g * g
            m_hat = self.m[name] / (1 - b1**self.t)
            v_hat = self.v[name] / (1 - b2**self.t)
            new[name] = params[name] - self.lr * m_hat / (v_hat.sqrt() + self.eps)
        return new


def shuffled_rows(n: int, size: int, generator: torch.Generator) -> list[torch.Tensor]:
    """One pass over rows 0..n-1 in a random order, ``size`` at a time."""
    return list(torch.randperm(n, generator=generator).split(size))


# --------------------------------------------------------------------- TRPO
def conjugate_gradient(matvec, b: torch.Tensor, iterations: int, tolerance: float = 1e-10):
    """Solve ``A x = b`` (A symmetric positive definite, given as ``v -> A v``)
    by at most ``iterations`` conjugate-gradient steps, stopping once the
    squared residual is below ``tolerance``."""
    x, r, p = torch.zeros_like(b), b.clone(), b.clone()
    rr = r @ r
    for _ in range(iterations):
        if rr < tolerance:
            break
        ap = matvec(p)
        alpha = rr / (p @ ap)
        x, r = x + alpha * p, r - alpha * ap
        rr_new = r @ r
        p, rr = r + (rr_new / rr) * p, rr_new
    return x


def trpo_step(params: Params, obs, act, adv, s) -> tuple[Params, float, int, bool]:
    """One TRPO update of one member (Schulman et al. 2015) with settings ``s``.

    Returns ``(new params, mean KL of the accepted step, backtracks, accepted)``;
    a rejected step returns the old parameters, KL 0 and ``s.max_backtracks``
    (0 when the direction has no positive curvature and no step is tried).
    """
    theta0 = flatten(params).detach()

    def dist(theta):
        return policy_distribution(unflatten(theta, params), obs)

    with torch.no_grad():
        old = dist(theta0)
        old_logp = old.log_prob(act)

    def surrogate(theta):  # L(theta) = mean(pi_theta / pi_old * A)
        return (torch.exp(dist(theta).log_prob(act) - old_logp) * adv).mean()

    def mean_kl(theta):  # mean KL(pi_old || pi_theta)
        return policy_kl(old, dist(theta)).mean()

    def fisher(v):  # (Hessian of the mean KL at theta0 + damping I) v
        hv = torch.func.jvp(torch.func.grad(mean_kl), (theta0,), (v,))[1]
        return hv + s.cg_damping * v

    g = torch.func.grad(surrogate)(theta0)
    x = conjugate_gradient(fisher, g, s.cg_iterations)  # x = F^-1 g
    curvature = x @ fisher(x)
    if not (torch.isfinite(curvature) and curvature > 0):
        return params, 0.0, 0, False
    # The largest step whose quadratic model of the KL, step^T F step / 2, is max_kl:
    full_step = torch.sqrt(2 * s.max_kl / curvature) * x
    with torch.no_grad():
        before = surrogate(theta0)
        for k in range(s.max_backtracks):
            theta = theta0 + s.backtrack_ratio**k * full_step
            after, kl = surrogate(theta), mean_kl(theta)
            if kl <= s.max_kl and after > before and torch.isfinite(after):
                return unflatten(theta, params), kl.item(), k, True
    return params, 0.0, s.max_backtracks, False


# --------------------------------------------------------------------- PPO, BC, value fit
def ppo_update(params: Params, obs, act, adv, s, generator) -> tuple[Params, float]:
    """PPO's clipped-surrogate update of one member (Schulman et al. 2017):
    ``s.passes`` shuffled passes of Adam steps on
    ``-mean(min(rho A, clip(rho, 1 - eps, 1 + eps) A))``, rho = pi / pi_old.
    Returns the new parameters and the mean objective over the last pass."""
    with torch.no_grad():
        old_logp = policy_distribution(params, obs).log_prob(act)
    adam, total = Adam(s.lr), 0.0
    for _ in range(s.passes):
        total = 0.0
        for rows in shuffled_rows(len(obs), s.minibatch_size, generator):

            def loss(p, rows=rows):
                logp = policy_distribution(p, obs[rows]).log_prob(act[rows])
                rho, a = torch.exp(logp - old_logp[rows]), adv[rows]
                return -torch.min(rho * a, rho.clamp(1 - s.clip, 1 + s.clip) * a).mean()

            value_, grads = gradients(loss, params)
            params = adam.step(params, grads)
            total += -value_.item() * len(rows)
    return params, total / len(obs)


def behaviour_clone(params: Params, obs, act, s, generator) -> tuple[Params, list[float]]:
    """Behaviour cloning of one member: per pass, ``s.minibatches_per_epoch``
    shuffled minibatches (``ceil(N / count)`` rows each), one Adam step each
    on ``-mean log pi(act | obs)``. Returns the parameters and every step's loss."""
    size = max(1, math.ceil(len(obs) / s.minibatches_per_epoch))
    adam, losses = Adam(s.lr), []
    for _ in range(s.passes):
        for rows in shuffled_rows(len(obs), size, generator):

            def loss(p, rows=rows):
                return -policy_distribution(p, obs[rows]).log_prob(act[rows]).mean()

            value_, grads = gradients(loss, params)
            params = adam.step(params, grads)
            losses.append(value_.item())
    return params, losses


def fit_value(params: Params, obs, returns, s, generator) -> tuple[Params, float]:
    """The value regression of one member: ``s.passes`` shuffled passes of
    Adam steps on ``mean((V(obs) - returns)^2)``. Returns the parameters and
    the mean squared error over the last pass (each minibatch's loss before its step)."""
    adam, last = Adam(s.lr), 0.0
    for _ in range(s.passes):
        last = 0.0
        for rows in shuffled_rows(len(obs), s.minibatch_size, generator):

            def loss(p, rows=rows):
                return (value(p, obs[rows]) - returns[rows]).square().mean()

            value_, grads = gradients(loss, params)
            params = adam.step(params, grads)
            last += value_.item() * len(rows)
    return params, last / len(obs)


# --------------------------------------------------------------------- dynamics
def soft_clamp(x, low, high):
    """Bend ``x`` smoothly into (low, high):
    ``low + softplus(high - softplus(high - x) - low)``."""
    return low + F.softplus(high - F.softplus(high - x) - low)


def dynamics_heads(params: Params, buffers: Params, x: torch.Tensor):
    """The model's mean and bounded log-variance of the standardised target at
    inputs ``x = [obs, encoded act]`` (N, in): a ReLU body (activated after its
    last layer too) and two linear heads."""
    z = (x - buffers["input_mean"]) / buffers["input_std"]
    h = mlp(params, "body.", z, torch.relu, last=True)
    raw_log_var = mlp(params, "log_var_head.", h)
    log_var = soft_clamp(raw_log_var, buffers["log_var_low"], buffers["log_var_high"])
    return mlp(params, "mean_head.", h), log_var


def dynamics_distribution(params: Params, buffers: Params, obs, act_encoded, predict_delta):
    """P(s' | s, a) in observation units: ``N(mu_t + sd_t * mean (+ s), (sd_t e^(lv/2))^2)``."""
    mean, log_var = dynamics_heads(params, buffers, torch.cat([obs, act_encoded], dim=-1))
    mean = buffers["target_mean"] + buffers["target_std"] * mean
    if predict_delta:
        mean = mean + obs
    std = buffers["target_std"] * torch.exp(0.5 * log_var)
    return Independent(Normal(mean, std, validate_args=False), 1)


def column_stats(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Column means and population standard deviations; a column whose
    deviation is below 1e-6 keeps a deviation of 1 (left unscaled)."""
    mean = x.mean(dim=0)
    std = (x - mean).square().mean(dim=0).sqrt()
    return mean, torch.where(std < 1e-6, torch.ones_like(std), std)


class DynamicsMember:
    """One member's Gaussian dynamics model and its fit, from the equations.

    ``fit`` appends the transitions to the replay (in arrival order), recomputes
    the standardisation statistics if the settings ask for them, and takes
    ``steps_per_fit`` Adam steps on the mean Gaussian NLL of the standardised
    targets: of the whole replay while it holds at most ``minibatch_size`` rows,
    else of ``minibatch_size`` rows drawn with replacement by ``generator``.
    """

    def __init__(self, params: Params, buffers: Params, settings, generator, discrete: bool):
        self.params, self.buffers, self.s = params, buffers, settings
        self.generator, self.discrete = generator, discrete
        self.obs_dim = buffers["target_mean"].shape[0]
        self.inputs = torch.zeros(0, buffers["input_mean"].shape[0])
        self.targets = torch.zeros(0, self.obs_dim)
        self.adam = Adam(settings.lr)

    def encode(self, act: torch.Tensor) -> torch.Tensor:
        """Discrete actions one-hot, continuous ones as (N, act_dim) floats."""
        act_dim = self.inputs.shape[1] - self.obs_dim
        if self.discrete:
            return F.one_hot(act.long(), act_dim).float()
        return act.reshape(-1, act_dim)

    def fit(self, obs, act, next_obs) -> list[float]:
        s, b = self.s, self.buffers
        target = next_obs - obs if s.predict_delta else next_obs
        self.inputs = torch.cat([self.inputs, torch.cat([obs, self.encode(act)], dim=1)])
        self.targets = torch.cat([self.targets, target])
        if s.standardise:
            b["input_mean"], b["input_std"] = column_stats(self.inputs)
            if self.discrete:  # one-hot columns are left as they are
                b["input_mean"][self.obs_dim :], b["input_std"][self.obs_dim :] = 0.0, 1.0
            b["target_mean"], b["target_std"] = column_stats(self.targets)
        if s.fresh_optimizer:
            self.adam = Adam(s.lr)
        log_scale = b["target_std"].log().sum().item()  # standardised NLL -> observation units
        losses = []
        for _ in range(s.steps_per_fit):
            x, y = self.inputs, self.targets
            if len(x) > s.minibatch_size:
                rows = torch.randint(len(x), (s.minibatch_size,), generator=self.generator)
                x, y = x[rows], y[rows]

            def loss(p, x=x, y=y):
                mean, log_var = dynamics_heads(p, b, x)
                y_std_units = (y - b["target_mean"]) / b["target_std"]
                return -gaussian_log_density(mean, (0.5 * log_var).exp(), y_std_units).mean()

            value_, grads = gradients(loss, self.params)
            self.params = self.adam.step(self.params, grads)
            losses.append(value_.item() + log_scale)
        return losses


# --------------------------------------------------------------------- shaped reward
def gaussian_log_density(mean, std, x):
    """``log N(x; mean, diag(std^2))`` summed over the last axis."""
    return -(((x - mean) / std).square() / 2 + std.log() + math.log(2 * math.pi) / 2).sum(-1)


def gaussian_kl(mean_p, std_p, mean_q, std_q):
    """KL(N_p || N_q) of diagonal Gaussians, in closed form, summed over the last axis."""
    var_p, var_q = std_p.square(), std_q.square()
    return 0.5 * ((var_p + (mean_p - mean_q).square()) / var_q - 1 + (var_q / var_p).log()).sum(-1)


def shaped_reward(teacher, student, next_obs, reward, eta0_teacher, eta_student, noise=None):
    """The Teacher's reward for one member's N transitions:
    ``r + eta_T * (-log P_T(s' | s, a)) - eta_S * KL(P_T || P_S)`` with
    ``eta_T = eta0_T / max(1, mean r)``. ``teacher``/``student`` are the two
    models' predicted distributions at (s, a). With ``noise``, (k, N, obs_dim)
    standard normals, the KL is estimated as ``mean_k [log P_T(x_k) - log P_S(x_k)]``
    at ``x_k = mu_T + sd_T * noise_k``.

    Returns ``(shaped reward, teacher surprise, student surprise)``, each (N,).
    """
    mu_t, sd_t = teacher.base_dist.loc, teacher.base_dist.scale
    eta_teacher = eta0_teacher / max(1.0, reward.double().mean().item())
    surprise_t = -gaussian_log_density(mu_t, sd_t, next_obs)
    shaped = reward + eta_teacher * surprise_t
    mu_s, sd_s = student.base_dist.loc, student.base_dist.scale
    if noise is None:
        surprise_s = gaussian_kl(mu_t, sd_t, mu_s, sd_s)
    else:
        x = mu_t + sd_t * noise
        log_ratio = gaussian_log_density(mu_t, sd_t, x) - gaussian_log_density(mu_s, sd_s, x)
        surprise_s = log_ratio.mean(dim=0)
    return shaped - eta_student * surprise_s, surprise_t, surprise_s
