"""A bus with bus_hz set: every transfer lasts its bits' time, waiting off the GIL."""

from __future__ import annotations

import argparse
import time

import pytest
from smbus2 import i2c_msg

from icocal.cli import serve
from icocal.daemon.bench import open_simulated
from icocal.hardware.sim import RealTimeClock, SimBench
from icocal.hardware.sim.bus import FAST_MODE_HZ, READ_OVERHEAD_BITS
from icocal.hardware.sim.process import BenchProcess
from icocal.settings import Settings, SettingsError, load_settings


def test_a_burst_takes_its_400_khz_wire_time() -> None:
    bench = SimBench.create(1, clock=RealTimeClock(), bus_hz=FAST_MODE_HZ)
    bus = bench.sim_buses["i2c-1"]
    w, r = i2c_msg.write(0x68, [0x74]), i2c_msg.read(0x68, 240)
    start = time.perf_counter()
    bus.i2c_rdwr(w, r)
    elapsed = time.perf_counter() - start
    wire = (READ_OVERHEAD_BITS + 9 * 240) / FAST_MODE_HZ  # 5.5 ms (driver notes, section 9)
    assert elapsed >= wire
    # The simulator's own time counts towards the wire time, so the wait is at most the
    # wire time (and may be nothing, when a loaded machine descheduled the transfer).
    assert bus.wire_wait_s <= wire


def test_an_instant_bus_does_not_wait() -> None:
    bench = SimBench.stepped(1)
    bus = bench.sim_buses["i2c-1"]
    bus.read_i2c_block_data(0x68, 0x74, 32)
    assert bus.bus_hz is None and bus.wire_wait_s == 0.0


def test_realtime_needs_speed_one() -> None:
    with pytest.raises(SettingsError, match="realtime runs at speed 1"):
        load_settings(None, simulation={"devices": 2, "realtime": True, "speed": 4.0})


def test_serve_flag_sets_realtime() -> None:
    parser = argparse.ArgumentParser()
    serve.register(parser.add_subparsers())
    args = parser.parse_args(["serve", "--simulate", "2", "--realtime"])
    assert serve.cli_overrides(args)["simulation"] == {"devices": 2, "realtime": True}
    plain = parser.parse_args(["serve", "--simulate", "2"])
    assert "realtime" not in serve.cli_overrides(plain)["simulation"]


def test_a_realtime_bench_runs_on_the_wall_clock_without_pacing() -> None:
    settings = Settings.model_validate({"simulation": {"devices": 2, "realtime": True}})
    hardware = open_simulated(settings)
    try:
        # The chips live in a process of their own, reached through proxy buses by the
        # acquisition process (tests/daemon/test_acquisition_process.py).
        assert isinstance(hardware.sim, BenchProcess) and hardware.sim.alive
        assert hardware.paced_clock is None  # acquisition runs on its own schedule
        assert isinstance(hardware.sim.clock, RealTimeClock)
        assert hardware.acquisition is not None and hardware.acquisition.alive
        assert {d.status for d in hardware.devices.values()} == {"ok"}
    finally:
        hardware.close()
    assert not hardware.sim.alive  # closing the bench ends its process
