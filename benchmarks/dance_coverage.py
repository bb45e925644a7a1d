"""Magnetometer coverage of the simulated operator's dance, against the earlier dance.

Run from the repository root:

    .venv/bin/python benchmarks/dance_coverage.py

For several dance lengths, the field as each sensor sees it, M^T R(t)^T m, is
sampled at the AK8963's 100 Hz and filed into the segmenter's HEALPix nside-4
grid (192 cells, a cell counts with >= 3 samples). Mountings M are 20 uniform
random rotations; the table gives the worst and the mean fraction and the
peak turn rate. Baseline: the earlier dance, R = Rz(a1) Rx(a2) Rz(a3) R0 with
a_i = A_i (1 - cos(2 pi k_i t / T)), k = (1, 2, 3), each angle's rate capped at
1 rad/s, rebuilt here from its old definition. A second table shows what a
spiral planned around the default field covers when the real field differs.
Takes a few seconds.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from icocal.geometry import Icosahedron  # noqa: E402
from icocal.hardware.sim import DEFAULT_FIELD_UT  # noqa: E402
from icocal.hardware.sim.motion import Dance, rotations_about  # noqa: E402
from icocal.hardware.sim.operator import DANCE_MAX_RATE  # noqa: E402
from icocal.segmentation.coverage import healpix_ring_index  # noqa: E402

FloatArray = NDArray[np.float64]
MAG_HZ = 100.0  # AK8963 continuous mode 2
MOUNTINGS = 20
_Z, _X = np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0])


def random_rotations(n: int, rng: np.random.Generator) -> FloatArray:
    """Uniform on SO(3): normalised Gaussian quaternions."""
    q = rng.normal(size=(n, 4))
    w, x, y, z = (q / np.linalg.norm(q, axis=1, keepdims=True)).T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=1,
    )


def coverage(rotation: FloatArray, field: FloatArray, mountings: FloatArray) -> FloatArray:
    seen = np.einsum("nji,j->ni", rotation, field)
    out = []
    for m in mountings:
        counts = np.bincount(healpix_ring_index(seen @ m, 4), minlength=192)
        out.append(np.mean(counts >= 3))
    return np.array(out)


def old_dance(t: FloatArray, duration: float, r0: FloatArray) -> tuple[FloatArray, FloatArray]:
    """The earlier three-Euler-angle dance: rotations and |omega|."""
    cycles = (1, 2, 3)
    amps = [
        min(a, 1.0 * duration / (2 * math.pi * k))
        for a, k in zip((math.pi, math.pi / 3, math.pi), cycles, strict=True)
    ]
    w = [2 * math.pi * k / duration for k in cycles]
    ang = [a * (1 - np.cos(wk * t)) for a, wk in zip(amps, w, strict=True)]
    rate = [a * wk * np.sin(wk * t) for a, wk in zip(amps, w, strict=True)]
    rz1, rx, rz3 = (
        rotations_about(_Z, ang[0]),
        rotations_about(_X, ang[1]),
        rotations_about(_Z, ang[2]),
    )
    omega = rate[0][:, None] * _Z + rate[1][:, None] * (rz1 @ _X)
    omega += rate[2][:, None] * ((rz1 @ rx) @ _Z)
    return rz1 @ rx @ rz3 @ r0, np.linalg.norm(omega, axis=1)


def main() -> int:
    rng = np.random.default_rng(0)
    mountings = random_rotations(MOUNTINGS, rng)
    r0 = Icosahedron().resting_rotation(1, 0.0)
    centre = np.array([0.0, 0.0, 0.075])
    field = np.array(DEFAULT_FIELD_UT)
    print(f"HEALPix nside 4, >= 3 samples per cell, {MOUNTINGS} random mountings, dance alone")
    print(
        f"{'dance_s':>7} | {'turns':>5} {'peak dps':>8} {'min':>6} {'mean':>6} | "
        f"{'old peak':>8} {'old min':>7} {'old mean':>8} | {'ratio mean':>10}"
    )
    for duration in (5.0, 10.0, 15.0, 20.0, 30.0):
        dance = Dance.create(0.0, duration, r0, centre, field_world=field, max_rate=DANCE_MAX_RATE)
        t = np.arange(0.0, duration, 1.0 / MAG_HZ)
        state = dance.evaluate(t)
        new = coverage(state.rotation, field, mountings)
        peak = math.degrees(float(np.linalg.norm(state.omega, axis=1).max()))
        old_rot, old_rate = old_dance(t, duration, r0)
        old = coverage(old_rot, field, mountings)
        print(
            f"{duration:7.0f} | {dance.plan.turns:5d} {peak:8.1f}"
            f" {new.min():6.3f} {new.mean():6.3f}"
            f" | {math.degrees(old_rate.max()):8.1f} {old.min():7.3f} {old.mean():8.3f}"
            f" | {new.mean() / old.mean():10.2f}"
        )
    print("\n20 s spiral planned around the default field (inclination 65 deg, x = north),")
    print("real field elsewhere:")
    t = np.arange(0.0, 20.0, 1.0 / MAG_HZ)
    planned = Dance.create(0.0, 20.0, r0, centre, field_world=field, max_rate=DANCE_MAX_RATE)
    rotation = planned.evaluate(t).rotation
    cases = [(f"inclination {i:+d} deg", i, 0) for i in (0, 30, 50, 65, 80, 90, -65)]
    cases += [(f"declination {d:d} deg", 65, d) for d in (10, 30, 90)]
    for label, inc, dec in cases:
        i, d = math.radians(inc), math.radians(dec)
        real = np.array([math.cos(i) * math.cos(d), math.cos(i) * math.sin(d), -math.sin(i)])
        cov = coverage(rotation, real, mountings[:10])
        print(f"  {label:22s} min {cov.min():.3f} mean {cov.mean():.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
