"""The parties' colours, the legend every frame carries, and writing recorded frames (``render_rgb``) to an animated
GIF with Pillow (installed with highway-env and matplotlib).

One palette for every world, so a GIF reads the same on the grid and on the roads: victims blue, neutral units
green, the third party red (the grid's enemies, the roads' other traffic); on the roads a crashed vehicle, of any
party, turns magenta. ``PARTY_COLOURS`` is the palette by party name; ``GRID_LEGEND`` and ``ROAD_LEGEND`` are
the legends the two renderers draw (``draw_legend``, ``with_legend``).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Sequence

import numpy as np

Colour = tuple[int, int, int]
VICTIM_COLOUR: Colour = (60, 120, 255)  # blue
NEUTRAL_COLOUR: Colour = (80, 220, 120)  # green
THIRD_PARTY_COLOUR: Colour = (230, 60, 60)  # red: the grid's enemies, the roads' other traffic
CRASHED_COLOUR: Colour = (220, 0, 220)  # magenta: a crashed vehicle on the roads, whatever its party
PARTY_COLOURS: dict[str, Colour] = {
    "victim": VICTIM_COLOUR,
    "neutral": NEUTRAL_COLOUR,
    "enemy": THIRD_PARTY_COLOUR,  # the grid
    "other": THIRD_PARTY_COLOUR,  # the roads
}
GRID_LEGEND: tuple[tuple[str, Colour], ...] = (
    ("victims", VICTIM_COLOUR),
    ("neutral units", NEUTRAL_COLOUR),
    ("enemies", THIRD_PARTY_COLOUR),
)
ROAD_LEGEND: tuple[tuple[str, Colour], ...] = (
    ("victims", VICTIM_COLOUR),
    ("neutral units", NEUTRAL_COLOUR),
    ("other traffic", THIRD_PARTY_COLOUR),
    ("crashed", CRASHED_COLOUR),
)
LEGEND_HEIGHT = 22  # px: the strip above a frame
LEGEND_BACKGROUND: Colour = (24, 24, 28)
LEGEND_TEXT: Colour = (230, 230, 230)
LEGEND_SWATCH = 10  # px: each party's square


def draw_legend(draw, entries: Sequence[tuple[str, Colour]], x: int = 6, y: int = 6) -> int:
    """Draw ``entries`` (name, colour) left to right on a ``PIL.ImageDraw`` from ``(x, y)``: a square of the
    colour, then the name. Returns the x where the legend ends."""
    for name, colour in entries:
        draw.rectangle([x, y, x + LEGEND_SWATCH, y + LEGEND_SWATCH], fill=colour)
        x += LEGEND_SWATCH + 4
        draw.text((x, y - 1), name, fill=LEGEND_TEXT)
        x += int(draw.textlength(name)) + 12
    return x


def with_legend(frame: np.ndarray, entries: Sequence[tuple[str, Colour]], note: str = "") -> np.ndarray:
    """``frame`` (``uint8 [H, W, 3]``) under a ``LEGEND_HEIGHT`` strip with the legend of ``entries`` (and ``note``
    on its right): ``uint8 [LEGEND_HEIGHT + H, W, 3]``."""
    from PIL import Image, ImageDraw

    frame = np.asarray(frame, dtype=np.uint8)[..., :3]
    img = Image.new("RGB", (frame.shape[1], LEGEND_HEIGHT + frame.shape[0]), LEGEND_BACKGROUND)
    img.paste(Image.fromarray(frame), (0, LEGEND_HEIGHT))
    draw = ImageDraw.Draw(img)
    draw_legend(draw, entries)
    if note:
        draw.text((frame.shape[1] - 6 - int(draw.textlength(note)), 5), note, fill=LEGEND_TEXT)
    return np.asarray(img, dtype=np.uint8)


def gif_path_error(path: str | Path) -> str | None:
    """Why ``path`` cannot take a GIF (one line naming the fix), or None: not a folder, a name ending in ``.gif``,
    in a folder that exists (or can be created: ``save_gif`` creates it) and takes a new file (a probe file is
    created and removed there)."""
    path = Path(path)
    if path.is_dir():
        return f"--gif {str(path)!r} is a folder; pass a file name in it, such as {str(path / 'attack.gif')!r}"
    if path.suffix.lower() != ".gif":
        return f"--gif {str(path)!r} does not end in .gif; pass a file name such as attack.gif"
    folder = path.parent
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    if not folder.is_dir():
        return f"--gif {str(path)!r}: {str(folder)!r} is not a folder; pass a path in a writable folder"
    try:
        tempfile.TemporaryFile(dir=folder).close()
    except OSError as err:
        return f"--gif {str(path)!r} cannot be written in {str(folder)!r} ({err.strerror}); pass a path in a writable folder"
    if path.exists() and not os.access(path, os.W_OK):
        return f"--gif {str(path)!r} cannot be overwritten (permission denied); pass another path"
    return None


def save_gif(frames: Sequence[np.ndarray], path: str | Path, fps: int = 4) -> None:
    """Write ``frames`` (``uint8 [H, W, 3]`` each) to ``path`` as a looping GIF."""
    try:
        from PIL import Image
    except ImportError:  # pragma: no cover
        raise RuntimeError("writing a GIF needs Pillow: pip install pillow") from None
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
