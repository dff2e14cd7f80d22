"""The envs' frame canvas (Pillow): world coordinates, exact fills, anti-aliased edges, text."""

from __future__ import annotations

import numpy as np
import pytest

from robust_options.envs.rendering import Canvas

WHITE, BLACK, RED = (255, 255, 255), (0, 0, 0), (200, 30, 30)


def test_world_rectangles_land_on_the_pixels_they_cover_with_y_up():
    canvas = Canvas((0.0, 10.0, 0.0, 5.0), size=100)  # 10 pixels per unit, 100 x 50
    canvas.fill_rect(1.0, 0.0, 3.0, 1.0, RED)  # bottom-left: columns 10-29, rows 40-49
    frame = canvas.image
    assert frame.shape == (50, 100, 3) and frame.dtype == np.uint8
    red = np.all(frame == RED, axis=2)
    rows, cols = np.nonzero(red)
    assert (rows.min(), rows.max(), cols.min(), cols.max()) == (40, 49, 10, 29)
    assert red.sum() == 10 * 20  # pixel-aligned edges stay sharp: nothing blended


def test_slanted_edges_are_anti_aliased_and_filled_inside():
    canvas = Canvas((0.0, 1.0, 0.0, 1.0), size=64, background=WHITE)
    canvas.fill_polygon([(0.1, 0.1), (0.9, 0.1), (0.5, 0.9)], BLACK)
    canvas.lines(np.array([[0.0, 1.0]]), np.array([[1.0, 0.5]]), BLACK, width=2.0)
    frame = canvas.image.astype(int)
    assert np.all(frame[40, 32] == 0)  # inside the triangle
    greys = np.unique(frame[..., 0])
    assert len(greys) > 3 and greys.min() == 0 and greys.max() == 255  # blended edge pixels
    sharp = Canvas((0.0, 1.0, 0.0, 1.0), size=64, background=WHITE, supersample=1)
    sharp.fill_polygon([(0.1, 0.1), (0.9, 0.1), (0.5, 0.9)], BLACK)
    assert set(np.unique(sharp.image[..., 0]).tolist()) == {0, 255}


def test_text_is_written_at_its_world_position():
    canvas = Canvas((0.0, 4.0, 0.0, 1.0), size=200, background=BLACK)
    canvas.text((2.0, 1.0), "up, 2 completed", WHITE, size=14)
    frame = canvas.image
    lit_cols = np.nonzero(frame.max(axis=(0, 2)) > 128)[0]
    lit_rows = np.nonzero(frame.max(axis=(1, 2)) > 128)[0]
    assert lit_cols.min() >= 100 and lit_cols.max() > 150  # starts at x = 2 (column 100), runs right
    assert lit_rows.max() < 20  # at the top (y = 1 is row 0), about 14 pixels high


def test_canvas_refuses_bad_arguments():
    with pytest.raises(ValueError, match="bounds"):
        Canvas((1.0, 0.0, 0.0, 1.0))
    with pytest.raises(ValueError, match="size"):
        Canvas((0.0, 1.0, 0.0, 1.0), size=4)
    with pytest.raises(ValueError, match="supersample"):
        Canvas((0.0, 1.0, 0.0, 1.0), supersample=0)
