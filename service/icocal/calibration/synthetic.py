"""Simulated raw data with known truth, shared by tests, the demo and the benchmarks.

Raw samples follow the paper's model inverted: raw = K^-1 (reference * u) - b + v,
u a unit direction, v Gaussian noise on the raw reading (Peng et al. 2022, eq. 5).

Outlier models (the paper does not specify one; these are ours):

- ``scattered``: a random share of samples, anywhere on the sphere, each gets an
  independent disturbance vector of random direction and a magnitude uniform in
  [0.2, 0.6] x reference (e.g. a passing magnet or a knock on the fixture).
- ``paper_region``: the Section IV reproduction. Samples whose true direction
  lies within 25 degrees of +x (about 5 % of them) are pushed outward along
  their direction by a random 0-25 uT (interference that adds to the field over
  a region of poses, the paper's pink region) plus 3 uT isotropic scatter.
  Chosen so that plain LM lands close to the paper's LM row (s_x near 1.0,
  b_x near -6 uT).
- ``spikes``: a small share of single samples, each off by 1-3 x the reference in
  a random direction (a corrupted transfer, a bit flip in a register pair).
- ``disturbed_cap``: every sample whose true direction lies within a cap around a
  random axis gets a fresh isotropic disturbance of 3-8 x the noise (a fluctuating
  field over a region of poses: a motor running while the fixture points there).
- ``drift``: from some point of the recording on (in sample order), an offset that
  grows linearly to a given size along a random direction (a vehicle parking
  beside the bench, a magnetised tool left on it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from icocal.calibration.models import FloatArray, SensorModel
from icocal.geometry import rotation_about

# Peng et al. 2022, Section IV-A: reference magnetometer parameters and field.
PAPER_K = np.diag([1.2306, 0.9927, 1.1609])
PAPER_B = np.array([-3.6071, 22.7945, -16.1675])  # uT
PAPER_FIELD_UT = 32.0
PAPER_NOISE_UT = 2.0
PAPER_REGION_DEG = 25.0  # our outlier model, not the paper's (it gives none)


@dataclass(frozen=True)
class SyntheticSet:
    raw: FloatArray  # (N, 3)
    truth: SensorModel
    reference: float
    inlier: FloatArray  # bool (N,)
    directions: FloatArray  # true unit directions (N, 3)


def random_directions(n: int, rng: np.random.Generator) -> FloatArray:
    v = rng.normal(size=(n, 3))
    u: FloatArray = v / np.linalg.norm(v, axis=1, keepdims=True)
    return u


def random_model(
    rng: np.random.Generator, kind: str, reference: float, bias_fraction: float = 0.5
) -> SensorModel:
    """K scales 0.8-1.25, off-diagonals up to 0.05 (full), |b_i| up to bias_fraction * ref."""
    K = np.diag(rng.uniform(0.8, 1.25, 3))
    if kind == "full":
        off = rng.uniform(-0.05, 0.05, 3)
        K[0, 1] = K[1, 0] = off[0]
        K[0, 2] = K[2, 0] = off[1]
        K[1, 2] = K[2, 1] = off[2]
    b = rng.uniform(-bias_fraction, bias_fraction, 3) * reference
    return SensorModel(K, b, "full" if kind == "full" else "diagonal")


def simulate(
    truth: SensorModel,
    reference: float,
    directions: FloatArray,
    noise_std: float,
    rng: np.random.Generator,
) -> FloatArray:
    raw = truth.invert(reference * directions)
    noisy: FloatArray = raw + rng.normal(scale=noise_std, size=raw.shape)
    return noisy


def add_scattered_outliers(
    raw: FloatArray,
    fraction: float,
    reference: float,
    rng: np.random.Generator,
    magnitude: tuple[float, float] = (0.2, 0.6),
) -> tuple[FloatArray, FloatArray]:
    """Disturb a random ``fraction`` of samples; returns (raw, inlier mask)."""
    n = raw.shape[0]
    count = round(fraction * n)
    chosen = rng.choice(n, size=count, replace=False)
    out = raw.copy()
    sizes = rng.uniform(*magnitude, size=count) * reference
    out[chosen] += random_directions(count, rng) * sizes[:, None]
    inlier = np.ones(n, dtype=bool)
    inlier[chosen] = False
    return out, inlier


def sphere_set(
    truth: SensorModel,
    reference: float,
    n: int,
    noise_std: float,
    rng: np.random.Generator,
    *,
    outlier_fraction: float = 0.0,
) -> SyntheticSet:
    directions = random_directions(n, rng)
    raw = simulate(truth, reference, directions, noise_std, rng)
    inlier = np.ones(n, dtype=bool)
    if outlier_fraction > 0:
        raw, inlier = add_scattered_outliers(raw, outlier_fraction, reference, rng)
    return SyntheticSet(raw, truth, reference, inlier, directions)


def face_means_set(
    truth: SensorModel,
    reference: float,
    normals: FloatArray,
    noise_std: float,
    rng: np.random.Generator,
    *,
    outlier_count: int = 0,
    magnitude: tuple[float, float] = (0.2, 0.6),
) -> SyntheticSet:
    """Accelerometer face means: one sample per face normal (e.g. the icosahedron's 20,
    from icocal.geometry), the fixture turned by a random rotation, ``noise_std`` on
    each mean; ``outlier_count`` faces disturbed as in ``add_scattered_outliers``
    (a knock or a tilt during that face's capture)."""
    axis = random_directions(1, rng)[0]
    angle = float(rng.uniform(0.0, 2.0 * np.pi))
    # The fixture turned at random, so faces do not sit on the sensor axes.
    rotation = rotation_about(axis, angle)
    directions = np.asarray(normals, dtype=np.float64) @ rotation.T
    raw = simulate(truth, reference, directions, noise_std, rng)
    inlier = np.ones(raw.shape[0], dtype=bool)
    if outlier_count:
        raw, inlier = add_scattered_outliers(
            raw, outlier_count / raw.shape[0], reference, rng, magnitude
        )
    return SyntheticSet(raw, truth, reference, inlier, directions)


def paper_section4(rng: np.random.Generator, n: int = 2000) -> SyntheticSet:
    """The magnetometer scenario of Peng et al. 2022, Section IV (outlier model: module doc)."""
    truth = SensorModel(PAPER_K, PAPER_B)
    directions = random_directions(n, rng)
    raw = simulate(truth, PAPER_FIELD_UT, directions, PAPER_NOISE_UT, rng)
    in_region = directions[:, 0] > np.cos(np.radians(PAPER_REGION_DEG))
    count = int(in_region.sum())
    push = rng.uniform(0.0, 25.0, size=count)
    raw[in_region] += directions[in_region] * push[:, None]
    raw[in_region] += rng.normal(scale=3.0, size=(count, 3))
    return SyntheticSet(raw, truth, PAPER_FIELD_UT, ~in_region, directions)


def magnitude_error_vs_truth(
    estimate: SensorModel, truth: SensorModel, reference: float, n: int = 2000, seed: int = 7
) -> float:
    """RMS of |estimate(noise-free raw)| / reference - 1 over uniform directions (a fraction)."""
    u = random_directions(n, np.random.default_rng(seed))
    raw = truth.invert(reference * u)
    rel = np.linalg.norm(estimate.apply(raw), axis=1) / reference - 1.0
    return float(np.sqrt(np.mean(rel * rel)))


def add_spikes(
    raw: FloatArray,
    fraction: float,
    reference: float,
    rng: np.random.Generator,
) -> tuple[FloatArray, FloatArray]:
    """Isolated spikes (module doc); returns (raw, inlier mask)."""
    return add_scattered_outliers(raw, fraction, reference, rng, magnitude=(1.0, 3.0))


def add_disturbed_cap(
    raw: FloatArray,
    directions: FloatArray,
    noise_std: float,
    rng: np.random.Generator,
    *,
    half_angle_deg: float = 30.0,
    scatter: tuple[float, float] = (3.0, 8.0),
) -> tuple[FloatArray, FloatArray]:
    """A cap of directions disturbed by a fluctuating field (module doc); (raw, inlier)."""
    axis = random_directions(1, rng)[0]
    inside = directions @ axis > np.cos(np.radians(half_angle_deg))
    count = int(inside.sum())
    sizes = rng.uniform(*scatter, size=count) * noise_std
    out = raw.copy()
    out[inside] += rng.normal(size=(count, 3)) * sizes[:, None]
    return out, ~inside


def add_drift(
    raw: FloatArray, size: float, rng: np.random.Generator, *, start: float = 0.7
) -> tuple[FloatArray, FloatArray]:
    """An offset drifting away over the last part of the recording (module doc).

    From the sample at ``start`` (a share of the sample order) to the last, an
    offset grows linearly to ``size`` along a random direction; returns (raw, inlier
    mask), the inliers being the samples before the drift began."""
    n = raw.shape[0]
    first = round(start * n)
    ramp = np.zeros(n)
    ramp[first:] = np.linspace(0.0, 1.0, n - first)
    drifted: FloatArray = raw + ramp[:, None] * (size * random_directions(1, rng)[0])
    inlier = np.zeros(n, dtype=bool)
    inlier[:first] = True
    return drifted, inlier


def soft_iron_model(rng: np.random.Generator, reference: float, cross: float = 0.15) -> SensorModel:
    """A full K with off-diagonals up to ``cross`` (strong soft iron), scales 0.8-1.25."""
    K = np.diag(rng.uniform(0.8, 1.25, 3))
    off = rng.uniform(-cross, cross, 3)
    K[0, 1] = K[1, 0] = off[0]
    K[0, 2] = K[2, 0] = off[1]
    K[1, 2] = K[2, 1] = off[2]
    return SensorModel(K, rng.uniform(-0.5, 0.5, 3) * reference, "full")


def held_directions(
    rng: np.random.Generator, holds: int, per_hold: int, per_turn: int
) -> FloatArray:
    """Directions in a session's time order: ``holds`` rests at random orientations of
    ``per_hold`` samples each (one direction), joined by turns of ``per_turn`` samples
    along the great circle to the next rest (the fixture rolled over by hand). What
    a session's magnetometer records, in the order it hands the samples to the fit."""
    rests = random_directions(holds, rng)
    parts: list[FloatArray] = []
    for i in range(holds):
        parts.append(np.repeat(rests[i : i + 1], per_hold, axis=0))
        if i + 1 < holds and per_turn:
            a, b = rests[i], rests[i + 1]
            angle = float(np.arccos(np.clip(a @ b, -1.0, 1.0)))
            if angle < 1e-9:
                parts.append(np.repeat(a[None], per_turn, axis=0))
                continue
            s = np.linspace(0.0, 1.0, per_turn + 2)[1:-1, None]
            arc = (np.sin((1.0 - s) * angle) * a + np.sin(s * angle) * b) / np.sin(angle)
            parts.append(arc)
    return np.concatenate(parts)
