"""Two MPU-9255s at 0x68/0x69 on one bus, each reading its own AK8963."""

from __future__ import annotations

import errno

import numpy as np
import pytest

from icocal.hardware.sim import SimBench


def test_both_magnetometers_are_read_on_one_bus() -> None:
    bench = SimBench.stepped(2, seed=5)
    a, b = bench.make_drivers()
    assert {a.device_id, b.device_id} == {"i2c-1/0x68", "i2c-1/0x69"}
    a.initialise()
    b.initialise()
    assert a.fingerprint != b.fingerprint
    mags: dict[str, list[np.ndarray]] = {a.device_id: [], b.device_id: []}
    for _ in range(10):
        bench.clock.advance(0.02)
        for drv in (a, b):
            mags[drv.device_id].append(drv.read_block().mag)
    for dev, chunks in mags.items():
        mag = np.concatenate(chunks)
        assert 18 <= len(mag) <= 21, dev  # 100 Hz for 0.2 s
        norm = float(np.linalg.norm(mag.mean(axis=0) + bench.truth(dev).mag_b))
        assert norm == pytest.approx(np.linalg.norm(bench.field_world_ut), rel=0.1)


def test_bypass_mode_would_collide_at_0x0c() -> None:
    # Why the driver never uses bypass: both AK8963s then answer at 0x0C.
    bench = SimBench.stepped(2)
    bus = bench.sim_buses["i2c-1"]
    for address in (0x68, 0x69):
        bus.write_byte_data(address, 0x6B, 0x01)
        bus.write_byte_data(address, 0x37, 0x02)
    with pytest.raises(OSError) as info:
        bus.read_byte_data(0x0C, 0x00)
    assert info.value.errno == errno.EIO
    bus.write_byte_data(0x69, 0x37, 0x00)
    assert bus.read_byte_data(0x0C, 0x00) == 0x48
