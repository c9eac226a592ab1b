"""One repetition as a short animation: the env's own frames (:func:`envs.render.draw`, via ``render()``),
written as an animated GIF with Pillow, so a clinician sees the movement in any browser."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dock.report.document import Figure

#: playback speed: milliseconds each frame stays on screen
FRAME_MS = 80


class AnimationUnavailable(RuntimeError):
    """Pillow is not installed."""


def write_gif(frames: list[np.ndarray], path: Path, title: str, caption: str) -> Figure:
    """Write ``frames`` (H × W × 3 uint8) as a looping GIF at ``path``."""
    try:  # lazy: Pillow is optional; without it the report says there is no animation
        from PIL import Image
    except ImportError:
        raise AnimationUnavailable("Pillow is not installed (pip install pillow), so no animation was drawn") from None
    if not frames:
        raise ValueError("no frames to animate")
    images = [Image.fromarray(np.asarray(f, np.uint8)).convert("P", palette=Image.Palette.ADAPTIVE, colors=64) for f in frames]
    images[0].save(path, save_all=True, append_images=images[1:], duration=FRAME_MS, loop=0, optimize=True)
    return Figure(Path(path), title, caption)
