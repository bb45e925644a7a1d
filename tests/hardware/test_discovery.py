"""Scanning buses and muxes; stable ids; the `icocal scan` command."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from icocal.cli import CliError
from icocal.cli import scan as scan_cli
from icocal.hardware import scan
from icocal.hardware.sim import SimBench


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
