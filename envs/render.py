"""Headless rendering of the shoulder unit with numpy only: the arm, the target and the cuff forces.

``rgb_array`` frames are drawn straight into a ``(H, W, 3)`` uint8 array, so rendering works on a machine
with no display and no graphics library. ``human`` mode shows the same frames in a pygame window (the
``render`` extra: ``pip install 'neurehab[render]'``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

BACKGROUND = (245, 245, 240)
ARM = (40, 70, 140)
TARGET = (60, 170, 90)
BOTTOM_FORCE = (200, 80, 40)
TOP_FORCE = (120, 60, 170)
FRAME = (90, 90, 90)


@dataclass(frozen=True)
class ArmScene:
    """What one frame shows: angles in rad, forces in N and the force that fills a bar."""

    theta: float
    target_theta: float
    force_top_n: float
    force_bottom_n: float
    force_full_scale_n: float
    progress: float


def _disk(img: np.ndarray, cx: float, cy: float, r: float, color: tuple[int, int, int]) -> None:
    h, w, _ = img.shape
    x0, x1 = max(0, int(cx - r)), min(w, int(cx + r) + 1)
    y0, y1 = max(0, int(cy - r)), min(h, int(cy + r) + 1)
    if x0 >= x1 or y0 >= y1:
        return
    yy, xx = np.ogrid[y0:y1, x0:x1]
    mask = (xx - cx) ** 2 + (yy - cy) ** 2 <= r * r
    img[y0:y1, x0:x1][mask] = color


def _line(img: np.ndarray, x0: float, y0: float, x1: float, y1: float, width: float, color: tuple[int, int, int]) -> None:
    n = int(max(abs(x1 - x0), abs(y1 - y0)) / max(1.0, width / 2)) + 2
    for t in np.linspace(0.0, 1.0, n):
        _disk(img, x0 + t * (x1 - x0), y0 + t * (y1 - y0), width / 2, color)


def _bar(img: np.ndarray, x: int, y_base: int, height: int, width: int, fill: float, color: tuple[int, int, int]) -> None:
    fill = min(max(fill, 0.0), 1.0)
    img[y_base - height : y_base, x : x + width] = FRAME
    img[y_base - height + 1 : y_base - 1, x + 1 : x + width - 1] = BACKGROUND
    top = y_base - 1 - int((height - 2) * fill)
    img[top : y_base - 1, x + 1 : x + width - 1] = color


def draw(scene: ArmScene, size: int = 320) -> np.ndarray:
    """Draw one frame: the arm (blue), the target pose (green), bottom/top cuff force bars, progress bar."""
    img = np.empty((size, size, 3), dtype=np.uint8)
    img[:] = BACKGROUND
    sx, sy = size * 0.38, size * 0.30
    length = size * 0.48
    # θ = 0 hangs straight down; flexion raises the arm forwards (to the right of the frame).
    for theta, color, width in ((scene.target_theta, TARGET, size * 0.02), (scene.theta, ARM, size * 0.045)):
        ex, ey = sx + length * math.sin(theta), sy + length * math.cos(theta)
        _line(img, sx, sy, ex, ey, width, color)
    _disk(img, sx, sy, size * 0.04, FRAME)
    bar_h = int(size * 0.45)
    base = int(size * 0.95)
    _bar(img, int(size * 0.05), base, bar_h, int(size * 0.06), scene.force_bottom_n / scene.force_full_scale_n, BOTTOM_FORCE)
    _bar(img, int(size * 0.13), base, bar_h, int(size * 0.06), scene.force_top_n / scene.force_full_scale_n, TOP_FORCE)
    img[int(size * 0.97) :, : int(size * min(max(scene.progress, 0.0), 1.0))] = TARGET
    return img


class HumanWindow:
    """A pygame window that shows rgb_array frames; created lazily on the first frame."""

    def __init__(self, title: str, fps: int) -> None:
        try:
            import pygame
        except ImportError as exc:  # pragma: no cover - depends on the optional extra
            raise ImportError("render_mode='human' needs pygame: pip install 'neurehab[render]'") from exc
        self._pg = pygame
        self._title = title
        self._fps = fps
        self._screen = None
        self._clock = None

    def show(self, frame: np.ndarray) -> None:
        pg = self._pg
        if self._screen is None:
            pg.init()
            pg.display.set_caption(self._title)
            self._screen = pg.display.set_mode((frame.shape[1], frame.shape[0]))
            self._clock = pg.time.Clock()
        pg.event.pump()
        surf = pg.surfarray.make_surface(np.transpose(frame, (1, 0, 2)))
        self._screen.blit(surf, (0, 0))
        pg.display.flip()
        self._clock.tick(self._fps)

    def close(self) -> None:
        if self._screen is not None:
            self._pg.display.quit()
            self._pg.quit()
            self._screen = None
