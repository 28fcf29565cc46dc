"""Watching trained agents: saved policies rolled out and turned into animations.

A run folder keeps its trained policies under ``policies/``
(``teacher_final.pt``, ``student_final.pt``, and the Teacher snapshots
``teacher_epoch<N>.pt`` of some runs). :func:`load_policy` rebuilds the
network from the run's ``config.json`` and loads one of them;
:func:`rollout` runs it for one episode in the agent's own environment
(the Teacher's or the Student's keyword arguments, every knob) with
``render_mode="rgb_array"``, taking frames from MuJoCo's renderer
(HalfCheetah, headless through ``MUJOCO_GL=egl``) or from the classic
environments' own drawing, into an :class:`~surprise_lib.chapters.animation.Episode`;
:func:`watch` shows one saved agent and :func:`side_by_side` a Teacher beside
its Student, each labelled, as :func:`surprise_lib.chapters.animation.panels`: an
animated WebP or GIF that a page embeds as a data URI, so it plays offline.

Rollouts are deterministic by default: the Gaussian policy's mean action
(clipped to the action bounds, as the environment would) and the categorical
policy's most likely action, so an animation shows what the policy prefers
rather than one random draw of its exploration noise. With
``deterministic=False`` each action is drawn from the policy, as in training,
from a generator seeded by the episode's seed: the same draws as
:func:`surprise_lib.analysis.verdicts.replay` with that seed.

Runs made before the runner kept final policies can get them back with
:func:`surprise_lib.experiments.restore.restore_final_policies`.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

# Made in surprise_lib.chapters.animation; named here too because the chapters call
# render.panels and rollout, watch and side_by_side return these.
from surprise_lib.chapters.animation import Animation, Episode, panels

__all__ = [
    "Animation",
    "Episode",
    "load_policy",
    "panels",
    "rollout",
    "saved_runs",
    "side_by_side",
    "watch",
]

AGENTS = ("teacher", "student")
#: What :func:`side_by_side` calls each method's Teacher (the book's names).
TEACHER_NAMES = {
    "ours": "balancing Teacher",
    "surprise": "surprise-maximising Teacher",
    "trpo": "TRPO Teacher",
    "ppo": "PPO Teacher",
}


def _policy_file(run_dir: Path, agent: str, epoch: int | None) -> Path:
    if agent not in AGENTS:
        raise ValueError(f"agent must be one of {', '.join(AGENTS)}, got {agent!r}")
    if epoch is not None and agent != "teacher":
        raise ValueError(
            f"only the Teacher has per-epoch snapshots; got epoch={epoch!r} "
            f"for agent {agent!r} (allowed: epoch=None)"
        )
    name = f"{agent}_final.pt" if epoch is None else f"teacher_epoch{epoch}.pt"
    return run_dir / "policies" / name


def load_policy(
    run_dir: str | Path, agent: str = "teacher", epoch: int | None = None
) -> tuple[Any, Any]:
    """The policy network of ``agent`` ("teacher" or "student") saved in
    ``run_dir``, and the run's :class:`~surprise_lib.engine.teaching.TeachingConfig`.

    ``epoch=None`` loads the final policy (``policies/<agent>_final.pt``);
    an integer loads the Teacher's snapshot ``policies/teacher_epoch<epoch>.pt``.
    The network is rebuilt from ``config.json`` (the Teacher's or the Student's
    hidden sizes) and the weights are read with ``weights_only=True``.
    (:func:`surprise_lib.analysis.verdicts.replay` rebuilds a Teacher snapshot the same
    way for its sampled replays.)
    """
    import gymnasium as gym
    import torch

    from surprise_lib.experiments import results
    from surprise_lib.learning.policies import make_policy

    run_dir = Path(run_dir)
    path = _policy_file(run_dir, agent, epoch)
    if not path.exists():
        folder = run_dir / "policies"
        saved = sorted(p.name for p in folder.glob("*.pt")) if folder.is_dir() else []
        raise FileNotFoundError(
            f"{run_dir}: no saved policy {path.relative_to(run_dir).as_posix()} "
            f"(looked for {path.name} in {folder}; saved there: "
            f"{', '.join(saved) or 'nothing'}). Runs made before final policies were "
            "kept can get them back with surprise_lib.experiments.restore.restore_final_policies."
        )
    config = results.read_config(run_dir)
    kwargs = config.teacher_env_kwargs if agent == "teacher" else config.student_env_kwargs
    env = gym.make(config.env_id, **kwargs)
    hidden = config.teacher.policy_hidden if agent == "teacher" else config.student.policy_hidden
    policy = make_policy(env.observation_space, env.action_space, hidden)
    env.close()
    policy.load_state_dict(torch.load(path, weights_only=True))
    policy.eval()
    return policy, config


def saved_runs(
    results_dir: str | Path,
    experiment: str,
    method: str | None = None,
    variant: str | None = None,
    agents: Sequence[str] = AGENTS,
) -> list[Path]:
    """The finished run folders ``results_dir/<experiment>/<method>/<variant>/seed<k>``
    that keep the final policy of every one of ``agents``, the variant
    ``default`` first, then by variant name and seed number."""
    root = Path(results_dir) / experiment
    found = []
    for folder in root.glob(f"{method or '*'}/{variant or '*'}/seed*"):
        if not all((folder / "policies" / f"{a}_final.pt").is_file() for a in agents):
            continue
        try:
            seed = int(folder.name.removeprefix("seed"))
        except ValueError:
            continue
        found.append((folder.parent.name != "default", folder.parent.name, seed, folder))
    return [folder for *_, folder in sorted(found)]


def _deterministic(policy: Any) -> Any:
    """``obs (obs_dim,) -> action``: the mean (Gaussian) or the most likely
    action (categorical) of ``policy``; a plain function ``obs -> action``
    (a hand-written controller) is used as it is."""
    import torch

    from surprise_lib.learning.policies import CategoricalPolicy, GaussianPolicy

    if isinstance(policy, GaussianPolicy):
        net, discrete = policy.mean_net, False
    elif isinstance(policy, CategoricalPolicy):
        net, discrete = policy.logits_net, True
    elif callable(policy) and not isinstance(policy, torch.nn.Module):
        return policy  # a hand-written controller, obs -> action
    else:
        raise TypeError(
            f"policy must be a GaussianPolicy or CategoricalPolicy, got {type(policy).__name__}"
        )

    def act(obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            out = net(torch.as_tensor(obs, dtype=torch.float32)[None])[0].numpy()
        return np.int64(out.argmax()) if discrete else out

    return act


def _size(name: str, value: Any, low: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < low:
        raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
    return int(value)


def rollout(
    policy: Any,
    env_id: str,
    env_kwargs: dict[str, Any] | None = None,
    *,
    seed: int = 0,
    max_steps: int | None = None,
    frame_every: int = 2,
    width: int = 320,
    deterministic: bool = True,
) -> Episode:
    """One episode of ``policy`` (a saved policy network, see
    :func:`load_policy`, or a function ``obs -> action``) in
    ``gym.make(env_id, **env_kwargs)``, rendered as ``rgb_array`` frames.

    Args:
        seed: the reset's seed (the start state).
        max_steps: stop after this many steps (None: the episode's own end,
            at most its 500-step time limit).
        frame_every: keep every k-th frame (2 halves the file; the last
            step's frame is always kept).
        width: frames are scaled to this width in pixels, the height in
            proportion (MuJoCo renders at that size directly).
        deterministic: True takes the policy's mean or most likely action;
            False draws each action from the policy, as in training, with a
            generator seeded by ``seed`` (some policies, such as MountainCar's
            bang-bang Teachers, reach the goal only with their noise).
    """
    frame_every = _size("frame_every", frame_every)
    width = _size("width", width, 16)
    if max_steps is not None:
        max_steps = _size("max_steps", max_steps)
    kwargs = dict(env_kwargs or {})
    env = _render_env(env_id, kwargs, width)
    act = _actor(policy, deterministic, seed)
    try:
        episode = _play(env, act, seed, max_steps, frame_every, width)
        # the knobs it ran with, as the environment holds them (a whole frame
        # skip of 1.0 read from a config is the integer 1), for the panel's title
        episode.env_kwargs = {k: getattr(env.unwrapped, k, v) for k, v in kwargs.items()}
    finally:
        env.close()
    return episode


def _render_env(env_id: str, kwargs: dict[str, Any], width: int) -> Any:
    """``gym.make(env_id, **kwargs)`` drawing ``rgb_array`` frames; MuJoCo
    renders at the frame size directly (4:3), so nothing is rescaled."""
    import gymnasium as gym

    from surprise_lib.envs import HALFCHEETAH

    make = dict(kwargs, render_mode="rgb_array")
    if env_id == HALFCHEETAH:
        make.update(width=width, height=width * 3 // 4)
    return gym.make(env_id, **make)


def _actor(policy: Any, deterministic: bool, seed: int) -> Any:
    """``obs (obs_dim,) -> action``: the policy's preferred action, or (for a
    network with ``deterministic=False``) a draw from a generator seeded by
    ``seed``, the draws :func:`surprise_lib.analysis.verdicts.replay` makes."""
    import torch

    from surprise_lib.engine.rollout import action_sampler

    # A hand-written controller has no noise to draw from.
    if deterministic or not isinstance(policy, torch.nn.Module):
        return _deterministic(policy)
    draw = action_sampler(policy, np.random.default_rng(seed))
    return lambda obs: draw(obs[None])[0]


def _frame(env: Any, width: int) -> np.ndarray:
    """The environment's current picture, scaled to ``width`` pixels wide
    (the classic environments draw at their own size)."""
    from PIL import Image

    image = np.asarray(env.render())
    if image.shape[1] != width:
        height = round(image.shape[0] * width / image.shape[1])
        image = np.asarray(Image.fromarray(image).resize((width, height), Image.LANCZOS))
    return image


def _play(
    env: Any, act: Any, seed: int, max_steps: int | None, frame_every: int, width: int
) -> Episode:
    """Run one episode of ``act`` in ``env`` from ``reset(seed=seed)``,
    keeping every ``frame_every``-th frame and always the last one."""
    from surprise_lib.engine.rollout import env_action

    obs, _ = env.reset(seed=seed)
    frames, steps, total, terminated, done = [_frame(env, width)], 0, 0.0, False, False
    frame_steps, frame_returns, actions = [0], [0.0], []
    while not done and (max_steps is None or steps < max_steps):
        action = env_action(act(obs.astype(np.float32)), env.action_space)
        actions.append(float(np.ravel(action)[0]))
        obs, reward, terminated, truncated, _ = env.step(action)
        steps, total, done = steps + 1, total + float(reward), terminated or truncated
        last = done or (max_steps is not None and steps >= max_steps)
        if steps % frame_every == 0 or last:
            frames.append(_frame(env, width))
            frame_steps.append(steps)
            frame_returns.append(total)
    return Episode(
        frames=frames,
        steps=steps,
        total_reward=total,
        terminated=bool(terminated),
        frame_steps=frame_steps,
        frame_returns=frame_returns,
        actions=actions,
    )


def side_by_side(
    run_dir: str | Path,
    *,
    epoch: int | None = None,
    seed: int = 0,
    max_steps: int | None = None,
    frame_every: int = 2,
    width: int = 300,
    fps: float = 25.0,
    format: str = "webp",
    quality: int = 60,
    labels: tuple[str, str] | None = None,
    deterministic: bool = True,
) -> Animation:
    """The run's trained Teacher, in its environment, beside its Student, in
    the Student's, from the same start (``seed``), as :func:`panels`.
    ``epoch`` picks a Teacher snapshot instead of the final Teacher (the
    Student is always the final one); ``labels`` default to the method's
    Teacher (:data:`TEACHER_NAMES`) and "its Student". Other arguments as in
    :func:`rollout` and :func:`~surprise_lib.chapters.animation.animate`; ``width`` is
    each panel's."""
    run_dir = Path(run_dir)
    teacher, config = load_policy(run_dir, "teacher", epoch)
    student, _ = load_policy(run_dir, "student")
    agents = [(teacher, config.teacher_env_kwargs), (student, config.student_env_kwargs)]
    runs = [
        rollout(
            policy,
            config.env_id,
            kwargs,
            seed=seed,
            max_steps=max_steps,
            frame_every=frame_every,
            width=width,
            deterministic=deterministic,
        )
        for policy, kwargs in agents
    ]
    if labels is None:
        labels = (TEACHER_NAMES.get(config.method, "Teacher"), "its Student")
    task = config.env_id.split("/")[-1]
    return panels(runs, labels, task=task, fps=fps, format=format, quality=quality)


def watch(
    run_dir: str | Path,
    agent: str = "teacher",
    *,
    epoch: int | None = None,
    env_kwargs: dict[str, Any] | None = None,
    label: str | None = None,
    seed: int = 0,
    max_steps: int | None = None,
    frame_every: int = 2,
    width: int = 360,
    fps: float = 25.0,
    format: str = "webp",
    quality: int = 60,
    deterministic: bool = True,
) -> Animation:
    """One saved agent of ``run_dir`` (:func:`load_policy`) for one episode in
    its own environment (or in ``env_kwargs``, to set it somewhere else),
    labelled, as :func:`panels` with one panel."""
    policy, config = load_policy(run_dir, agent, epoch)
    if env_kwargs is None:
        env_kwargs = config.teacher_env_kwargs if agent == "teacher" else config.student_env_kwargs
    episode = rollout(
        policy,
        config.env_id,
        env_kwargs,
        seed=seed,
        max_steps=max_steps,
        frame_every=frame_every,
        width=width,
        deterministic=deterministic,
    )
    if label is None:
        label = TEACHER_NAMES.get(config.method, "Teacher") if agent == "teacher" else "Student"
        if epoch is not None:
            label = f"{label}, epoch {epoch}"
    task = config.env_id.split("/")[-1]
    return panels([episode], [label], task=task, fps=fps, format=format, quality=quality)
