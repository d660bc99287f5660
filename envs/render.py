"""Writing recorded frames (``render_rgb``) to an animated GIF with Pillow (installed with highway-env)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Sequence

import numpy as np


def save_gif(frames: Sequence[np.ndarray], path: str | Path, fps: int = 4) -> None:
    """Write ``frames`` (``uint8 [H, W, 3]`` each) to ``path`` as a looping GIF."""
    try:
        from PIL import Image
    except ImportError:  # pragma: no cover
        raise RuntimeError("--capture-video needs Pillow: pip install pillow") from None
    if not frames:
        raise ValueError("save_gif: no frames to write")
    images = [Image.fromarray(np.asarray(f, dtype=np.uint8)) for f in frames]
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")  # then rename: never a half-written GIF
    try:
        images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
