"""The envs' ``rgb_array`` frames drawn with Pillow's ``ImageDraw``, and a matplotlib window for ``human``.

Frames are drawn in world coordinates (metres or room units) with the y axis pointing up, so env
code draws its geometry without thinking about pixels. Shapes are drawn at ``supersample`` times
the frame's size and averaged down (a box filter), which anti-aliases their edges; text is drawn
on the final frame, at its own size. No pygame or display is needed for ``rgb_array``.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
from PIL import Image, ImageDraw, ImageFont

if TYPE_CHECKING:  # matplotlib is imported only when a window is shown
    from matplotlib.figure import Figure
    from matplotlib.image import AxesImage

Color = tuple[int, int, int]

__all__ = ["Canvas", "HumanWindow"]


@functools.lru_cache(maxsize=8)
def _font(size: int) -> ImageFont.FreeTypeFont | ImageFont.ImageFont:
    """Pillow's bundled font at ``size`` pixels (read once per size: loading it costs more than a frame)."""
    return ImageFont.load_default(size)


class Canvas:
    """An RGB image over the world rectangle ``[x_min, x_max] x [y_min, y_max]``.

    Args:
        bounds: ``(x_min, x_max, y_min, y_max)`` in world units.
        size: width of the image in pixels; the height keeps the aspect ratio.
        background: fill colour.
        supersample: shapes are drawn this many times larger and averaged down (1: no anti-aliasing).
    """

    def __init__(
        self, bounds: Sequence[float], size: int = 400, background: Color = (255, 255, 255), supersample: int = 2
    ) -> None:
        x_min, x_max, y_min, y_max = (float(b) for b in bounds)
        if not (x_max > x_min and y_max > y_min):
            raise ValueError(f"bounds must satisfy x_min < x_max and y_min < y_max, got {tuple(bounds)}")
        if size < 8:
            raise ValueError(f"size must be at least 8 pixels, got {size}")
        if int(supersample) != supersample or supersample < 1:
            raise ValueError(f"supersample must be a positive integer, got {supersample!r}")
        self.width = int(size)
        self.height = max(1, round((y_max - y_min) * size / (x_max - x_min)))
        self.supersample = int(supersample)
        self.scale = size / (x_max - x_min)  # pixels of the frame per world unit
        self.x_min, self.y_max = x_min, y_max
        self._shapes = Image.new("RGB", (self.width * self.supersample, self.height * self.supersample), background)
        self._draw = ImageDraw.Draw(self._shapes)
        self._texts: list[tuple[tuple[float, float], str, Color, int]] = []

    def _to_pixels(self, points: np.ndarray) -> np.ndarray:
        """World ``(..., 2)`` to fractional pixel ``(..., 2)`` of the supersampled image, as (column, row)."""
        points = np.asarray(points, dtype=np.float64)
        scale = self.scale * self.supersample
        return np.stack([(points[..., 0] - self.x_min) * scale, (self.y_max - points[..., 1]) * scale], axis=-1)

    def fill_rect(self, x0: float, y0: float, x1: float, y1: float, color: Color) -> None:
        """Fill the axis-aligned world rectangle with corners (x0, y0) and (x1, y1)."""
        (c0, r0), (c1, r1) = self._to_pixels(np.array([[min(x0, x1), max(y0, y1)], [max(x0, x1), min(y0, y1)]]))
        # Pillow's rectangle includes both corners: the last pixel inside is one before the far edge.
        if c1 - c0 >= 0.5 and r1 - r0 >= 0.5:
            self._draw.rectangle((round(c0), round(r0), round(c1) - 1, round(r1) - 1), fill=color)

    def fill_polygon(self, vertices: Sequence[Sequence[float]] | np.ndarray, color: Color) -> None:
        """Fill a simple polygon given by its world vertices."""
        points = self._to_pixels(np.asarray(vertices, dtype=np.float64))
        self._draw.polygon([tuple(point) for point in points.tolist()], fill=color)

    def circle(self, center: Sequence[float] | np.ndarray, radius: float, color: Color) -> None:
        """Fill a disk of world ``radius`` (at least one pixel of the frame) around ``center``."""
        c, r = self._to_pixels(np.asarray(center, dtype=np.float64))
        radius_px = max(radius * self.scale, 1.0) * self.supersample
        self._draw.ellipse((c - radius_px, r - radius_px, c + radius_px, r + radius_px), fill=color)

    def lines(self, starts: np.ndarray, ends: np.ndarray, color: Color, width: float = 1.0) -> None:
        """Draw world segments ``starts[i] -> ends[i]`` (arrays ``(N, 2)``), ``width`` in pixels of the frame."""
        starts = self._to_pixels(np.atleast_2d(starts))
        ends = self._to_pixels(np.atleast_2d(ends))
        pixels = max(1, round(width * self.supersample))
        for start, end in zip(starts.tolist(), ends.tolist()):
            self._draw.line((*start, *end), fill=color, width=pixels)

    def polyline(self, points: Sequence[Sequence[float]] | np.ndarray, color: Color, width: float = 1.0) -> None:
        """Draw the open polyline through the world ``points`` (round joints)."""
        pts = self._to_pixels(np.asarray(points, dtype=np.float64))
        if len(pts) >= 2:
            pixels = max(1, round(width * self.supersample))
            self._draw.line([tuple(point) for point in pts.tolist()], fill=color, width=pixels, joint="curve")

    def text(self, position: Sequence[float], text: str, color: Color, size: int = 12) -> None:
        """Write ``text`` with its top-left corner at the world ``position``, ``size`` pixels high."""
        self._texts.append(((float(position[0]), float(position[1])), str(text), color, int(size)))

    @property
    def image(self) -> np.ndarray:
        """The frame, ``(H, W, 3)`` uint8."""
        if self.supersample == 1:
            frame = self._shapes.copy()
        else:
            frame = self._shapes.reduce(self.supersample)  # the mean of each block: a box filter
        if self._texts:
            draw = ImageDraw.Draw(frame)
            for (x, y), text, color, size in self._texts:
                column, row = (x - self.x_min) * self.scale, (self.y_max - y) * self.scale
                draw.text((column, row), text, fill=color, font=_font(size))
        return np.asarray(frame, dtype=np.uint8).copy()


class HumanWindow:
    """Shows frames in a matplotlib window (``render_mode="human"``); needs an interactive backend."""

    def __init__(self, title: str, fps: int) -> None:
        self.title = title
        self.fps = fps
        self._figure: Figure | None = None
        self._image: AxesImage | None = None

    def show(self, frame: np.ndarray) -> None:
        """Display ``frame``, creating the window on first use."""
        import matplotlib.pyplot as plt

        if self._figure is None or not plt.fignum_exists(self._figure.number):
            plt.ion()
            self._figure, axis = plt.subplots(num=self.title)
            axis.set_axis_off()
            self._image = axis.imshow(frame)
        else:
            assert self._image is not None  # made with the figure
            self._image.set_data(frame)
        self._figure.canvas.draw_idle()
        plt.pause(1.0 / self.fps)

    def close(self) -> None:
        """Close the window if it is open."""
        if self._figure is not None:
            import matplotlib.pyplot as plt

            plt.close(self._figure)
            self._figure = None
