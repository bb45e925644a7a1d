"""Decoded samples match the simulator's truth within quantisation."""

from __future__ import annotations

import numpy as np

from icocal.hardware.sim import SimBench


def test_rolling_script_decodes_to_truth_in_the_fit_convention() -> None:
    # Realistic sensor errors (full K, offsets, soft/hard iron), noise off.
    bench = SimBench.stepped(2, seed=21, noise=False, record_truth=True)
    dev = "i2c-1/0x69"
    truth = bench.truth(dev)
    driver = bench.make_driver(dev)
    driver.initialise()
    script = bench.operator.run("random", hold_s=0.4, transition_s=1.2, dance_s=2.0)
    blocks = []
    while not bench.operator.done:
        bench.clock.advance(0.025)
        blocks.append(driver.read_block())
    assert script.faces[0] == 1 and sorted(script.faces) == list(range(1, 21))
    accel = np.concatenate([b.accel for b in blocks])
    gyro = np.concatenate([b.gyro for b in blocks])
    delivered = bench.delivered_truth(dev)
    assert len(accel) == len(delivered.t) > 10_000
    # calibrated = K (raw + b) must equal the physical truth, up to one LSB of the raw value
    accel_cal = (accel + truth.accel_b) @ truth.accel_K.T
    gyro_cal = (gyro + truth.gyro_b) @ truth.gyro_K.T
    np.testing.assert_allclose(accel_cal, delivered.accel, atol=1.02 * 9.80665 / 8192 * 0.51)
    np.testing.assert_allclose(gyro_cal, delivered.gyro, atol=1.02 * np.radians(1 / 65.5) * 0.51)
    assert np.abs(delivered.gyro).max() > 1.0  # the script really moved the fixture
    mag = np.concatenate([b.mag for b in blocks])
    fresh_truth = delivered.mag[delivered.mag_fresh]
    assert len(mag) == len(fresh_truth)
    mag_cal = (mag + truth.mag_b) @ truth.mag_K.T
    lsb = 0.15 * 1.3 * 0.51 * np.linalg.norm(truth.mag_K, 2)
    np.testing.assert_allclose(mag_cal, fresh_truth, atol=lsb)


def test_still_accelerometer_reads_gravity_up_through_the_mounting() -> None:
    bench = SimBench.stepped(1, seed=2, noise=False)
    dev = bench.device_ids[0]
    truth = bench.truth(dev)
    driver = bench.make_driver(dev)
    driver.initialise()
    bench.operator.run([7], hold_s=1.0, transition_s=1.5)
    while not bench.operator.done:
        bench.clock.advance(0.03)
        driver.read_block()
    bench.clock.advance(0.03)
    block = driver.read_block()
    to_world = bench.operator.rotation() @ truth.mounting
    expected = to_world.T @ np.array([0.0, 0.0, 9.80665])
    raw = np.linalg.solve(truth.accel_K, expected) - truth.accel_b
    np.testing.assert_allclose(block.accel.mean(axis=0), raw, atol=2e-3)
    assert bench.operator.face() == 7


def test_same_seed_same_bytes() -> None:
    def run() -> np.ndarray:
        bench = SimBench.stepped(2, seed=99)
        drv = bench.make_driver("i2c-1/0x68")
        drv.initialise()
        bench.operator.run("random", hold_s=0.2, transition_s=1.0)
        out = []
        for _ in range(40):
            bench.clock.advance(0.02)
            out.append(drv.read_block().accel)
        return np.concatenate(out)

    np.testing.assert_array_equal(run(), run())
