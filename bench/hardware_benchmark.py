"""Driver + simulated bench benchmark.

    .venv/bin/python bench/hardware_benchmark.py           # full: 16 devices, 60 s real time
    .venv/bin/python bench/hardware_benchmark.py --quick   # 16 devices, 8 s real time

1. Decode throughput: the driver's vectorised decode against a per-frame
   struct.unpack decoder (the baseline), same bytes.
2. Read + decode throughput against the simulated bus (stepped clock), with
   the simulator's own time measured apart from the driver's.
3. Real time: 16 devices at 500 Hz polled every 20 ms by one thread; FIFO
   overflows (target 0) and CPU share of one core (target < 25 % for the
   driver read path, the simulator reported separately).
4. I2C bus time per device at 400 kHz from the bits the driver actually moved.
"""

from __future__ import annotations

import argparse
import struct
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "service"))

from icocal.hardware.config import DriverConfig
from icocal.hardware.decode import decode_frames
from icocal.hardware.sim import RealTimeClock, SimBench, SteppedClock

BUS_HZ = 400_000.0  # fast-mode I2C (MPU-9255 DS 7.2)
POLL_S = 0.02  # daemon poll period: 10 frames per drain, FIFO holds 23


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


def bench_stepped(devices: int, sim_seconds: float) -> dict[str, float]:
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
    for _ in range(round(sim_seconds / POLL_S)):
        bench.clock.advance(POLL_S)
        for d in drivers:
            d.read_block()
    wall = time.perf_counter() - wall0
    cpu = time.process_time() - cpu0
    sim = sum(b.sim_time_s for b in buses) - sim0
    samples = sum(d.samples for d in drivers) - samples0
    return {"samples": samples, "wall": wall, "cpu": cpu, "sim": sim,
            "overflows": sum(d.fifo_overflows for d in drivers)}  # fmt: skip


def bench_realtime(devices: int, seconds: float) -> dict[str, float]:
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
    cpu0 = time.process_time()
    wall0 = time.perf_counter()
    next_poll = wall0
    late = 0
    while (now := time.perf_counter()) - wall0 < seconds:
        if now < next_poll:
            time.sleep(next_poll - now)
        elif now - next_poll > POLL_S:
            late += 1
        next_poll += POLL_S
        for d in drivers:
            d.read_block()
    wall = time.perf_counter() - wall0
    cpu = time.process_time() - cpu0
    sim = sum(b.sim_time_s for b in buses) - sim0
    bits = sum(sum(b.bits.values()) for b in buses) - bits0

    def delta(key: str) -> int:
        return sum(d.counters[key] - base[d.device_id][key] for d in drivers)

    return {"wall": wall, "cpu": cpu, "sim": sim, "bits": bits, "late": late,
            "samples": delta("samples"), "overflows": delta("fifo_overflows"),
            "errors": delta("i2c_errors"),
            "faulty": sum(d.status != "ok" for d in drivers)}  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="8 s real-time run instead of 60 s")
    parser.add_argument("--devices", type=int, default=16)
    args = parser.parse_args(argv)
    seconds = 8.0 if args.quick else 60.0
    n = args.devices

    vec, loop = bench_decode(frames=23, repeat=4000 if not args.quick else 1000)
    print("\n1. decode of 23-frame bursts (22-byte frames), one core")
    print(f"   {'decoder':<34}{'samples/s':>14}{'ratio':>9}")
    print(f"   {'per-frame struct.unpack (baseline)':<34}{loop:>14,.0f}{1.0:>9.2f}")
    print(f"   {'vectorised numpy (driver)':<34}{vec:>14,.0f}{vec / loop:>9.2f}")

    st = bench_stepped(n, sim_seconds=10.0 if not args.quick else 4.0)
    driver_cpu = st["cpu"] - st["sim"]
    print(f"\n2. read + decode against the simulated bus, {n} devices, stepped clock")
    print(f"   samples {st['samples']:,.0f}, CPU {st['cpu']:.2f} s, of which simulator "
          f"{st['sim']:.2f} s")  # fmt: skip
    print(f"   driver path: {st['samples'] / driver_cpu:,.0f} samples/s per core; "
          f"driver + simulator: {st['samples'] / st['cpu']:,.0f} samples/s")  # fmt: skip

    rt = bench_realtime(n, seconds)
    need = n * 500.0
    drv = (rt["wall"] and (rt["cpu"] - rt["sim"]) / rt["wall"]) * 100
    simshare = rt["sim"] / rt["wall"] * 100
    print(f"\n3. real time: {n} devices x 500 Hz for {rt['wall']:.1f} s, poll every "
          f"{POLL_S * 1000:.0f} ms")  # fmt: skip
    print(f"   {'metric':<40}{'value':>12}{'target':>10}")
    print(
        f"   {'samples read / expected':<40}{rt['samples'] / (need * rt['wall']):>12.4f}{'~1':>10}"
    )
    print(f"   {'FIFO overflows':<40}{rt['overflows']:>12.0f}{'0':>10}")
    print(f"   {'late poll rounds':<40}{rt['late']:>12.0f}{'':>10}")
    print(f"   {'CPU, driver read path (% of a core)':<40}{drv:>12.1f}{'< 25':>10}")
    print(f"   {'CPU, simulator (% of a core)':<40}{simshare:>12.1f}{'':>10}")
    print(
        f"   {'CPU, process total (% of a core)':<40}{rt['cpu'] / rt['wall'] * 100:>12.1f}{'':>10}"
    )
    print(f"   {'devices faulty at the end':<40}{rt['faulty']:>12.0f}{'0':>10}")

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
