"""Render a closed-loop episode: the grid frame with the mission and C(t) written under it (GIF or PNGs)."""

from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from cofine.errors import CofineError
from cofine.io import atomic_open
from cofine.planner.loop import Episode

LINE_H = 13  # pixels per caption line with PIL's default bitmap font


def annotate(frame: np.ndarray, lines: list[str], width_chars: int | None = None) -> Image.Image:
    """The rgb ``frame`` (H, W, 3) with a white caption panel below it holding ``lines`` (wrapped)."""
    img = Image.fromarray(np.asarray(frame, dtype=np.uint8))
    w = max(img.width, 320)
    chars = width_chars or max(20, w // 6)
    wrapped = [part for line in lines for part in (textwrap.wrap(line, chars) or [""])]
    canvas = Image.new("RGB", (w, img.height + LINE_H * len(wrapped) + 8), "white")
    canvas.paste(img, ((w - img.width) // 2, 0))
    draw = ImageDraw.Draw(canvas)
    font = ImageFont.load_default()
    for k, line in enumerate(wrapped):
        draw.text((4, img.height + 4 + k * LINE_H), line, fill="black", font=font)
    return canvas


def _frames(episode: Episode) -> list[Image.Image]:
    if not episode.frames:
        raise CofineError(
            "the episode has no frames; run the robot with rendering on (SimRobot(render=True))"
        )
    imgs = [annotate(f, cap) for f, cap in episode.frames]
    h = max(i.height for i in imgs)  # equal sizes for the GIF
    w = max(i.width for i in imgs)
    out = []
    for i in imgs:
        c = Image.new("RGB", (w, h), "white")
        c.paste(i, (0, 0))
        out.append(c)
    return out


def save_gif(episode: Episode, path: str | Path, ms_per_frame: int = 700, overwrite: bool = True) -> Path:
    """Write the episode as an animated GIF (atomically); the last frame is held longer."""
    imgs = _frames(episode)
    durations = [ms_per_frame] * (len(imgs) - 1) + [ms_per_frame * 4]
    with atomic_open(path, "wb", overwrite=overwrite) as f:
        imgs[0].save(f, format="GIF", save_all=True, append_images=imgs[1:], duration=durations, loop=0)
    return Path(path)


def save_pngs(episode: Episode, folder: str | Path, overwrite: bool = True) -> list[Path]:
    """Write one PNG per step, ``folder/step_000.png`` ... (each atomically)."""
    folder = Path(folder)
    paths = []
    for k, img in enumerate(_frames(episode)):
        p = folder / f"step_{k:03d}.png"
        with atomic_open(p, "wb", overwrite=overwrite) as f:
            img.save(f, format="PNG")
        paths.append(p)
    return paths
