"""Magnetometer axes: chip registers follow the AK8963 frame, blocks the accel frame."""

from __future__ import annotations

import numpy as np

from icocal.hardware.bus import i2c_msg
from icocal.hardware.sim import SimBench, TruthSpread

from .conftest import collect


def test_known_field_appears_in_the_accel_frame() -> None:
    # Fixture on face 1 with yaw 0 is the identity pose: world axes = sensor axes.
    bench = SimBench.stepped(
        1, spread=TruthSpread.ideal(), noise=False, field_ut=(12.0, -30.0, 45.0)
    )
    np.testing.assert_allclose(bench.operator.rotation(), np.eye(3), atol=1e-12)
    driver = bench.make_driver("i2c-1/0x68")
    driver.initialise()
    block = collect(bench, driver, 0.1)
    lsb = 0.15 * 1.4  # worst ASA factor of the simulated parts
    np.testing.assert_allclose(block.mag.mean(axis=0), [12.0, -30.0, 45.0], atol=lsb)
    np.testing.assert_allclose(block.accel.mean(axis=0), [0.0, 0.0, 9.80665], atol=2e-3)


def test_chip_registers_use_the_ak8963_axes() -> None:
    # Read one raw frame past the driver: HX carries accel y, HY accel x, HZ -accel z.
    bench = SimBench.stepped(
        1, spread=TruthSpread.ideal(), noise=False, field_ut=(12.0, -30.0, 45.0)
    )
    driver = bench.make_driver("i2c-1/0x68")
    driver.initialise()
    bench.clock.advance(0.04)
    bus = bench.sim_buses["i2c-1"]
    w, r = i2c_msg.write(0x68, [0x74]), i2c_msg.read(0x68, 22 * 20)
    bus.i2c_rdwr(w, r)
    frames = np.frombuffer(bytes(r), np.uint8).reshape(20, 22)
    fresh = frames[frames[:, 14] & 0x01 == 1]
    counts = fresh[:, 15:21].copy().view("<i2").astype(float)
    asa = np.array(driver.asa)
    ut = counts * 0.15 * ((asa - 128) / 256 + 1)
    np.testing.assert_allclose(ut[0], [-30.0, 12.0, -45.0], atol=0.25)
