"""Magnetometer sphere coverage on an equal-area grid, with a bounded sample store.

Grid: HEALPix in the RING ordering (Gorski et al. 2005, ApJ 622:759, section
4): 12 * nside^2 cells of exactly equal area, in rings of constant latitude.
nside = 4 (the default) gives 192 cells of about 215 square degrees (about 15
degrees across). The index is computed from the direction of (m - centre).

Store: at most K samples per cell, chosen by reservoir sampling (Vitter 1985,
algorithm R) per cell: every sample a cell ever saw has the same chance K/n of
being kept, whenever in the run it arrived. So memory is 12 nside^2 K vectors
however long the run, the kept set is balanced over the sphere (a pose held
for a minute does not outweigh the others), and no period of the run is
favoured over another.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from icocal.segmentation.errors import SegmentationError

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


def healpix_cell_count(nside: int) -> int:
    return 12 * nside * nside


def healpix_ring_index(vectors: FloatArray, nside: int) -> IntArray:
    """HEALPix RING cell index (0 .. 12 nside^2 - 1) of each row's direction."""
    v = np.asarray(vectors, dtype=np.float64)
    norm = np.sqrt(np.einsum("ij,ij->i", v, v))
    if np.any(norm == 0) or not np.all(np.isfinite(norm)):
        raise SegmentationError("healpix_ring_index needs finite, non-zero vectors")
    z = np.clip(v[:, 2] / norm, -1.0, 1.0)
    phi = np.mod(np.arctan2(v[:, 1], v[:, 0]), 2.0 * math.pi)
    tt = np.minimum(phi / (0.5 * math.pi), np.nextafter(4.0, 0.0))  # in [0, 4)
    za = np.abs(z)
    npix = healpix_cell_count(nside)
    ncap = 2 * nside * (nside - 1)
    out = np.empty(v.shape[0], dtype=np.int64)

    # Equatorial belt |z| <= 2/3: cells are cut by lines of constant
    # (phi +- z * 3/4 * pi/2) which become integer lattices after scaling by nside.
    eq = za <= 2.0 / 3.0
    if np.any(eq):
        t1 = nside * (0.5 + tt[eq])
        t2 = nside * z[eq] * 0.75
        jp = np.floor(t1 - t2).astype(np.int64)
        jm = np.floor(t1 + t2).astype(np.int64)
        ring = nside + 1 + jp - jm  # 1 .. 2 nside + 1, counted from z = 2/3
        shift = 1 - (ring & 1)
        ip = np.mod((jp + jm - nside + shift + 1) // 2, 4 * nside)
        out[eq] = ncap + (ring - 1) * 4 * nside + ip

    # Polar caps: ring i (from the pole) holds 4 i cells of equal area.
    cap = ~eq
    if np.any(cap):
        ttc = tt[cap]
        tp = ttc - np.floor(ttc)
        scale = nside * np.sqrt(3.0 * (1.0 - za[cap]))
        jp = np.floor(tp * scale).astype(np.int64)
        jm = np.floor((1.0 - tp) * scale).astype(np.int64)
        ring = jp + jm + 1
        ip = np.mod(np.floor(ttc * ring).astype(np.int64), 4 * ring)
        north = z[cap] > 0
        out[cap] = np.where(north, 2 * ring * (ring - 1) + ip, npix - 2 * ring * (ring + 1) + ip)
    return out


@dataclass(frozen=True, slots=True)
class MagCoverage:
    """How much of the sphere the magnetometer has seen."""

    cells: int
    cells_filled: int
    samples_seen: int
    samples_kept: int

    @property
    def fraction(self) -> float:
        return self.cells_filled / self.cells


class MagReservoir:
    """Per-cell reservoirs of magnetometer samples over the whole run."""

    def __init__(
        self,
        nside: int,
        keep_per_cell: int,
        min_samples_per_cell: int,
        centre: FloatArray,
        seed: int,
    ) -> None:
        self.nside = nside
        self.keep = keep_per_cell
        self.min_samples = min_samples_per_cell
        self.centre = np.asarray(centre, dtype=np.float64).reshape(3)
        cells = healpix_cell_count(nside)
        self._values = np.zeros((cells, keep_per_cell, 3))
        self._times = np.zeros((cells, keep_per_cell))
        self._seen = np.zeros(cells, dtype=np.int64)
        self._rng = np.random.default_rng(seed)

    def add(self, t: FloatArray, mag: FloatArray) -> None:
        m = int(t.shape[0])
        if m == 0:
            return
        offset = mag - self.centre
        usable = np.einsum("ij,ij->i", offset, offset) > 0
        if not np.all(usable):
            t, mag, offset = t[usable], mag[usable], offset[usable]
            m = int(t.shape[0])
            if m == 0:
                return
        cells = healpix_ring_index(offset, self.nside)
        order = np.argsort(cells, kind="stable")  # time order kept inside each cell
        sorted_cells = cells[order]
        new_group = np.empty(m, dtype=bool)
        new_group[0] = True
        np.not_equal(sorted_cells[1:], sorted_cells[:-1], out=new_group[1:])
        starts = np.flatnonzero(new_group)
        sizes = np.diff(starts, append=m)
        rank = np.arange(m) - np.repeat(starts, sizes)
        position = self._seen[sorted_cells] + rank + 1  # 1-based index in the cell's stream
        # Algorithm R: the n-th sample takes slot floor(u n) if that is < K. One
        # draw per sample in arrival order, so how the stream is cut into
        # batches does not change which samples are kept.
        u = self._rng.random(m)[order]
        slot = np.where(
            position <= self.keep, position - 1, np.floor(u * position).astype(np.int64)
        )
        taken = np.flatnonzero(slot < self.keep)
        key = sorted_cells[taken] * self.keep + slot[taken]
        # Several samples of one block may hit the same slot; the latest wins,
        # exactly as if they had been offered one at a time.
        _, last_rev = np.unique(key[::-1], return_index=True)
        chosen = taken[len(taken) - 1 - last_rev]
        src = order[chosen]
        self._values[sorted_cells[chosen], slot[chosen]] = mag[src]
        self._times[sorted_cells[chosen], slot[chosen]] = t[src]
        self._seen += np.bincount(cells, minlength=self._seen.shape[0])

    def _kept_mask(self) -> NDArray[np.bool_]:
        kept = np.minimum(self._seen, self.keep)
        mask: NDArray[np.bool_] = np.arange(self.keep)[None, :] < kept[:, None]
        return mask

    def samples(self) -> tuple[FloatArray, FloatArray]:
        """Kept (times (M,), vectors (M, 3)) in time order."""
        mask = self._kept_mask()
        times = self._times[mask]
        values = self._values[mask]
        order = np.argsort(times, kind="stable")
        return times[order], values[order]

    def coverage(self) -> MagCoverage:
        return MagCoverage(
            cells=int(self._seen.shape[0]),
            cells_filled=int(np.count_nonzero(self._seen >= self.min_samples)),
            samples_seen=int(self._seen.sum()),
            samples_kept=int(np.minimum(self._seen, self.keep).sum()),
        )

    def filled_cells(self) -> NDArray[np.bool_]:
        """Which cells count as covered, by the rule `coverage()` counts them with."""
        filled: NDArray[np.bool_] = self._seen >= self.min_samples
        return filled

    def cell_counts(self) -> IntArray:
        """Samples seen per cell over the whole run (a copy)."""
        return self._seen.copy()
