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

from icocal.daemon.fitjob import FitJob, run_fit_job
from icocal.daemon.gyro_fit import fit_from_transitions
from icocal.hardware.sim import SimBench, TruthSpread
from icocal.quality import FieldFitQuality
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


def test_a_drifting_accelerometer_bias_does_not_bend_the_gyroscopes_k() -> None:
    """A 15 degC warm-up with the bias drifting (datasheet order, 1.5 mg/degC and up):
    the fit job applies the accelerometer's fitted temperature coefficient to each hold's
    gravity before the turns are fitted. Without it K was off by 5.8e-3 here."""
    spread = TruthSpread(mounting="random", accel_b_per_c=0.015, temp_rise_c=15.0, temp_tau_s=150.0)
    bench = SimBench.stepped(1, seed=8, spread=spread)
    dev = bench.device_ids[0]
    truth = bench.truth(dev)

    def make(dev_id: str) -> FaceSegmenter:
        centre = tuple(float(c) for c in -truth.mag_b)
        cfg = SegmenterConfig(hold_s=2.0, mag_center_ut=centre)
        return FaceSegmenter(cfg, mounting=truth.mounting)

    session = Session(bench, make, seed=2)
    bench.operator.run("random", hold_s=3.0, transition_s=1.5)
    session.run_to_end()
    seg = session.devices[dev].segmenter
    caps = [seg.captures[f] for f in sorted(seg.captures)]
    job = FitJob(
        device_id=dev,
        sensors=("accel", "gyro"),
        face_numbers=np.array([c.face for c in caps], dtype=float),
        face_accel=np.array([c.accel.mean for c in caps]),
        face_counts=np.array([c.accel.n for c in caps], dtype=float),
        face_gyro=np.array([c.gyro.mean for c in caps]),
        face_temp=np.array([c.temp.mean[0] for c in caps]),
        mag_samples=np.zeros((0, 3)),
        accel_reference=float(bench.gravity_ms2),
        mag_reference=None,
        mag_coverage=0.0,
        faces_required=20,
        mag_coverage_required=0.0,
        gyro_model="full",
        transitions=seg.transitions(),
        gyro_full_scale_rad_s=FULL_SCALE,
    )
    out = {o.sensor: o for o in run_fit_job(job)}
    accel, gyro = out["accel"], out["gyro"]
    assert isinstance(accel.quality, FieldFitQuality) and accel.quality.temperature is not None
    assert accel.quality.temperature.observable  # the coefficient is what is applied
    assert gyro.accepted and gyro.K is not None, gyro.reasons
    np.testing.assert_allclose(gyro.K, truth.gyro_K_observable(), rtol=0, atol=5e-4)
