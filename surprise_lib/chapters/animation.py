"""Frames into animations: a rendered episode, its panels, an embeddable file.

An :class:`Episode` holds the frames of one rendered episode and what a
caption needs (steps, return, whether it terminated, its environment's
knobs); :func:`surprise_lib.chapters.render.rollout` makes one. :func:`panels` puts
episodes side by side, each titled and counting steps and return, and
:func:`animate` encodes frames as an animated WebP or GIF (Pillow). The
:class:`Animation` shows itself in a notebook as an ``<img>`` with a data URI,
so a built page plays it offline. Nothing here needs gymnasium or torch.
"""

from __future__ import annotations

import base64
import html
import io
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["Animation", "Episode", "animate", "panels"]

FORMATS = {"webp": "image/webp", "gif": "image/gif"}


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
    #: :func:`surprise_lib.analysis.verdicts.replay`'s ``action`` column.
    actions: list[float] = field(default_factory=list)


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
    if format == "gif":  # GIF holds 256 colours at most: pick them per frame
        images = [im.quantize(64, method=Image.Quantize.MEDIANCUT) for im in images]
        encoder = {"format": "GIF", "optimize": True}
    else:
        encoder = {"format": "WEBP", "quality": quality, "method": 4}
    images[0].save(
        buffer, save_all=True, append_images=images[1:], duration=durations, loop=0, **encoder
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
    fits = size  # a long title is set smaller rather than cut at the panel's edge
    while fits > 8 and draw.textlength(title, font=_font(fits)) > image.width - 8:
        fits -= 1
    draw.text((4, 2 + size - fits), title, fill=(0, 0, 0), font=_font(fits))
    draw.text((4, size + 6), status, fill=(70, 70, 70), font=_font(size - 1))
    return np.asarray(canvas)


def _knobs(kwargs: dict[str, Any]) -> str:
    """The knobs in words: "x limit 2.4", "forward only" for a switch that is
    on (True), and "no head angle limit" for a knob switched off (None or
    False); "default" when there are none."""

    def word(name: str, value: Any) -> str:
        name = name.replace("_", " ")
        if value is None or value is False:
            return f"no {name}"
        return name if value is True else f"{name} {value}"

    return ", ".join(word(k, v) for k, v in sorted(kwargs.items())) or "default"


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
