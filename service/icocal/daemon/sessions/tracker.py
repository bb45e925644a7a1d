"""Per-session segmenters, hosted in a worker process by `ProcessActor`.

The session manager sends each poll's blocks here and gets back the progress
events and a compact view per device; when collection ends it asks for the fit
inputs. Deterministic given its inputs (the segmenter's clock is the sample
timestamps), which is what the actor's replay after a crash relies on.

Mountings not configured are found here, from all devices' holds together
(segmentation/mountings.py). Until a device's mounting is known its auto-mode captures
have no face number yet: their capture and completion events are held back, and
released with their faces once the mounting is determined. In triggered mode the
declarations name the faces, so captures go out at once.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from icocal.samples import SampleBlock
from icocal.segmentation import (
    Complete,
    DeclareResult,
    FaceCapture,
    FaceCaptured,
    FaceRefused,
    FaceSegmenter,
    PoseUpdate,
    ProgressEvent,
    SegmenterConfig,
    SegmenterMode,
)
from icocal.segmentation.mountings import MountingFinder
from icocal.segmentation.transitions import GyroTransition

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
    mounting: tuple[tuple[float, ...], ...] | None = None  # sensor -> fixture, once known
    mounting_status: str = ""
    failure: str | None = None  # a coded reason the device cannot go on (it moved)


@dataclass(frozen=True)
class FitInputs:
    """Everything the fit needs from the segmenter of one device."""

    captures: tuple[FaceCapture, ...]
    mag_samples: FloatArray
    mag_coverage: float
    temp_min_c: float | None
    temp_max_c: float | None
    mounting: FloatArray | None = None  # sensor -> fixture
    mounting_source: str | None = None  # "configured", "estimated" or "declared"
    # The gyroscope's samples between consecutive captures, and the spans not kept.
    transitions: tuple[GyroTransition, ...] = ()
    transitions_not_kept: int = 0


def _provisional(seg: FaceSegmenter) -> bool:
    """True while some capture of seg has no face number yet (auto mode, no mounting)."""
    return any(face < 0 for face in seg.captures)


class SessionTracker:
    def __init__(
        self,
        configs: Mapping[str, SegmenterConfig],
        mountings: Mapping[str, FloatArray | None],
    ) -> None:
        """mountings: a device's configured mounting, or None to find it in the session."""
        self.segmenters = {
            dev: FaceSegmenter(
                cfg, mounting=mountings.get(dev), mounting_unknown=mountings.get(dev) is None
            )
            for dev, cfg in configs.items()
        }
        self.samples = dict.fromkeys(configs, 0)
        configured = {d: m for d, m in mountings.items() if m is not None and d in configs}
        first = next(iter(self.segmenters.values()))
        self.finder = MountingFinder(
            list(configs),
            configured,
            first.fixture,
            triggered=first.config.mode is SegmenterMode.TRIGGERED,
        )
        self._held: dict[str, list[ProgressEvent]] = {dev: [] for dev in configs}

    def feed(
        self, blocks: Mapping[str, Sequence[SampleBlock]]
    ) -> dict[str, tuple[list[ProgressEvent], DeviceView]]:
        fed: dict[str, list[ProgressEvent]] = {}
        for dev, dev_blocks in blocks.items():
            seg = self.segmenters[dev]
            events = seg.feed_many(dev_blocks) if dev_blocks else []
            self.samples[dev] += sum(len(b) for b in dev_blocks)
            fed[dev] = self._screen(dev, events)
        for dev, rotation in self.finder.solve().items():
            labels = self.segmenters[dev].set_mounting(rotation)
            fed.setdefault(dev, []).extend(self._release(dev, labels))
        return {dev: (events, self.view(dev)) for dev, events in fed.items()}

    def _screen(self, dev: str, events: list[ProgressEvent]) -> list[ProgressEvent]:
        """Pass on what has a face number; hold back captures that have none yet."""
        seg = self.segmenters[dev]
        out: list[ProgressEvent] = []
        for raw in events:
            event = raw
            if isinstance(event, FaceCaptured):
                self.finder.add(dev, event.capture)
                if event.capture.face < 0:  # provisional: no face number yet
                    self._held[dev].append(event)
                    continue
            elif isinstance(event, Complete) and _provisional(seg):
                self._held[dev].append(event)
                continue
            elif isinstance(event, PoseUpdate) and event.face is not None and event.face < 0:
                event = dataclasses.replace(event, face=None)
            elif isinstance(event, FaceRefused) and (event.measured_face or 0) < 0:
                event = dataclasses.replace(event, measured_face=None)
            out.append(event)
        return out

    def _release(self, dev: str, labels: Mapping[int, int]) -> list[ProgressEvent]:
        """The held-back events of a device whose mounting is now known, with faces."""
        seg = self.segmenters[dev]
        out: list[ProgressEvent] = []
        count = 0
        for event in self._held.pop(dev, []):
            if isinstance(event, FaceCaptured):
                face = labels.get(event.capture.face)
                if face is None:
                    continue  # on no face after all: captured again when next held
                count += 1
                out.append(
                    dataclasses.replace(event, capture=seg.captures[face], faces_captured=count)
                )
            elif isinstance(event, Complete) and seg.is_complete:
                out.append(dataclasses.replace(event, faces=tuple(sorted(seg.captures))))
        self._held[dev] = []
        return out

    def view(self, dev: str) -> DeviceView:
        seg = self.segmenters[dev]
        found = self.finder.devices[dev]
        rotation = seg.mounting if seg.mounting_known else None
        return DeviceView(
            seg.state.value,
            seg.current_face if (seg.current_face or 0) > 0 else None,
            seg.next_face,
            tuple(sorted(f for f in seg.captures if f > 0)),
            seg.coverage.fraction,
            seg.is_complete and not _provisional(seg),
            self.samples[dev],
            np.where(seg.coverage_cells, ord("1"), ord("0")).astype(np.uint8).tobytes().decode(),
            tuple(tuple(float(v) for v in row) for row in rotation)
            if rotation is not None
            else None,
            found.status,
            found.failure,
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
            seg.mounting,
            self.finder.devices[dev].source if seg.mounting_known else None,
            seg.transitions(),
            seg.transition_counts.too_long + seg.transition_counts.interrupted,
        )
