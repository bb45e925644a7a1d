"""Disturbances the operator and the room add on top of the clean fixture motion."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class Perturbations:
    """Rates are expected events per hold (Poisson); amplitudes in SI units and uT."""

    bumps_per_hold: float = 0.0
    bump_peak_ms2: float = 3.0
    bump_width_s: float = 0.02
    vibration_ms2: float = 0.0  # sinusoid amplitude during every hold
    vibration_hz: float = 30.0
    mag_disturbances_per_hold: float = 0.0
    mag_disturbance_ut: float = 30.0
    mag_disturbance_s: float = 1.0

    def __post_init__(self) -> None:
        for name in ("bumps_per_hold", "vibration_ms2", "mag_disturbances_per_hold"):
            if getattr(self, name) < 0:
                raise ValueError(f"perturbation {name} must be >= 0")
        if self.bump_width_s <= 0 or self.mag_disturbance_s <= 0 or self.vibration_hz <= 0:
            raise ValueError("perturbation durations and frequencies must be > 0")


# A bump acts within this many widths of its centre (exp(-12.5) of its peak at the
# edge, far below one LSB) and not at all beyond, so that a sample's value does not
# depend on which other samples it is evaluated with (the chips' frame batches).
BUMP_REACH_WIDTHS = 5.0

EventKind = Literal["bumps", "vibrations", "fields"]
EVENT_KINDS: tuple[EventKind, ...] = ("bumps", "vibrations", "fields")


@dataclass
class PerturbationTrack:
    """All scheduled events, only ever appended. Each evaluation looks at the events
    whose time span meets the samples' (found in arrays of the spans, not by a loop
    over a track that grows with every session)."""

    bumps: list[tuple[float, FloatArray, float, float]] = field(default_factory=list)
    vibrations: list[tuple[float, float, FloatArray, float, float]] = field(default_factory=list)
    fields: list[tuple[float, float, FloatArray]] = field(default_factory=list)
    # kind -> (events covered, their starts, their ends), extended when a kind grows
    _spans: dict[EventKind, tuple[int, FloatArray, FloatArray]] = field(
        default_factory=dict, init=False, repr=False, compare=False
    )

    def schedule_hold(
        self, t0: float, t1: float, spec: Perturbations, rng: np.random.Generator
    ) -> None:
        duration = t1 - t0
        for _ in range(rng.poisson(spec.bumps_per_hold)):
            d = rng.normal(size=3)
            d /= np.linalg.norm(d)
            centre = t0 + rng.uniform(0.1, 0.9) * duration
            self.bumps.append((centre, d, spec.bump_peak_ms2, spec.bump_width_s))
        if spec.vibration_ms2 > 0:
            d = rng.normal(size=3)
            d /= np.linalg.norm(d)
            self.vibrations.append((t0, t1, d, spec.vibration_ms2, spec.vibration_hz))
        for _ in range(rng.poisson(spec.mag_disturbances_per_hold)):
            length = min(spec.mag_disturbance_s, 0.8 * duration)
            start = t0 + rng.uniform(0.0, duration - length)
            v = rng.normal(size=3)
            v *= spec.mag_disturbance_ut / np.linalg.norm(v)
            self.fields.append((start, start + length, v))

    def _count(self, kind: EventKind) -> int:
        if kind == "bumps":
            return len(self.bumps)
        return len(self.vibrations) if kind == "vibrations" else len(self.fields)

    def _span_of(self, kind: EventKind, index: int) -> tuple[float, float]:
        if kind == "bumps":
            centre, _, _, width = self.bumps[index]
            return centre - BUMP_REACH_WIDTHS * width, centre + BUMP_REACH_WIDTHS * width
        if kind == "vibrations":
            return self.vibrations[index][0], self.vibrations[index][1]
        return self.fields[index][0], self.fields[index][1]

    def _meeting(self, kind: EventKind, count: int, lo: float, hi: float) -> list[int]:
        """Indices of the first `count` events of `kind` whose span meets [lo, hi]."""
        known, starts, ends = self._spans.get(kind, (0, np.zeros(0), np.zeros(0)))
        if known < count:  # only the events added since are read
            pairs = np.array([self._span_of(kind, i) for i in range(known, count)])
            starts = np.concatenate([starts, pairs[:, 0]])
            ends = np.concatenate([ends, pairs[:, 1]])
            self._spans[kind] = (count, starts, ends)  # one assignment: whole or not at all
        meet = (starts[:count] <= hi) & (ends[:count] >= lo)
        return [int(i) for i in np.flatnonzero(meet)]

    def first_effect_from(self, bumps: int, vibrations: int, fields: int) -> float:
        """When the events after the first `bumps`, `vibrations` and `fields` of each kind
        begin to act (inf if there are none)."""
        first = math.inf
        for kind, known in zip(EVENT_KINDS, (bumps, vibrations, fields), strict=True):
            for i in range(known, self._count(kind)):
                first = min(first, self._span_of(kind, i)[0])
        return first

    def evaluate(self, t: FloatArray) -> tuple[FloatArray, FloatArray]:
        """(N, 3) extra specific force (m/s^2) and extra field (uT), both world frame."""
        accel = np.zeros((t.shape[0], 3))
        mag = np.zeros((t.shape[0], 3))
        if t.shape[0] == 0:
            return accel, mag
        lo, hi = float(t[0]), float(t[-1])
        # Counted once: the event loop may append while a bus thread evaluates.
        bumps, vibrations, fields = self.bumps, self.vibrations, self.fields
        for i in self._meeting("bumps", len(bumps), lo, hi):
            centre, d, peak, width = bumps[i]
            pulse = peak * np.exp(-0.5 * ((t - centre) / width) ** 2)
            pulse[np.abs(t - centre) > BUMP_REACH_WIDTHS * width] = 0.0
            accel += np.outer(pulse, d)
        for i in self._meeting("vibrations", len(vibrations), lo, hi):
            v0, v1, d, amp, hz = vibrations[i]
            inside = (t >= v0) & (t < v1)
            accel += np.outer(inside * amp * np.sin(2 * math.pi * hz * (t - v0)), d)
        for i in self._meeting("fields", len(fields), lo, hi):
            f0, f1, v = fields[i]
            ramp = min(0.2, 0.25 * (f1 - f0))
            w = np.clip(np.minimum(t - f0, f1 - t) / ramp, 0.0, 1.0)
            mag += np.outer(0.5 - 0.5 * np.cos(math.pi * w), v)
        return accel, mag
