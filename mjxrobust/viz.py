"""Pictures a person opens: grids of camera frames and episode animations."""

from __future__ import annotations

import pathlib
from collections.abc import Sequence

import numpy as np


def pyplot():
    """``matplotlib.pyplot`` on the file-only Agg backend (no display is needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_camera_grid(
    path: pathlib.Path,
    frames: np.ndarray,
    row_titles: Sequence[str],
    camera_names: Sequence[str],
    scale: float = 1.6,
) -> pathlib.Path:
    """Writes a PNG with one row per sample and one column per camera.

    Args:
      path: PNG file to write (parent directories are created).
      frames: [N, C, H, W, 3] uint8 images.
      row_titles: [N] label of each row.
      camera_names: [C] label of each column.
      scale: inches per image side.

    Returns:
      The path written.
    """
    plt = pyplot()
    frames = np.asarray(frames)
    if frames.ndim != 5 or frames.shape[-1] != 3:
        raise ValueError(f"frames must be [N, C, H, W, 3], got shape {frames.shape}")
    n, c = frames.shape[:2]
    if len(row_titles) != n or len(camera_names) != c:
        raise ValueError(
            f"need {n} row titles and {c} camera names, got {len(row_titles)} and {len(camera_names)}"
        )
    fig, axes = plt.subplots(n, c, figsize=(scale * c, scale * n), squeeze=False)
    for i in range(n):
        for j in range(c):
            ax = axes[i, j]
            ax.imshow(frames[i, j], interpolation="nearest")
            ax.set_xticks([])
            ax.set_yticks([])
            if i == 0:
                ax.set_title(camera_names[j], fontsize=9)
            if j == 0:
                ax.set_ylabel(row_titles[i], fontsize=8)
    fig.tight_layout()
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def save_episode_gif(
    path: pathlib.Path, frames: np.ndarray, fps: float = 10.0, upscale: int = 2
) -> pathlib.Path:
    """Writes an animated GIF of one episode with its cameras side by side.

    Args:
      path: GIF file to write (parent directories are created).
      frames: [T, C, H, W, 3] uint8 camera images over time.
      fps: frames per second of the animation.
      upscale: integer pixel repetition, so small renders stay legible.

    Returns:
      The path written.
    """
    frames = np.asarray(frames)
    if frames.ndim != 5:
        raise ValueError(f"frames must be [T, C, H, W, 3] uint8, got {frames.shape} {frames.dtype}")
    return save_video_grid(path, frames[None], fps, upscale=upscale)


def save_video_grid(
    path: pathlib.Path,
    frames: np.ndarray,
    fps: float = 10.0,
    min_side: int = 0,
    upscale: int = 1,
) -> pathlib.Path:
    """A GIF grid: one row per episode, one column per camera, one frame per env step.

    Args:
      path: GIF file to write (parent directories are created).
      frames: [K, T, C, H, W, 3] uint8 images, as the policy saw them.
      fps: frames per second.
      min_side: images are upscaled by an integer factor to at least this size.
      upscale: the smallest integer upscale factor.

    Returns:
      The path written.
    """
    import imageio.v3 as iio

    frames = np.asarray(frames)
    if frames.ndim != 6 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
        raise ValueError(
            f"frames must be [K, T, C, H, W, 3] uint8, got {frames.shape} {frames.dtype}"
        )
    k, t, c, h, w, _ = frames.shape
    up = max(upscale, -(-min_side // min(h, w)))
    tiles = frames.repeat(up, axis=3).repeat(up, axis=4)  # [K, T, C, h, w, 3]
    gap = 2
    hh, ww = h * up, w * up
    grid = np.full((t, k * (hh + gap) - gap, c * (ww + gap) - gap, 3), 255, np.uint8)
    for i in range(k):
        for j in range(c):
            y, x = i * (hh + gap), j * (ww + gap)
            grid[:, y : y + hh, x : x + ww] = tiles[i, :, j]
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    iio.imwrite(path, list(grid), duration=1000.0 / fps, loop=0)
    return path
