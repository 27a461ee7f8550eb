"""Text and markers drawn over each frame: names, clock, beat indicator, timeline, fall marker.

Everything is drawn with Pillow once into small RGBA patches (text is cached by its string) and
alpha-blended into the frame with numpy, so an overlay costs well under a millisecond a frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from PIL import Image, ImageDraw, ImageFont

BEAT_DECAY_S = 0.12
"""Time constant (s) of the beat indicator's flash."""
FALL_RED = (230, 60, 50)


@dataclass(frozen=True)
class Patch:
    """A premultiplied RGBA patch: ``rgb`` (h, w, 3) uint16 = colour x alpha, ``keep`` (h, w, 1) = 255 - alpha."""

    rgb: np.ndarray
    keep: np.ndarray

    @classmethod
    def from_image(cls, image: Image.Image) -> Patch:
        rgba = np.asarray(image.convert("RGBA"), dtype=np.uint16)
        alpha = rgba[..., 3:4]
        return cls(rgb=rgba[..., :3] * alpha, keep=255 - alpha)

    @property
    def width(self) -> int:
        return int(self.rgb.shape[1])

    @property
    def height(self) -> int:
        return int(self.rgb.shape[0])

    def blend(self, frame: np.ndarray, x: int, y: int) -> None:
        """Composite onto ``frame`` (H, W, 3) uint8 in place with the top-left corner at (x, y)."""
        h, w = frame.shape[:2]
        x0, y0 = max(0, x), max(0, y)
        x1, y1 = min(w, x + self.width), min(h, y + self.height)
        if x0 >= x1 or y0 >= y1:
            return
        region = frame[y0:y1, x0:x1]
        rgb = self.rgb[y0 - y:y1 - y, x0 - x:x1 - x]
        keep = self.keep[y0 - y:y1 - y, x0 - x:x1 - x]
        region[:] = ((region * keep + rgb + 127) // 255).astype(np.uint8)


@lru_cache(maxsize=16)
def font(size: int) -> ImageFont.ImageFont:
    """Pillow's bundled scalable font at ``size`` px (a bitmap font where FreeType is missing)."""
    try:
        return ImageFont.load_default(size=size)
    except Exception:  # Pillow built without FreeType
        return ImageFont.load_default()


def text_patch(text: str, size: int, color: tuple[int, int, int] = (240, 240, 240),
               background: tuple[int, int, int, int] | None = None) -> Patch:
    """``text`` rendered at ``size`` px with a dark outline (readable on any background)."""
    f = font(size)
    stroke = max(1, size // 10)
    left, top, right, bottom = ImageDraw.Draw(Image.new("RGBA", (1, 1))).textbbox((0, 0), text, font=f,
                                                                                  stroke_width=stroke)
    pad = max(2, size // 4)
    image = Image.new("RGBA", (right - left + 2 * pad, bottom - top + 2 * pad), background or (0, 0, 0, 0))
    ImageDraw.Draw(image).text((pad - left, pad - top), text, font=f, fill=color + (255,), stroke_width=stroke,
                               stroke_fill=(0, 0, 0, 200))
    return Patch.from_image(image)


class Overlay:
    """Draws the preview's overlays for a ``width`` x ``height`` video of ``duration_s`` seconds.

    ``beat_times`` (B,) s in video time (None: no beat indicator); ``fall_time_s`` and ``fall_reason``
    from the simulation (None: the robot stood, or a kinematic preview).
    """

    def __init__(self, width: int, height: int, duration_s: float, title: str, subtitle: str = "",
                 beat_times: np.ndarray | None = None, fall_time_s: float | None = None,
                 fall_reason: str | None = None) -> None:
        self.width, self.height = int(width), int(height)
        self.duration_s = max(float(duration_s), 1e-6)
        self.scale = max(0.4, min(width / 1280.0, height / 720.0))
        self.margin = int(round(16 * self.scale))
        self.beat_times = None if beat_times is None or len(beat_times) == 0 else np.sort(np.asarray(beat_times, float))
        self.fall_time_s = fall_time_s
        s = self.scale
        self._title = text_patch(title, int(round(28 * s)))
        self._subtitle = text_patch(subtitle, int(round(18 * s)), (200, 205, 215)) if subtitle else None
        self._clock_size = int(round(22 * s))
        self._clocks: dict[str, Patch] = {}
        self._beat_radius = max(4, int(round(11 * s)))
        self._beats = [self._beat_patch(level / 7.0) for level in range(8)]
        self._fall = None
        if fall_time_s is not None:
            label = f"FELL at {fall_time_s:.2f} s" + (f": {fall_reason}" if fall_reason else "")
            self._fall = text_patch(label, int(round(22 * s)), (255, 255, 255), FALL_RED + (210,))
        bar_height = max(3, int(round(6 * s)))
        bottom = self.height - self.margin
        self._bar = (self.margin, self.width - self.margin, bottom - bar_height, bottom)  # x0, x1, y0, y1

    # --- pieces --------------------------------------------------------------------------------
    def _beat_patch(self, level: float) -> Patch:
        r = self._beat_radius
        image = Image.new("RGBA", (2 * r + 3, 2 * r + 3), (0, 0, 0, 0))
        dim, bright = np.array([70, 70, 80]), np.array([255, 210, 60])
        color = tuple(int(c) for c in dim + (bright - dim) * level)
        ImageDraw.Draw(image).ellipse((1, 1, 2 * r + 1, 2 * r + 1), fill=color + (235,), outline=(0, 0, 0, 200),
                                      width=max(1, r // 5))
        return Patch.from_image(image)

    def beat_level(self, t: float) -> float:
        """Flash intensity in [0, 1] at time ``t``: 1 on a beat, decaying after it."""
        if self.beat_times is None:
            return 0.0
        k = int(np.searchsorted(self.beat_times, t + 1e-9, side="right")) - 1
        if k < 0:
            return 0.0
        return math.exp(-(t - self.beat_times[k]) / BEAT_DECAY_S)

    def _clock(self, text: str) -> Patch:
        patch = self._clocks.get(text)
        if patch is None:
            if len(self._clocks) > 256:
                self._clocks.clear()
            patch = self._clocks[text] = text_patch(text, self._clock_size)
        return patch

    # --- drawing -------------------------------------------------------------------------------
    def draw(self, frame: np.ndarray, t: float) -> None:
        """Draw every overlay for time ``t`` (s) onto ``frame`` (H, W, 3) uint8 in place."""
        m = self.margin
        self._title.blend(frame, m, m)
        if self._subtitle is not None:
            self._subtitle.blend(frame, m, m + self._title.height)
        clock = self._clock(f"{t:5.1f} / {self.duration_s:.1f} s")
        clock.blend(frame, self.width - m - clock.width, m)
        if self.beat_times is not None:
            beat = self._beats[int(round(7 * self.beat_level(t)))]
            beat.blend(frame, self.width - m - clock.width - beat.width - m // 2,
                       m + (clock.height - beat.height) // 2)
        self._draw_timeline(frame, t)
        if self._fall is not None and self.fall_time_s is not None and t >= self.fall_time_s:
            self._fall.blend(frame, (self.width - self._fall.width) // 2, m + self._title.height)
            if t - self.fall_time_s < 0.5:  # a red frame around the picture as it happens
                b = max(2, int(round(6 * self.scale)))
                for region in (frame[:b], frame[-b:], frame[:, :b], frame[:, -b:]):
                    region[:] = FALL_RED

    def _draw_timeline(self, frame: np.ndarray, t: float) -> None:
        x0, x1, y0, y1 = self._bar
        bar = frame[y0:y1, x0:x1]
        done = int(round((x1 - x0) * min(1.0, max(0.0, t / self.duration_s))))
        bar[:, :done] = (230, 230, 235)
        bar[:, done:] = (72, 74, 82)  # opaque: visible on the dark background of the fast look
        if self.fall_time_s is not None:
            fx = x0 + int(round((x1 - x0) * min(1.0, self.fall_time_s / self.duration_s)))
            w = max(2, int(round(3 * self.scale)))
            tall = y1 - y0
            frame[max(0, y0 - 2 * tall):min(self.height, y1 + tall), max(0, fx - w // 2):fx + w - w // 2] = FALL_RED
