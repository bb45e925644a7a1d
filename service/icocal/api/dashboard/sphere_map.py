"""The magnetometer's coverage cells drawn flat: which cell each pixel of a world map shows.

The segmenter counts field directions in the equal-area HEALPix cells of
icocal.segmentation.coverage; the page gets one covered/not flag per cell and needs
their shapes. Rather than a second HEALPix implementation in JavaScript, this asks the
one implementation which cell the centre of each pixel of an equirectangular map
(longitude across, latitude down) falls in; the page paints pixels by their cell.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from icocal.segmentation.coverage import healpix_cell_count, healpix_ring_index

DEGREES_PER_PIXEL = 3.0  # cells are about 15 deg across at nside 4: five pixels per cell


@dataclass(frozen=True, slots=True)
class SphereMap:
    nside: int
    width: int
    height: int
    cells: list[int]  # row-major, top row at latitude +90


def nside_for(cells: int) -> int | None:
    """The grid's nside from its cell count (12 nside^2), or None if no grid has that many."""
    nside = math.isqrt(cells // 12) if cells > 0 else 0
    return nside if nside > 0 and healpix_cell_count(nside) == cells else None


def sphere_map(nside: int, degrees_per_pixel: float = DEGREES_PER_PIXEL) -> SphereMap:
    width = round(360 / degrees_per_pixel)
    height = round(180 / degrees_per_pixel)
    lon = np.radians((np.arange(width) + 0.5) * 360 / width - 180)
    lat = np.radians(90 - (np.arange(height) + 0.5) * 180 / height)
    lon_grid, lat_grid = np.meshgrid(lon, lat)
    directions = np.stack(
        [
            np.cos(lat_grid) * np.cos(lon_grid),
            np.cos(lat_grid) * np.sin(lon_grid),
            np.sin(lat_grid),
        ],
        axis=-1,
    ).reshape(-1, 3)
    cells = healpix_ring_index(directions, nside)
    return SphereMap(nside, width, height, [int(c) for c in cells])
