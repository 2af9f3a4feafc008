"""The pixels study's figures: image strips of true, reconstructed and predicted frames, and the swing-up GIF."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

from nodempc.io import atomic_path

SCALE = 4  # [screen px per frame px] of the figures


def _image(rows: list[np.ndarray]) -> np.ndarray:
    """Rows of (K, S, S) uint8 frames -> one (rows * S, K * S) image, 1 px gaps, brightened to the full range."""
    k, s = rows[0].shape[0], rows[0].shape[-1]
    out = np.full((len(rows) * (s + 1), k * (s + 1)), 40, dtype=np.float64)
    for r, frames in enumerate(rows):
        for j, f in enumerate(frames):
            out[r * (s + 1) : r * (s + 1) + s, j * (s + 1) : j * (s + 1) + s] = f
    return np.clip(out * (255.0 / max(out.max(), 1.0)), 0, 255).astype(np.uint8)


def prediction_strip(truth: np.ndarray, recon: np.ndarray, predicted: Mapping[str, np.ndarray], path: str | Path) -> None:
    """A PNG: the true frames, the autoencoder's reconstructions, then each model's open-loop predicted frames (one row
    each, left to right in time), with the row names on the left."""
    from PIL import Image, ImageDraw

    names = ["true", "autoencoder", *predicted]
    img = _image([truth, recon, *predicted.values()])
    big = Image.fromarray(img).resize((img.shape[1] * SCALE, img.shape[0] * SCALE), Image.Resampling.NEAREST)
    canvas = Image.new("L", (big.width + 110, big.height), 0)
    canvas.paste(big, (110, 0))
    draw = ImageDraw.Draw(canvas)
    row = big.height / len(names)
    for i, n in enumerate(names):
        draw.text((4, int(i * row + row / 2 - 6)), n, fill=255)
    with atomic_path(path) as tmp:
        canvas.save(tmp, format="PNG")


def swing_up_gif(frames: np.ndarray, belief: np.ndarray, path: str | Path, fps: int = 10) -> None:
    """A GIF of an episode from pixels: each step's frame (left) beside the frame the belief reconstructs (right)."""
    from PIL import Image

    pics = []
    for f, b in zip(frames, belief, strict=True):
        img = _image([np.stack([f, b])])
        pics.append(Image.fromarray(img).resize((img.shape[1] * SCALE, img.shape[0] * SCALE), Image.Resampling.NEAREST))
    with atomic_path(path) as tmp:
        pics[0].save(tmp, format="GIF", save_all=True, append_images=pics[1:], duration=int(1000 / fps), loop=0)
