"""The words every package shares: which sensors, which fit methods, which models, how many faces.

Defined here once so that a word means one thing everywhere. Each ``Literal`` has a tuple
beside it in the same order, for validation messages and for iterating in a stable order.

- `Sensor`: the three sensors of an MPU-9255 that a session calibrates and the registry
  stores (the gyroscope gets a bias from the still holds).
- `FieldSensor`: the two that measure a field of known magnitude (gravity, the geomagnetic
  field); only these go through the norm-constrained fit (`icocal.calibration.fit`).
- `Method`: how that fit weights its samples; `ModelKind`: the shape of K.
"""

from __future__ import annotations

from typing import Literal

Sensor = Literal["accel", "gyro", "mag"]
SENSORS: tuple[Sensor, ...] = ("accel", "gyro", "mag")

FieldSensor = Literal["accel", "mag"]
FIELD_SENSORS: tuple[FieldSensor, ...] = ("accel", "mag")

Method = Literal["robust", "paper", "lm"]
METHODS: tuple[Method, ...] = ("robust", "paper", "lm")

ModelKind = Literal["diagonal", "full"]
MODEL_KINDS: tuple[ModelKind, ...] = ("diagonal", "full")

# The fixture is a regular icosahedron: 20 faces, numbered 1..20 (icocal.geometry).
FACE_COUNT = 20

__all__ = [
    "FACE_COUNT",
    "FIELD_SENSORS",
    "METHODS",
    "MODEL_KINDS",
    "SENSORS",
    "FieldSensor",
    "Method",
    "ModelKind",
    "Sensor",
]
