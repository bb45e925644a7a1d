"""Driver + simulated bench benchmark.

    .venv/bin/python benchmarks/hardware_benchmark.py           # full: 16 devices, 60 s real time
    .venv/bin/python benchmarks/hardware_benchmark.py --quick   # 16 devices, 8 s real time
    .venv/bin/python benchmarks/hardware_benchmark.py --baseline  # and the old schedule

1. Decode throughput: the driver's vectorised decode against a per-frame
   struct.unpack decoder (the baseline), same bytes.
2. Read + decode throughput against the simulated bus (stepped clock), with
   the simulator's own time measured apart from the driver's, for per-drain
   frame generation (the old simulator) and batched look-ahead generation.
3. Real time: 16 devices at 500 Hz, one polling thread per bus (the daemon's
   design) every 10 ms; with --baseline also the old schedule (one thread for
   all devices every 20 ms, simulator generating frames per drain) in the same
   run. FIFO overflows (target 0) and CPU share of one core (target < 25 % for
   the driver read path, the simulator reported separately).
4. I2C bus time per device at 400 kHz from the bits the driver actually moved.
"""

from __future__ import annotations

import argparse
import struct
import sys
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "service"))

from icocal.hardware import Mpu9255
from icocal.hardware.config import DriverConfig
from icocal.hardware.decode import decode_frames
from icocal.hardware.sim import RealTimeClock, SimBench, SteppedClock
from icocal.hardware.sim import chip as chip_module

BUS_HZ = 400_000.0  # fast-mode I2C (MPU-9255 DS 7.2)
# Poll period of the new schedule: 5 frames per drain, the FIFO holds 23 (46 ms at
# 500 Hz), so a poll may be up to 36 ms late before an overflow.
POLL_S = 0.01
DEFAULT_LOOKAHEAD = chip_module.FRAME_LOOKAHEAD
STEPPED_POLL_S = 0.02  # section 2: the schedule the first figures were taken with


def per_frame_decode(data: bytes, scale: float) -> np.ndarray:
    """Baseline: what a straightforward loop over frames costs."""
    out = []
    for off in range(0, len(data), 22):
        ax, ay, az, temp, gx, gy, gz = struct.unpack_from(">7h", data, off)
        hx, hy, hz = struct.unpack_from("<3h", data, off + 15)
        out.append(
            (ax * scale, ay * scale, az * scale, temp / 333.87 + 21.0, gx, gy, gz, hx, hy, hz)
        )
    return np.array(out)  # the same kind of result the driver hands on


def bench_decode(frames: int, repeat: int) -> tuple[float, float]:
    rng = np.random.default_rng(0)
    data = rng.integers(0, 256, frames * 22, dtype=np.uint8).tobytes()
    cfg = DriverConfig()
    scale3 = np.full(3, 0.15)
    t0 = time.perf_counter()
    for _ in range(repeat):
        decode_frames(data, with_magnetometer=True, accel_scale=cfg.accel_scale,
                      gyro_scale=cfg.gyro_scale, mag_scale=scale3)  # fmt: skip
    vec = frames * repeat / (time.perf_counter() - t0)
    t0 = time.perf_counter()
    for _ in range(repeat):
        per_frame_decode(data, cfg.accel_scale)
    loop = frames * repeat / (time.perf_counter() - t0)
    return vec, loop


def bench_stepped(
    devices: int, sim_seconds: float, lookahead: int = DEFAULT_LOOKAHEAD
) -> dict[str, float]:
    chip_module.FRAME_LOOKAHEAD = lookahead
    bench = SimBench.create(devices, seed=1, clock=SteppedClock())
    drivers = bench.make_drivers()
    for d in drivers:
        d.initialise()
    for d in drivers:
        d.read_block()
    bench.operator.run("random", hold_s=2.0, transition_s=1.5)
    buses = bench.sim_buses.values()
    sim0 = sum(b.sim_time_s for b in buses)
    samples0 = sum(d.samples for d in drivers)
    cpu0 = time.process_time()
    wall0 = time.perf_counter()
    for _ in range(round(sim_seconds / STEPPED_POLL_S)):
        bench.clock.advance(STEPPED_POLL_S)
        for d in drivers:
            d.read_block()
    wall = time.perf_counter() - wall0
    cpu = time.process_time() - cpu0
    sim = sum(b.sim_time_s for b in buses) - sim0
    samples = sum(d.samples for d in drivers) - samples0
    chip_module.FRAME_LOOKAHEAD = DEFAULT_LOOKAHEAD
    return {"samples": samples, "wall": wall, "cpu": cpu, "sim": sim,
            "overflows": sum(d.fifo_overflows for d in drivers)}  # fmt: skip


def _poll_loop(drivers: list[Mpu9255], poll_s: float, stop: threading.Event) -> int:
    """Drain `drivers` every poll_s until stop is set; returns the late rounds."""
    late = 0
    next_poll = time.perf_counter()
    while not stop.is_set():
        now = time.perf_counter()
        if now < next_poll:
            time.sleep(next_poll - now)
            next_poll += poll_s
        else:
            if now - next_poll > poll_s:
                late += 1  # a whole period behind: the FIFO window is being eaten into
            next_poll = now + poll_s  # no burst of catch-up polls on empty FIFOs
        for d in drivers:
            d.read_block()
    return late


def bench_realtime(
    devices: int, seconds: float, *, poll_s: float, per_bus: bool, lookahead: int
) -> dict[str, float]:
    """per_bus: one polling thread per bus (the daemon's design); else one thread for all.

    lookahead: ticks the simulator computes per batch (1 = per drain, the old cost).
    """
    chip_module.FRAME_LOOKAHEAD = lookahead
    bench = SimBench.create(devices, seed=2, clock=RealTimeClock(1.0))
    drivers = bench.make_drivers()
    for d in drivers:
        d.initialise()
    for d in drivers:  # FIFOs filled up while the others initialised
        d.read_block()
    bench.operator.run("random", hold_s=3.0, transition_s=1.5)
    buses = list(bench.sim_buses.values())
    base = {d.device_id: dict(d.counters) for d in drivers}
    bits0 = sum(sum(b.bits.values()) for b in buses)
    sim0 = sum(b.sim_time_s for b in buses)
    groups: dict[str, list[Mpu9255]] = {}
    for d in drivers:
        groups.setdefault(d.bus_name, []).append(d)
    owners = list(groups.values()) if per_bus else [drivers]
    stop = threading.Event()
    late: list[int] = []
    threads = [
        threading.Thread(target=lambda g=g: late.append(_poll_loop(g, poll_s, stop)))
        for g in owners
    ]
    cpu0 = time.process_time()
    wall0 = time.perf_counter()
    for th in threads:
        th.start()
    time.sleep(seconds)
    stop.set()
    for th in threads:
        th.join()
    wall = time.perf_counter() - wall0
    cpu = time.process_time() - cpu0
    sim = sum(b.sim_time_s for b in buses) - sim0
    bits = sum(sum(b.bits.values()) for b in buses) - bits0
    chip_module.FRAME_LOOKAHEAD = DEFAULT_LOOKAHEAD

    def delta(key: str) -> int:
        return sum(d.counters[key] - base[d.device_id][key] for d in drivers)

    return {"wall": wall, "cpu": cpu, "sim": sim, "bits": bits, "late": sum(late),
            "threads": len(threads), "samples": delta("samples"),
            "overflows": delta("fifo_overflows"), "errors": delta("i2c_errors"),
            "faulty": sum(d.status != "ok" for d in drivers)}  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="8 s real-time run instead of 60 s")
    parser.add_argument("--devices", type=int, default=16)
    parser.add_argument(
        "--baseline",
        action="store_true",
        help="also run the old schedule (one thread, 20 ms polls, per-drain simulation)",
    )
    args = parser.parse_args(argv)
    seconds = 8.0 if args.quick else 60.0
    n = args.devices

    vec, loop = bench_decode(frames=23, repeat=4000 if not args.quick else 1000)
    print("\n1. decode of 23-frame bursts (22-byte frames), one core")
    print(f"   {'decoder':<34}{'samples/s':>14}{'ratio':>9}")
    print(f"   {'per-frame struct.unpack (baseline)':<34}{loop:>14,.0f}{1.0:>9.2f}")
    print(f"   {'vectorised numpy (driver)':<34}{vec:>14,.0f}{vec / loop:>9.2f}")

    sim_s = 10.0 if not args.quick else 4.0
    stepped = {
        "per drain (old)": bench_stepped(n, sim_seconds=sim_s, lookahead=1),
        f"{DEFAULT_LOOKAHEAD}-tick batches": bench_stepped(n, sim_seconds=sim_s),
    }
    print(f"\n2. read + decode against the simulated bus, {n} devices, stepped clock, "
          f"{sim_s:.0f} s simulated")  # fmt: skip
    print(f"   {'frame generation':<22}{'samples':>9}{'CPU s':>8}{'sim s':>8}"
          f"{'driver samples/s':>18}{'sim samples/s':>15}{'sim ratio':>11}")  # fmt: skip
    old_sim_rate = 0.0
    for label, st in stepped.items():
        driver_rate = st["samples"] / (st["cpu"] - st["sim"])
        sim_rate = st["samples"] / st["sim"]
        old_sim_rate = old_sim_rate or sim_rate
        ratio = sim_rate / old_sim_rate
        print(f"   {label:<22}{st['samples']:>9,.0f}{st['cpu']:>8.2f}{st['sim']:>8.2f}"
              f"{driver_rate:>18,.0f}{sim_rate:>15,.0f}{ratio:>11.2f}")  # fmt: skip

    runs = []
    if args.baseline:
        runs.append(("baseline: 1 thread, 20 ms, per-drain sim", 0.02, False, 1))
    runs.append((f"new: 1 thread per bus, {POLL_S * 1000:.0f} ms", POLL_S, True, DEFAULT_LOOKAHEAD))
    results = []
    for label, poll, per_bus, lookahead in runs:
        rt = bench_realtime(n, seconds, poll_s=poll, per_bus=per_bus, lookahead=lookahead)
        results.append((label, rt))
    need = n * 500.0
    print(f"\n3. real time: {n} devices x 500 Hz for {seconds:.0f} s each")
    header = "".join(f"{label[:30]:>32}" for label, _ in results)
    print(f"   {'metric':<38}{header}{'target':>9}")

    def row(name: str, values: list[str], target: str = "") -> None:
        print(f"   {name:<38}" + "".join(f"{v:>32}" for v in values) + f"{target:>9}")

    rts = [rt for _, rt in results]
    row("polling threads", [f"{r['threads']:.0f}" for r in rts])
    row("samples read / expected", [f"{r['samples'] / (need * r['wall']):.4f}" for r in rts], "~1")
    row("FIFO overflows", [f"{r['overflows']:.0f}" for r in rts], "0")
    row("late poll rounds", [f"{r['late']:.0f}" for r in rts])
    row("CPU, driver read path (% of a core)",
        [f"{(r['cpu'] - r['sim']) / r['wall'] * 100:.1f}" for r in rts], "< 25")  # fmt: skip
    row("CPU, simulator (% of a core)", [f"{r['sim'] / r['wall'] * 100:.1f}" for r in rts])
    row("CPU, process total (% of a core)", [f"{r['cpu'] / r['wall'] * 100:.1f}" for r in rts])
    row("devices faulty at the end", [f"{r['faulty']:.0f}" for r in rts], "0")
    if len(rts) == 2:
        a, b = rts
        print(f"   ratios new / baseline: simulator CPU {b['sim'] / a['sim']:.2f}, "
              f"process CPU {b['cpu'] / a['cpu']:.2f}, "
              f"driver CPU {(b['cpu'] - b['sim']) / (a['cpu'] - a['sim']):.2f}")  # fmt: skip
    rt = rts[-1]

    bits_dev = rt["bits"] / rt["wall"] / n
    share = bits_dev / BUS_HZ
    print(f"\n4. I2C bus time at 400 kHz, from the bits the driver moved ({n} devices)")
    print(f"   {bits_dev / 1000:.1f} kbit/s per device = {share * 100:.1f} % of one bus; "
          f"{1 / share:.1f} devices fill a bus, {0.5 / share:.1f} with 50 % margin")  # fmt: skip
    payload = 22 * 9 * 500 / BUS_HZ
    print(
        f"   (payload alone: 22 B x 9 bit x 500 Hz = {payload * 100:.1f} %; "
        "no Linux per-ioctl overhead included)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
