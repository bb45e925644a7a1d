"""WHO_AM_I variants, ASA fingerprint and adjustment, configuration errors."""

from __future__ import annotations

import numpy as np
import pytest

from icocal.hardware import DriverConfig, UnknownChipError
from icocal.hardware.sim import SimBench, TruthSpread

from .conftest import collect


@pytest.mark.parametrize(
    ("value", "chip", "mag"),
    [(0x73, "MPU-9255", True), (0x71, "MPU-9250", True), (0x70, "MPU-6500", False)],
)
def test_known_who_am_i_values(value: int, chip: str, mag: bool) -> None:
    bench = SimBench.stepped(1, who_am_i=[value])
    driver = bench.make_driver("i2c-1/0x68")
    assert driver.identify() == value
    driver.initialise()
    assert (driver.chip, driver.has_magnetometer) == (chip, mag)
    got = collect(bench, driver, 0.1)
    assert len(got.t) == 50
    assert (len(got.mag) > 0) == mag


def test_unknown_who_am_i_names_value_and_address() -> None:
    bench = SimBench.stepped(2, who_am_i=[0x73, 0x68])
    driver = bench.make_driver("i2c-1/0x69")
    with pytest.raises(UnknownChipError, match=r"i2c-1/0x69.*0x68"):
        driver.identify()
    with pytest.raises(UnknownChipError):
        driver.initialise()
    assert driver.status == "faulty"


def test_fingerprint_is_the_asa_bytes() -> None:
    bench = SimBench.stepped(2, seed=11)
    for dev in bench.device_ids:
        driver = bench.make_driver(dev)
        driver.initialise()
        asa = bench.truth(dev).asa
        assert driver.asa == asa
        assert driver.fingerprint == "".join(f"{a:02x}" for a in asa)


@pytest.mark.parametrize("asa", [(128, 128, 128), (200, 90, 255)])
def test_asa_adjustment_recovers_the_field(asa: tuple[int, int, int]) -> None:
    bench = SimBench.stepped(1, spread=TruthSpread.ideal(), noise=False)
    chip = bench.chips["i2c-1/0x68"]
    assert chip.ak is not None
    chip.ak.asa = asa  # the fuse ROM the emulated AK8963 reports
    driver = bench.make_driver("i2c-1/0x68")
    driver.initialise()
    block = collect(bench, driver, 0.1)
    rot = bench.operator.rotation()
    expected = rot.T @ bench.field_world_ut  # ideal: mounting = I, K = I, b = 0
    lsb = 0.15 * ((np.array(asa) - 128) / 256 + 1)
    assert len(block.mag) >= 9
    np.testing.assert_allclose(block.mag, np.tile(expected, (len(block.mag), 1)), atol=lsb.max())


def test_400_hz_is_refused_with_the_reachable_rates() -> None:
    with pytest.raises(ValueError, match=r"400.*500\.0"):
        DriverConfig(rate_hz=400.0)
    with pytest.raises(ValueError, match="accel_range_g"):
        DriverConfig(accel_range_g=3)
