"""Magnetometer sphere grid, coverage and the bounded sample store."""

from __future__ import annotations

import numpy as np

from icocal.segmentation import (
    Complete,
    CoverageUpdate,
    FaceSegmenter,
    MagReservoir,
    SegmenterConfig,
    healpix_ring_index,
)
from tests.segmentation.helpers import feed_all
from tests.segmentation.stream import StreamBuilder


def _uniform_directions(n: int, seed: int) -> np.ndarray:
    v = np.random.default_rng(seed).normal(size=(n, 3))
    unit: np.ndarray = v / np.linalg.norm(v, axis=1, keepdims=True)
    return unit


def test_healpix_cells_have_equal_area() -> None:
    for nside in (3, 4, 8):
        cells = 12 * nside * nside
        idx = healpix_ring_index(_uniform_directions(400_000, nside), nside)
        assert idx.min() == 0 and idx.max() == cells - 1
        counts = np.bincount(idx, minlength=cells)
        expected = 400_000 / cells
        chi2 = float(np.sum((counts - expected) ** 2 / expected))
        # chi-square with cells-1 degrees of freedom: mean cells-1, sd sqrt(2(cells-1)).
        assert chi2 < cells - 1 + 6 * np.sqrt(2 * (cells - 1)), (nside, chi2)


def test_healpix_cells_are_compact() -> None:
    # Every cell's points lie within a small cap (cells are not slivers).
    nside = 4
    v = _uniform_directions(100_000, 9)
    idx = healpix_ring_index(v, nside)
    for cell in range(0, 192, 7):
        pts = v[idx == cell]
        centre = pts.mean(axis=0)
        centre /= np.linalg.norm(centre)
        worst = np.degrees(np.arccos(np.clip(pts @ centre, -1, 1))).max()
        assert worst < 15.0


def test_coverage_grows_with_rotation_and_saturates() -> None:
    builder = StreamBuilder(seed=41)
    builder.rest(1, 3.0).tumble(200.0, rate_a_dps=90.0, rate_b_dps=31.0, rate_c_dps=13.0)
    stream = builder.build()
    seg = FaceSegmenter(SegmenterConfig(hold_s=1.0, required_faces=1, mag_coverage_required=0.9))
    events: list = []  # type: ignore[type-arg]
    fractions = []
    for block in stream.blocks(500):
        events.extend(seg.feed(block))
        fractions.append((float(block.t[-1]), seg.coverage.fraction))
    at_rest = [f for t, f in fractions if t < 2.9]
    assert max(at_rest) < 0.05  # a still fixture sees one direction
    values = np.array([f for _, f in fractions])
    assert np.all(np.diff(values) >= 0)
    assert values[-1] > 0.97
    # Saturation: the last quarter of the run adds almost nothing.
    quarter = len(values) // 4
    assert values[-1] - values[-quarter] < 0.03
    assert values[len(values) // 4] < values[-1] - 0.2
    updates = [e for e in events if isinstance(e, CoverageUpdate)]
    assert updates and updates[-1].coverage.cells_filled == seg.coverage.cells_filled
    assert sum(isinstance(e, Complete) for e in events) == 1


def test_kept_samples_stay_bounded_in_a_long_run() -> None:
    keep = 8
    store = MagReservoir(4, keep, 1, np.zeros(3), seed=1)
    rng = np.random.default_rng(2)
    total = 0
    for _ in range(200):  # 400k samples: a bit over an hour at 100 Hz
        v = rng.normal(size=(2000, 3)) * 40.0
        t = (total + np.arange(2000)) / 100.0
        store.add(t, v)
        total += 2000
        assert store.coverage().samples_kept <= 192 * keep
    cov = store.coverage()
    assert cov.samples_seen == total
    assert cov.samples_kept == 192 * keep
    times, values = store.samples()
    assert values.shape == (192 * keep, 3)
    assert np.all(np.diff(times) >= 0)
    # Reservoir: the kept set is spread over the whole run, not its start or end.
    span = total / 100.0
    hist = np.histogram(times, bins=4, range=(0, span))[0]
    assert np.all(np.abs(hist - hist.mean()) < 5 * np.sqrt(hist.mean()))
    # Each kept vector sits in the cell it was filed under: per-cell counts agree.
    kept_cells = np.bincount(healpix_ring_index(values, 4), minlength=192)
    assert np.array_equal(kept_cells, np.minimum(store.cell_counts(), keep))


def test_segmenter_store_is_bounded_and_matches_coverage() -> None:
    builder = StreamBuilder(seed=42)
    builder.rest(1, 1.0).tumble(60.0, rate_a_dps=120.0, rate_b_dps=47.0)
    stream = builder.build()
    config = SegmenterConfig(hold_s=1.0, mag_keep_per_cell=4)
    seg = FaceSegmenter(config)
    feed_all(seg, stream, block=1000)
    kept = seg.mag_samples()
    cov = seg.coverage
    assert cov.samples_seen == stream.mag.shape[0]
    assert kept.shape == (cov.samples_kept, 3)
    assert cov.samples_kept <= 192 * 4
    # Kept samples are real readings from the stream.
    stream_rows = {tuple(r) for r in stream.mag}
    assert all(tuple(r) in stream_rows for r in kept)


def test_covered_cells_are_the_cells_that_saw_enough_samples() -> None:
    min_samples = 3
    store = MagReservoir(4, 8, min_samples, np.zeros(3), seed=1)
    # Two samples into every cell, then a third into cells 0..9 only: those ten count.
    directions = _uniform_directions(200_000, 5)
    cells = healpix_ring_index(directions, 4)
    firsts = [directions[cells == c][:3] for c in range(192)]
    for round_ in range(2):
        store.add(np.full(192, float(round_)), np.array([f[round_] for f in firsts]) * 40.0)
    store.add(np.full(10, 2.0), np.array([firsts[c][2] for c in range(10)]) * 40.0)
    filled = store.filled_cells()
    assert filled.shape == (192,)
    assert np.flatnonzero(filled).tolist() == list(range(10))
    assert int(filled.sum()) == store.coverage().cells_filled
