"""The gyroscope's K from the transitions, on the register-level simulated bench.

Emulated chips -> driver -> FaceSegmenter (which keeps the rates between holds)
-> the gyroscope's fit, with the accelerometer and magnetometer calibrated by
the simulator's own truth (in the forms a fit recovers), so what is checked is
the transition path, the integration and the truth's frame convention.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import sqrtm

from icocal.daemon.gyro_fit import fit_from_transitions
from icocal.hardware.sim import SimBench, TruthSpread
from icocal.segmentation import FaceSegmenter, SegmenterConfig
from icocal.segmentation.transitions import BYTES_PER_SAMPLE
from tests.integration.session import Session

RATE_HZ = 500.0
FULL_SCALE = math.radians(500.0)  # the driver's default +-500 dps
TRANSITION_MAX_S = 20.0


def test_transitions_recover_the_gyroscope_k_in_the_accelerometers_calibrated_frame() -> None:
    # A larger accelerometer rotation than usual, so the frame convention matters.
    spread = TruthSpread(accel_cross=0.01, mounting="random")
    bench = SimBench.stepped(1, seed=8, spread=spread)
    dev = bench.device_ids[0]
    truth = bench.truth(dev)

    def make(dev_id: str) -> FaceSegmenter:
        centre = tuple(float(c) for c in -truth.mag_b)
        cfg = SegmenterConfig(hold_s=2.0, mag_center_ut=centre, transition_max_s=TRANSITION_MAX_S)
        return FaceSegmenter(cfg, mounting=truth.mounting)

    session = Session(bench, make, seed=2)
    bench.operator.run("random", hold_s=3.0, transition_s=1.5)
    session.run_to_end()
    seg = session.devices[dev].segmenter
    transitions = seg.transitions()
    assert len(seg.captures) == 20
    assert len(transitions) == 19 and seg.transition_counts.too_long == 0
    longest = max(tr.gyro.nbytes for tr in transitions)
    assert longest <= TRANSITION_MAX_S * RATE_HZ * BYTES_PER_SAMPLE

    accel = (np.real(sqrtm(truth.accel_K.T @ truth.accel_K)), truth.accel_b)  # as served
    mag = (truth.mag_K, truth.mag_b)
    bias = np.mean([c.gyro.mean for c in seg.captures.values()], axis=0)
    result = fit_from_transitions(transitions, bias, accel, mag, FULL_SCALE)
    assert result.accepted, result.reasons
    expected = truth.gyro_K_observable()
    # The fit had something to find: misalignment, and the accelerometer's rotation.
    assert np.abs(expected - np.eye(3)).max() > 5e-3
    assert np.abs(expected - truth.gyro_K).max() > 1e-3
    np.testing.assert_allclose(result.K, expected, rtol=0, atol=5e-4)
    se = np.array([result.standard_errors[n] for n in sorted(result.standard_errors)])
    assert np.all(se < 1e-3)
