"""Watching trained agents: saved policies rolled out and turned into animations.

A run folder keeps its trained policies under ``policies/``
(``teacher_final.pt``, ``student_final.pt``, and the Teacher snapshots
``teacher_epoch<N>.pt`` of some runs). :func:`load_policy` rebuilds the
network from the run's ``config.json`` and loads one of them;
:func:`rollout` runs it for one episode in the agent's own environment
(the Teacher's or the Student's keyword arguments, every knob) with
``render_mode="rgb_array"``, taking frames from MuJoCo's renderer
(HalfCheetah, headless through ``MUJOCO_GL=egl``) or from the classic
environments' own drawing; :func:`animate` turns frames into an animated
WebP or GIF (Pillow) that a page embeds as a data URI, so it plays offline.
:func:`side_by_side` puts a Teacher beside its Student, each labelled.

Rollouts are deterministic by default: the Gaussian policy's mean action
(clipped to the action bounds, as the environment would) and the categorical
policy's most likely action, so an animation shows what the policy prefers
rather than one random draw of its exploration noise. With
``deterministic=False`` each action is drawn from the policy, as in training,
from a generator seeded by the episode's seed: the same draws as
:func:`surprise_lib.analysis.replay` with that seed.

Runs made before the runner kept final policies can get them back with
:func:`restore_final_policies`: it trains the run again from its
``config.json`` and writes the policies only if the new history equals the
committed one.
"""

from __future__ import annotations

import base64
import html
import io
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "Animation",
    "Episode",
    "HistoryMismatch",
    "animate",
    "load_policy",
    "panels",
    "restore_final_policies",
    "rollout",
    "saved_runs",
    "side_by_side",
    "watch",
]

AGENTS = ("teacher", "student")
FORMATS = {"webp": "image/webp", "gif": "image/gif"}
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
    ``run_dir``, and the run's :class:`~surprise_lib.teaching.TeachingConfig`.

    ``epoch=None`` loads the final policy (``policies/<agent>_final.pt``);
    an integer loads the Teacher's snapshot ``policies/teacher_epoch<epoch>.pt``.
    The network is rebuilt from ``config.json`` (the Teacher's or the Student's
    hidden sizes) and the weights are read with ``weights_only=True``.
    (:func:`surprise_lib.analysis.replay` rebuilds a Teacher snapshot the same
    way for its sampled replays.)
    """
    import gymnasium as gym
    import torch

    from surprise_lib import results
    from surprise_lib.policies import make_policy

    run_dir = Path(run_dir)
    path = _policy_file(run_dir, agent, epoch)
    if not path.exists():
        folder = run_dir / "policies"
        saved = sorted(p.name for p in folder.glob("*.pt")) if folder.is_dir() else []
        raise FileNotFoundError(
            f"{run_dir}: no saved policy {path.relative_to(run_dir).as_posix()} "
            f"(looked for {path.name} in {folder}; saved there: "
            f"{', '.join(saved) or 'nothing'}). Runs made before final policies were "
            "kept can get them back with surprise_lib.render.restore_final_policies."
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


def _deterministic(policy) -> Any:
    """``obs (obs_dim,) -> action``: the mean (Gaussian) or the most likely
    action (categorical) of ``policy``; a plain function ``obs -> action``
    (a hand-written controller) is used as it is."""
    import torch

    from surprise_lib.policies import CategoricalPolicy, GaussianPolicy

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


@dataclass
class Episode:
    """One rendered episode: its frames (``(H, W, 3)`` uint8, one per kept
    step, the first after the reset), the environment steps it lasted, its
    extrinsic return, and whether it *terminated* (left the track, reached the
    goal, tipped over its head limit) rather than ran out of time or steps."""

    frames: list[np.ndarray]
    steps: int
    total_reward: float
    terminated: bool
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    #: The step count and the return so far at each kept frame.
    frame_steps: list[int] = field(default_factory=list)
    frame_returns: list[float] = field(default_factory=list)
    #: The action applied at every step (its first component), as in
    #: :func:`surprise_lib.analysis.replay`'s ``action`` column.
    actions: list[float] = field(default_factory=list)


def _size(name: str, value: Any, low: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < low:
        raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
    return int(value)


def rollout(
    policy,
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
    import gymnasium as gym
    import torch
    from PIL import Image

    from surprise_lib.envs import HALFCHEETAH
    from surprise_lib.rollout import action_sampler, env_action

    frame_every = _size("frame_every", frame_every)
    width = _size("width", width, 16)
    if max_steps is not None:
        max_steps = _size("max_steps", max_steps)
    kwargs = dict(env_kwargs or {})
    make = dict(kwargs, render_mode="rgb_array")
    if env_id == HALFCHEETAH:
        make.update(width=width, height=width * 3 // 4)
    env = gym.make(env_id, **make)
    if deterministic or not isinstance(policy, torch.nn.Module):
        act = _deterministic(policy)
    else:
        draw = action_sampler(policy, np.random.default_rng(seed))
        act = lambda obs: draw(obs[None])[0]  # noqa: E731

    def frame() -> np.ndarray:
        image = np.asarray(env.render())
        if image.shape[1] != width:
            height = round(image.shape[0] * width / image.shape[1])
            image = np.asarray(Image.fromarray(image).resize((width, height), Image.LANCZOS))
        return image

    try:
        obs, _ = env.reset(seed=seed)
        frames, steps, total, terminated, done = [frame()], 0, 0.0, False, False
        frame_steps, frame_returns, actions = [0], [0.0], []
        while not done and (max_steps is None or steps < max_steps):
            action = env_action(act(obs.astype(np.float32)), env.action_space)
            actions.append(float(np.ravel(action)[0]))
            obs, reward, terminated, truncated, _ = env.step(action)
            steps, total, done = steps + 1, total + float(reward), terminated or truncated
            last = done or (max_steps is not None and steps >= max_steps)
            if steps % frame_every == 0 or last:
                frames.append(frame())
                frame_steps.append(steps)
                frame_returns.append(total)
    finally:
        env.close()
    return Episode(
        frames, steps, total, bool(terminated), kwargs, frame_steps, frame_returns, actions
    )


@dataclass
class Animation:
    """An encoded animation; shows itself in a notebook (``_repr_html_``) as an
    ``<img>`` with a data URI, so a built page plays it offline."""

    data: bytes = field(repr=False)
    format: str
    width: int
    height: int
    n_frames: int
    fps: float
    alt: str = field(repr=False)
    episodes: list[Episode] = field(default_factory=list, repr=False)

    def __repr__(self) -> str:
        # A notebook stores this beside the HTML: keep it one short line.
        return (
            f"<{self.format} animation, {self.width} x {self.height} px, "
            f"{self.n_frames} frames, {len(self.data) / 1000:.0f} kB>"
        )

    @property
    def mime(self) -> str:
        return FORMATS[self.format]

    def data_uri(self) -> str:
        return f"data:{self.mime};base64,{base64.b64encode(self.data).decode('ascii')}"

    def html(self, display_width: int | None = None) -> str:
        """An ``<img>`` tag; ``display_width`` (CSS pixels, default the frame
        width) sets its largest displayed width, never more than the column."""
        shown = display_width or self.width
        return (
            f'<img class="agent-animation" src="{self.data_uri()}" '
            f'alt="{html.escape(self.alt, quote=True)}" width="{self.width}" '
            f'height="{self.height}" style="max-width:min(100%,{shown}px);height:auto">'
        )

    def _repr_html_(self) -> str:
        return self.html()

    def save(self, path: str | Path) -> Path:
        """Write the encoded file (``.webp`` or ``.gif``); returns the path."""
        path = Path(path)
        path.write_bytes(self.data)
        return path


def animate(
    frames: Sequence[np.ndarray],
    *,
    fps: float = 25.0,
    format: str = "webp",
    quality: int = 60,
    alt: str = "an animation",
    hold_last_s: float = 1.0,
) -> Animation:
    """Encode ``frames`` (each ``(H, W, 3)`` uint8, all one size) as an animated
    WebP (lossy, ``quality`` 0-100) or GIF (a 64-colour palette); the last frame
    is held ``hold_last_s`` seconds before the animation loops."""
    from PIL import Image

    if format not in FORMATS:
        raise ValueError(f"format must be one of {', '.join(FORMATS)}, got {format!r}")
    if not frames:
        raise ValueError("frames is empty; an animation needs at least one frame")
    shapes = {np.shape(f) for f in frames}
    if len(shapes) != 1 or len(next(iter(shapes))) != 3 or next(iter(shapes))[2] != 3:
        raise ValueError(f"frames must all be (H, W, 3) arrays of one size, got {sorted(shapes)}")
    if not (isinstance(fps, int | float) and fps > 0):
        raise ValueError(f"fps must be a positive number, got {fps!r}")
    images = [Image.fromarray(np.asarray(f, dtype=np.uint8)) for f in frames]
    step_ms = round(1000 / fps)
    durations = [step_ms] * len(images)
    durations[-1] += round(1000 * max(0.0, hold_last_s))
    buffer = io.BytesIO()
    if format == "gif":
        images = [im.quantize(64, method=Image.Quantize.MEDIANCUT) for im in images]
        images[0].save(
            buffer,
            format="GIF",
            save_all=True,
            append_images=images[1:],
            duration=durations,
            loop=0,
            optimize=True,
        )
    else:
        images[0].save(
            buffer,
            format="WEBP",
            save_all=True,
            append_images=images[1:],
            duration=durations,
            loop=0,
            quality=quality,
            method=4,
        )
    height, width = next(iter(shapes))[:2]
    return Animation(buffer.getvalue(), format, width, height, len(images), fps, alt)


def _font(size: int):
    from PIL import ImageFont

    return ImageFont.load_default(size=size)


def _panel(frame: np.ndarray, title: str, status: str, ended: bool) -> np.ndarray:
    """``frame`` with a white strip above holding ``title`` and ``status``;
    greyed out once the episode has ``ended``."""
    from PIL import Image, ImageDraw

    image = Image.fromarray(frame)
    if ended:
        image = Image.blend(image, Image.new("RGB", image.size, (255, 255, 255)), 0.55)
    size = max(11, frame.shape[1] // 22)
    strip = 2 * size + 10
    canvas = Image.new("RGB", (image.width, image.height + strip), (255, 255, 255))
    canvas.paste(image, (0, strip))
    draw = ImageDraw.Draw(canvas)
    draw.text((4, 2), title, fill=(0, 0, 0), font=_font(size))
    draw.text((4, size + 6), status, fill=(70, 70, 70), font=_font(size - 1))
    return np.asarray(canvas)


def _knobs(kwargs: dict[str, Any]) -> str:
    return ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in sorted(kwargs.items())) or "default"


def panels(
    episodes: Sequence[Episode],
    labels: Sequence[str],
    *,
    task: str,
    fps: float = 25.0,
    format: str = "webp",
    quality: int = 60,
) -> Animation:
    """Episodes side by side, each panel titled with its label and its
    environment's knobs and counting steps and return; a panel whose episode
    has ended holds its last frame, greyed, while another goes on. ``task``
    names the environment in the alt text."""
    if len(episodes) != len(labels) or not episodes:
        raise ValueError(
            f"need one label per episode, got {len(episodes)} episodes and {len(labels)} labels"
        )
    heights = {ep.frames[0].shape[0] for ep in episodes}
    if len(heights) != 1:
        raise ValueError(f"episodes must be rendered at one size, got heights {sorted(heights)}")
    titles = [
        f"{name} ({_knobs(ep.env_kwargs)})" for name, ep in zip(labels, episodes, strict=True)
    ]
    length = max(len(ep.frames) for ep in episodes)
    frames = []
    for i in range(length):
        row = []
        for title, ep in zip(titles, episodes, strict=True):
            k = min(i, len(ep.frames) - 1)
            over = k == len(ep.frames) - 1
            status = f"step {ep.frame_steps[k]}, return {ep.frame_returns[k]:g}"
            if over and ep.terminated:
                status = f"episode over at step {ep.steps}, return {ep.total_reward:g}"
            row.append(_panel(ep.frames[k], title, status, over and i < length - 1))
        frames.append(np.concatenate(row, axis=1))
    sides = (
        ["on the left", "on the right"]
        if len(episodes) == 2
        else [f"in panel {i + 1}" for i in range(len(episodes))]
    )
    described = "; ".join(
        f"{name} ({_knobs(ep.env_kwargs)}) {side}: {ep.steps} steps, return "
        f"{ep.total_reward:g}" + (", episode terminated" if ep.terminated else "")
        for name, ep, side in zip(labels, episodes, sides, strict=True)
    )
    alt = f"Animation of {task}, from the same start: {described}."
    anim = animate(frames, fps=fps, format=format, quality=quality, alt=alt)
    anim.episodes = list(episodes)
    return anim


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
    :func:`rollout` and :func:`animate`; ``width`` is each panel's."""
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


# ---------------------------------------------------------------- restoring runs


class HistoryMismatch(ValueError):
    """The retrained history differs from the committed one; nothing was written."""


def _csv_value(value: Any) -> float:
    """A number as ``history.csv`` holds it (10 significant digits)."""
    value = float(value)
    return value if np.isnan(value) else float(f"{value:.10g}")


def restore_final_policies(
    run_dir: str | Path, *, progress: bool = False, stop_at_difference: bool = True
) -> dict[str, Any]:
    """Train the finished run in ``run_dir`` again from its ``config.json`` and,
    only if every epoch's row equals its committed ``history.csv`` on every
    column but ``wall_time_s`` (as the CSV holds them, 10 significant digits,
    NaN equal to NaN), write ``policies/teacher_final.pt`` and, for runs with a
    Student, ``student_final.pt``, and ``policies/restored.json`` saying how.

    Float results can differ across CPUs and library versions; then nothing is
    written and :class:`HistoryMismatch` names the first epoch that differs,
    its column and the largest difference in that row (with
    ``stop_at_difference=False`` the run goes on and the largest difference
    over the whole history is reported). Returns a report: the files written,
    epochs checked, the retraining's wall time, this machine's CPU and the
    run's recorded one.
    """
    import time

    import torch

    from surprise_lib import results
    from surprise_lib.teaching import TeachingLoop

    run_dir = Path(run_dir)
    manifest = results.read_manifest(run_dir)
    if manifest["status"] != "done":
        raise ValueError(
            f"{run_dir}: status {manifest['status']!r}; only a finished run "
            "(status 'done') can be restored"
        )
    config = results.read_config(run_dir, manifest)
    committed = results.read_history(run_dir, manifest)
    columns = [c for c in committed.columns if c != "wall_time_s"]
    previous_threads = torch.get_num_threads()
    torch.set_num_threads(1)
    start = time.perf_counter()
    worst: tuple[float, int, str] | None = None
    try:
        loop = TeachingLoop(config)
        for epoch in range(len(committed)):
            row = loop.epoch()
            want = committed.iloc[epoch]
            for column in columns:
                a, b = _csv_value(row.get(column, float("nan"))), _csv_value(want[column])
                if a == b or (np.isnan(a) and np.isnan(b)):
                    continue
                gap = float("inf") if np.isnan(a) != np.isnan(b) else abs(a - b)
                if worst is None or gap > worst[0]:
                    worst = (gap, epoch, column)
            if worst is not None and stop_at_difference:
                break
            if progress:
                print(f"\r{run_dir.name}: epoch {epoch + 1}/{len(committed)} matches", end="")
    finally:
        torch.set_num_threads(previous_threads)
    seconds = time.perf_counter() - start
    if worst is not None:
        gap, epoch, column = worst
        raise HistoryMismatch(
            f"{run_dir}: the retrained history differs from history.csv (first at epoch "
            f"{epoch}; largest difference {gap:.3g} in column {column!r}"
            f"{' of that epoch' if stop_at_difference else ''}); recorded on "
            f"{manifest.get('cpu')!r}, retrained on {results._cpu()!r}; nothing written"
        )
    written = [_write_policy(run_dir, "teacher_final", loop.teacher.policy)]
    if loop.student is not None:
        written.append(_write_policy(run_dir, "student_final", loop.student))
    report = {
        "restored_by": "surprise_lib.render.restore_final_policies",
        "files": written,
        "epochs_checked": len(committed),
        "columns_checked": columns,
        "history_sha256": manifest.get("history_sha256"),
        "code_fingerprint": results.code_fingerprint(),
        "recorded_cpu": manifest.get("cpu"),
        "cpu": results._cpu(),
        "retrain_seconds": round(seconds, 1),
        "date": results.now(),
    }
    (run_dir / "policies" / "restored.json").write_text(
        json.dumps(report, indent=1) + "\n", encoding="utf8"
    )
    return report


def _write_policy(run_dir: Path, name: str, policy) -> str:
    import torch

    folder = run_dir / "policies"
    folder.mkdir(exist_ok=True)
    buffer = io.BytesIO()
    torch.save(policy.state_dict(), buffer)
    (folder / f"{name}.pt").write_bytes(buffer.getvalue())
    return f"{name}.pt"
