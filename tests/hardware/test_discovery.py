"""Scanning buses and muxes; stable ids; the `icocal scan` command."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from icocal.cli import CliError
from icocal.cli import scan as scan_cli
from icocal.daemon.bench import open_simulated
from icocal.hardware import scan
from icocal.hardware.sim import SimBench, SimMux, SimulatedBus
from icocal.settings import Settings


def test_scan_finds_devices_on_several_buses() -> None:
    bench = SimBench.stepped(4, who_am_i=[0x73, 0x71, 0x70, 0x73])
    found = scan(bench.buses, timebase=bench.clock)
    assert [d.id for d in found] == ["i2c-1/0x68", "i2c-1/0x69", "i2c-2/0x68", "i2c-2/0x69"]
    assert [d.chip for d in found] == ["MPU-9255", "MPU-9250", "MPU-6500", "MPU-9255"]
    assert [d.status for d in found] == ["ok", "ok", "accel-gyro-only", "ok"]
    assert found[2].fingerprint is None
    assert found[0].fingerprint == "".join(f"{a:02x}" for a in bench.truth("i2c-1/0x68").asa)


def test_scan_behind_a_mux_and_read_through_it() -> None:
    bench = SimBench.stepped(16, use_mux=True, seed=1)
    found = scan(bench.buses, timebase=bench.clock)
    assert len(found) == 16
    assert found[7].id == "i2c-1/mux70.3/0x69"
    assert all(d.status == "ok" for d in found)
    drivers = [bench.make_driver(d) for d in ("i2c-1/mux70.0/0x68", "i2c-1/mux70.7/0x69")]
    for drv in drivers:
        drv.initialise()
    for drv in drivers:  # the first drain finds a FIFO that overflowed during the other init
        drv.read_block()
    bench.clock.advance(0.04)
    for drv in drivers:
        block = drv.read_block()
        assert len(block) == 20
        assert np.linalg.norm(block.accel.mean(axis=0)) == pytest.approx(9.8, rel=0.05)


def test_unknown_chip_is_listed_not_fatal() -> None:
    bench = SimBench.stepped(2, who_am_i=[0x73, 0x12])
    found = scan(bench.buses, timebase=bench.clock)
    assert found[1].status == "unknown-chip" and found[1].who_am_i == 0x12
    assert "0x12" in (found[1].detail or "")


def _run(argv: list[str]) -> int:
    parser = argparse.ArgumentParser()
    scan_cli.register(parser.add_subparsers())
    args = parser.parse_args(["scan", *argv])
    result: int = args.run(args)
    return result


def test_scan_command_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert _run(["--simulate", "4", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["id"] for r in rows][-1] == "i2c-2/0x69"
    assert set(rows[0]) >= {"id", "chip", "who_am_i", "fingerprint", "status"}
    assert rows[0]["who_am_i"] == "0x73"


def test_scan_command_table_and_errors(capsys: pytest.CaptureFixture[str]) -> None:
    assert _run(["--simulate", "2"]) == 0
    out = capsys.readouterr().out
    assert "i2c-1/0x69" in out and "MPU-9255" in out
    with pytest.raises(CliError, match="--bus"):
        _run([])
    with pytest.raises(CliError, match="/dev/i2c-250 does not exist"):
        _run(["--bus", "250"])


def test_scan_command_takes_mux_addresses_and_names_a_bad_one(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert _run(["--simulate", "2", "--mux", "0x70", "--mux", "113", "--json"]) == 0
    assert len(json.loads(capsys.readouterr().out)) == 2
    for bad in ("0x78", "seventy"):
        with pytest.raises(SystemExit):
            _run(["--simulate", "2", "--mux", bad])
        assert bad in capsys.readouterr().err


def _bus_with_a_stranger(mux_addresses: list[int] | None) -> tuple[list[str], SimulatedBus]:
    """Four MPUs behind a mux at 0x70, and another device at 0x76, scanned once.

    The stranger is a second mux whose channel mask is 0x05: anything written to
    0x76 (a BMP280 there would take it as a register pointer) shows in its mask
    and in the bus's per-address bit count.
    """
    bench = SimBench.stepped(4, use_mux=True, seed=2)
    bus = bench.sim_buses["i2c-1"]
    stranger = SimMux(0x76, mask=0x05)
    bus.muxes[0x76] = stranger
    bus.bits.clear()
    if mux_addresses is None:
        found = scan(bench.buses, timebase=bench.clock)
    else:
        found = scan(bench.buses, timebase=bench.clock, mux_addresses=mux_addresses)
    bus.muxes.pop(0x76)
    return [d.id for d in found], bus


def test_scan_writes_only_to_the_listed_mux_addresses() -> None:
    ids, bus = _bus_with_a_stranger([0x70])
    assert len(ids) == 4 and all("/mux70." in i for i in ids)
    # exact traffic: the MPUs and the listed mux, nothing at 0x71-0x77 (nor 0x0c)
    assert set(bus.bits) == {0x68, 0x69, 0x70}
    assert 0x76 not in bus.bits
    assert bus.muxes[0x70].mask == 0x00  # every channel left off after the scan


def test_the_stranger_would_be_written_without_the_list() -> None:
    """The same bench scanned over the whole TCA9548A range: 0x76 is written (and lost)."""
    stranger = SimMux(0x76, mask=0x05)
    bench = SimBench.stepped(4, use_mux=True, seed=2)
    bus = bench.sim_buses["i2c-1"]
    bus.muxes[0x76] = stranger
    scan(bench.buses, timebase=bench.clock)
    assert stranger.mask == 0x00 and bus.bits[0x76] > 0


def test_an_empty_list_probes_no_mux_at_all() -> None:
    ids, bus = _bus_with_a_stranger([])
    assert ids == []  # every MPU is behind the unprobed mux
    assert set(bus.bits) == {0x68, 0x69}


def test_scan_rejects_a_mux_address_outside_the_7_bit_range() -> None:
    bench = SimBench.stepped(1)
    with pytest.raises(ValueError, match="0x78"):
        scan(bench.buses, timebase=bench.clock, mux_addresses=[0x70, 0x78])


def test_the_daemon_probes_the_configured_mux_addresses_only() -> None:
    settings = Settings.model_validate(
        {"simulation": {"devices": 2}, "hardware": {"mux_addresses": [0x72]}}
    )
    hardware = open_simulated(settings)
    try:
        assert hardware.sim is not None
        bus = hardware.sim.sim_buses["i2c-1"]
        assert set(bus.bits) == {0x68, 0x69, 0x72}  # before this setting: 0x70-0x77 all written
        assert sorted(hardware.drivers) == ["i2c-1/0x68", "i2c-1/0x69"]
    finally:
        hardware.close()
