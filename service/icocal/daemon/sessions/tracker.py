"""Per-session segmenters, hosted in a worker process by `ProcessActor`.

The session manager sends each poll's blocks here and gets back the progress
events and a compact view per device; when collection ends it asks for the fit
inputs. Deterministic given its inputs (the segmenter's clock is the sample
timestamps), which is what the actor's replay after a crash relies on.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from icocal.samples import SampleBlock
from icocal.segmentation import (
    DeclareResult,
    FaceCapture,
    FaceSegmenter,
    ProgressEvent,
    SegmenterConfig,
)

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class DeviceView:
    """What the API shows of one device while it collects."""

    state: str
    face: int | None
    next_face: int | None
    faces: tuple[int, ...]
    coverage: float
    complete: bool
    samples: int
    # One character per magnetometer cell, "1" covered, "0" not: what the dashboard maps.
    mag_cells: str = ""


@dataclass(frozen=True)
class FitInputs:
    """Everything the fit needs from the segmenter of one device."""

    captures: tuple[FaceCapture, ...]
    mag_samples: FloatArray
    mag_coverage: float
    temp_min_c: float | None
    temp_max_c: float | None


class SessionTracker:
    def __init__(self, configs: Mapping[str, SegmenterConfig],
                 mountings: Mapping[str, FloatArray | None]) -> None:  # fmt: skip
        self.segmenters = {
            dev: FaceSegmenter(cfg, mounting=mountings.get(dev)) for dev, cfg in configs.items()
        }
        self.samples = dict.fromkeys(configs, 0)

    def feed(
        self, blocks: Mapping[str, Sequence[SampleBlock]]
    ) -> dict[str, tuple[list[ProgressEvent], DeviceView]]:
        out: dict[str, tuple[list[ProgressEvent], DeviceView]] = {}
        for dev, dev_blocks in blocks.items():
            seg = self.segmenters[dev]
            events = seg.feed_many(dev_blocks) if dev_blocks else []
            self.samples[dev] += sum(len(b) for b in dev_blocks)
            out[dev] = (events, self.view(dev))
        return out

    def view(self, dev: str) -> DeviceView:
        seg = self.segmenters[dev]
        return DeviceView(
            seg.state.value,
            seg.current_face,
            seg.next_face,
            tuple(sorted(seg.captures)),
            seg.coverage.fraction,
            seg.is_complete,
            self.samples[dev],
            np.where(seg.coverage_cells, ord("1"), ord("0")).astype(np.uint8).tobytes().decode(),
        )

    def declare(self, dev: str, face: int) -> DeclareResult:
        return self.segmenters[dev].declare_face(face)

    def fit_inputs(self, dev: str) -> FitInputs:
        seg = self.segmenters[dev]
        captures = tuple(seg.captures[f] for f in sorted(seg.captures))
        temps = [float(c.temp.mean[0]) for c in captures]
        return FitInputs(
            captures,
            seg.mag_samples(),
            seg.coverage.fraction,
            min(temps) if temps else None,
            max(temps) if temps else None,
        )
