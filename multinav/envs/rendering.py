"""``render_mode="rgb_array"`` of the rooms envs: the map as an RGB image, the agent and (continuous) its heading.

Cell (x, y) is the ``TILE`` × ``TILE`` block of pixels with its top-left corner at (x·TILE, y·TILE); a continuous
position (x, y) in cell units (cell centres at integer coordinates) is at pixel ((x + ½)·TILE, (y + ½)·TILE).
Rooms are drawn in their colour (``COLOUR_NAMES`` of the map letters), pale except the room of ``highlight``;
walls dark grey; the agent is a black disc.
"""

from __future__ import annotations

import numpy as np

from multinav.envs.maps import COLOUR_NAMES, RoomsMap

TILE = 16  # pixels per cell side
WALL = (60, 60, 60)
AGENT = (0, 0, 0)
#: RGB of each colour name a map letter may stand for; other letters get a fixed colour derived from the letter.
RGB = {"red": (220, 50, 47), "green": (60, 170, 60), "blue": (50, 100, 220), "yellow": (230, 200, 40),
       "pink": (230, 120, 180), "orange": (240, 140, 30), "brown": (150, 90, 40), "gray": (150, 150, 150),
       "purple": (140, 70, 180)}


def letter_rgb(letter: str) -> np.ndarray:
    colour = RGB.get(COLOUR_NAMES.get(letter, ""))
    if colour is None:
        code = ord(letter)
        colour = (60 + code * 67 % 160, 60 + code * 131 % 160, 60 + code * 197 % 160)
    return np.array(colour, dtype=np.float64)


def map_image(rooms_map: RoomsMap, highlight: str | None = None) -> np.ndarray:
    """``[height·TILE, width·TILE, 3]`` uint8: rooms pale (the ``highlight`` room in full colour), walls dark,
    a thin darker line between cells so the grid can be counted."""
    cells = np.empty((rooms_map.height, rooms_map.width, 3), dtype=np.float64)
    for y, row in enumerate(rooms_map.rows):
        for x, ch in enumerate(row):
            if ch == "#":
                cells[y, x] = WALL
            else:
                rgb = letter_rgb(ch)
                cells[y, x] = rgb if ch == highlight else 0.45 * rgb + 0.55 * 255
    image = np.repeat(np.repeat(cells, TILE, axis=0), TILE, axis=1)
    image[::TILE, :] *= 0.85
    image[:, ::TILE] *= 0.85
    return image.astype(np.uint8)


def draw_disc(image: np.ndarray, x: float, y: float, radius: float, colour=AGENT) -> None:
    """A filled disc centred on map position (x, y) (cell units), ``radius`` in cells."""
    cx, cy, r = (x + 0.5) * TILE, (y + 0.5) * TILE, radius * TILE
    ys, xs = np.ogrid[:image.shape[0], :image.shape[1]]
    image[(xs + 0.5 - cx) ** 2 + (ys + 0.5 - cy) ** 2 <= r * r] = colour


def draw_segment(image: np.ndarray, x0: float, y0: float, x1: float, y1: float, width: float,
                 colour=AGENT) -> None:
    """A segment between map positions (cell units), ``width`` in cells."""
    p0 = np.array([(x0 + 0.5) * TILE, (y0 + 0.5) * TILE])
    d = np.array([(x1 + 0.5) * TILE, (y1 + 0.5) * TILE]) - p0
    ys, xs = np.mgrid[:image.shape[0], :image.shape[1]] + 0.5
    t = np.clip(((xs - p0[0]) * d[0] + (ys - p0[1]) * d[1]) / max(float(d @ d), 1e-12), 0.0, 1.0)
    dist2 = (xs - p0[0] - t * d[0]) ** 2 + (ys - p0[1] - t * d[1]) ** 2
    image[dist2 <= (width * TILE / 2) ** 2] = colour
