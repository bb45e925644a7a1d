"""Register-level MPU-9255 emulation whose FIFO fills lazily from the clock.

Nothing runs in the background: every bus transaction first brings the chip
up to the current simulation time, generating all frames that became due
since the last transaction in one vectorised step.
"""

from __future__ import annotations

import dataclasses
import errno
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from icocal.hardware import registers as reg
from icocal.hardware.config import (
    ACCEL_LSB_PER_G,
    GYRO_LSB_PER_DPS,
    TEMP_LSB_PER_DEGC,
    TEMP_OFFSET_DEGC,
)
from icocal.hardware.sim import dlpf
from icocal.hardware.sim.ak8963 import AK_IMAGE_REGISTERS, Sample, SimAk8963
from icocal.hardware.sim.faults import Faults
from icocal.hardware.sim.master import (
    EXT_SENS_BYTES,
    I2C_MST_STATUS_SLV_NACK,
    Slave,
    enabled_slaves,
    master_delay,
    swap_words,
)
from icocal.hardware.sim.sensor import Environment, apply_errors, true_readings
from icocal.hardware.sim.truth import GroundTruth
from icocal.units import STANDARD_GRAVITY

FloatArray = NDArray[np.float64]
_MAG_CHIP_FROM_ACCEL = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
_ACCEL_FS = [2, 4, 8, 16]
_GYRO_FS = [250, 500, 1000, 2000]
# Ticks computed per batch: 128 ticks is 0.256 s at 500 Hz, about 12 drains at 20 ms.
# Larger batches save little more and waste more when a script or a write discards them.
FRAME_LOOKAHEAD = 128
# Each chip ends its batches on a grid of simulated time, FRAME_LOOKAHEAD ticks apart,
# offset by this fraction of a batch per chip (the golden ratio's, so that any number
# of chips spread evenly). Drained in the same rounds, chips whose batches ended
# together recomputed in one round of answers: 7 batches (8 ms of the bench process's
# one answering thread) within 11 ms, every 0.24 s, with 16 devices on the realtime
# bench (2026-12-18), and every bus behind them waited that out.
BATCH_PHASE_STEP = 0.6180339887498949
TruthRow = tuple[float, FloatArray, FloatArray, FloatArray, bool]
# t, accel, gyro, mag (nan where the frame has no measurement), fresh
TruthArrays = tuple[FloatArray, FloatArray, FloatArray, FloatArray, NDArray[np.bool_]]
# The sensor data registers ACCEL_XOUT_H .. GYRO_ZOUT_L (RM-000008 4.17-4.21) and what fills them.
DATA_REGISTERS = range(reg.ACCEL_XOUT_H, reg.GYRO_XOUT_H + 6)
DATA_SOURCES = reg.FIFO_EN_ACCEL | reg.FIFO_EN_TEMP | reg.FIFO_EN_GYRO_XYZ
EXT_SENS_REGISTERS = range(reg.EXT_SENS_DATA_00, reg.EXT_SENS_DATA_00 + EXT_SENS_BYTES)
INT_STATUS_RAW_DATA_RDY = 0x01  # RM-000008 4.19
INT_PIN_CFG_ANYRD_2CLEAR = 0x10  # RM-000008 4.16: any read clears INT_STATUS
INT_PIN_CFG_BYPASS_EN = 0x02
AK_SAMPLE_CACHE = 16  # measurements kept for register-by-register readers


@dataclass(frozen=True, slots=True)
class _FrameBatch:
    key: tuple[object, ...]
    lo: int  # first tick held
    hi: int  # one past the last tick held
    frames: NDArray[np.uint8]  # (hi - lo, frame size)
    truth: TruthArrays | None
    scene: tuple[int, int, int, int]  # Environment.version() the frames were computed at
    t_last: float  # time of the last tick held


def _int16(values: FloatArray, full_scale: int = 32767) -> NDArray[np.int64]:
    out: NDArray[np.int64] = np.clip(np.rint(values), -full_scale - 1, full_scale).astype(np.int64)
    return out


class SimMpu9255:
    """One emulated chip; the simulated bus calls `read`, `read_burst` and `write`."""

    def __init__(
        self,
        device_id: str,
        who_am_i: int,
        truth: GroundTruth,
        env: Environment,
        rng: np.random.Generator,
        *,
        noise: bool = True,
        record: bool = False,
        batch_phase: float = 0.0,
    ) -> None:
        self.device_id = device_id
        self.batch_phase = batch_phase % 1.0  # where on its grid this chip's batches end
        self.who_am_i = who_am_i
        self.truth = truth
        self.env = env
        self.faults = Faults()
        self.ak: SimAk8963 | None = (
            SimAk8963(truth.asa, truth.rate_error_ppm)
            if who_am_i in reg.CHIPS_WITH_MAGNETOMETER
            else None
        )
        self._rng = rng
        self._fault_rng = np.random.default_rng(rng.integers(2**63))
        self._noise = noise
        self.record = record
        self.write_log: list[tuple[int, int]] = []
        self.delivered: list[TruthRow] = []
        self._epoch = 0  # bumped by anything that changes what future frames contain
        self._cache: _FrameBatch | None = None
        self._kinv: tuple[FloatArray, FloatArray, FloatArray] = (
            np.asarray(np.linalg.inv(truth.accel_K), np.float64),
            np.asarray(np.linalg.inv(truth.gyro_K), np.float64),
            np.asarray(np.linalg.inv(truth.mag_K), np.float64),
        )
        self._last_access = -math.inf
        self.power_on(0.0)

    # --- state -------------------------------------------------------------
    def power_on(self, now: float) -> None:
        self.regs = bytearray(128)
        self.regs[reg.PWR_MGMT_1] = reg.PWR_MGMT_1_RESET_VALUE
        self.regs[reg.WHO_AM_I] = self.who_am_i
        self.fifo = bytearray()
        self._pending: list[TruthRow] = []
        self._epoch += 1
        self._consumed = 0
        self._last_byte = 0
        self._anchor(now)
        self._slv4_due = math.inf
        self._ak_samples: dict[tuple[object, ...], Sample] = {}
        if self.ak is not None:
            self.ak.power_on()

    def _anchor(self, now: float) -> None:
        self._tick_t0 = now
        self._ticks = 0
        self._data_tick = 0  # tick the data registers show (0: none since the anchor)
        self._ext_tick = 0  # tick the slave reads into EXT_SENS_DATA were last evaluated at

    @property
    def awake(self) -> bool:
        p = self.regs[reg.PWR_MGMT_1]
        return not p & reg.PWR_MGMT_1_SLEEP and (p & 0x07) != 0x07

    @property
    def rate_hz(self) -> float:
        nominal = dlpf.sample_rate_hz(
            self.regs[reg.CONFIG], self.regs[reg.GYRO_CONFIG], self.regs[reg.SMPLRT_DIV]
        )
        return nominal * (1.0 + self.truth.rate_error_ppm * 1e-6)

    @property
    def master_on(self) -> bool:
        return bool(self.regs[reg.USER_CTRL] & reg.USER_CTRL_I2C_MST_EN) and self.awake

    @property
    def bypass_on(self) -> bool:
        """RM-000008 4.16: BYPASS_EN joins the aux bus to the host bus only with the master off."""
        return bool(self.regs[reg.INT_PIN_CFG] & INT_PIN_CFG_BYPASS_EN) and not self.master_on

    def _slv0(self) -> tuple[int, int] | None:
        if not (self.master_on and self.regs[reg.I2C_SLV0_CTRL] & reg.I2C_SLV_EN):
            return None
        length = self.regs[reg.I2C_SLV0_CTRL] & reg.I2C_SLV_LEN_MASK
        return self.regs[reg.I2C_SLV0_REG], length

    def frame_size(self) -> int:
        en = self.regs[reg.FIFO_EN]
        size = 6 * bool(en & reg.FIFO_EN_ACCEL) + 2 * bool(en & reg.FIFO_EN_TEMP)
        size += 2 * bin(en & reg.FIFO_EN_GYRO_XYZ).count("1")
        slv0 = self._slv0()
        if en & reg.FIFO_EN_SLV0 and slv0 is not None:
            size += slv0[1]
        return size

    def _fifo_on(self) -> bool:
        return bool(self.regs[reg.USER_CTRL] & reg.USER_CTRL_FIFO_EN) and self.frame_size() > 0

    # --- time --------------------------------------------------------------
    def sync(self, now: float) -> None:
        """Produce every frame due by `now` (the chip's only notion of time passing)."""
        if self.faults.absence_ended_between(self._last_access, now):
            self.power_on(now)
        self._last_access = now
        if not self.awake:
            return
        rate = self.rate_hz
        due = math.floor((now - self._tick_t0) * rate + 1e-9)
        if due <= self._ticks:
            return
        first = self._ticks + 1
        self._ticks = due
        self.regs[reg.INT_STATUS] |= INT_STATUS_RAW_DATA_RDY
        if self.master_on:
            self._run_writing_slaves(first, due, rate)
        if not self._fifo_on():
            self._advance_ak(self._tick_t0 + due / rate)
            return
        size = self.frame_size()
        count = due - first + 1
        stop_mode = bool(self.regs[reg.CONFIG] & reg.CONFIG_FIFO_MODE_STOP)
        room = reg.FIFO_SIZE - len(self.fifo)
        if stop_mode:
            keep = min(count, -(-room // size)) if room > 0 else 0
            lo = first
        else:
            keep = min(count, reg.FIFO_SIZE // size + 2)
            lo = due - keep + 1
        all_stuck = True  # (of the kept ticks; vacuously true for none)
        data, truths = b"", None
        if keep > 0:
            frames, rows = self._cached_frames(lo, lo + keep, rate)
            if self.faults.stuck_fifo:
                t = self._tick_t0 + np.arange(lo, lo + keep) / rate
                stuck = np.zeros(keep, bool)
                for a, b in self.faults.stuck_fifo:
                    stuck |= (t >= a) & (t < b)
                all_stuck = bool(stuck.all())
                if stuck.any():
                    frames = frames[~stuck]
                    rows = [r for r, s in zip(rows, stuck, strict=True) if not s] if rows else rows
            else:
                all_stuck = False
            data, truths = frames.tobytes(), rows
        self._advance_ak(self._tick_t0 + due / rate)
        self._push(data, size, stop_mode, truths, count > keep and not all_stuck)

    def _cache_key(self, rate: float) -> tuple[object, ...]:
        """Everything the cached frames depend on besides the tick index."""
        ak = self.ak
        f = self.faults
        return (
            self._epoch,
            self._tick_t0,
            rate,
            (ak.cntl1, ak.mode_since, ak.base, ak.interface_off) if ak is not None else None,
            (id(f), tuple(f.mag_overflow)),
        )

    def _cached_frames(
        self, lo: int, hi: int, rate: float
    ) -> tuple[NDArray[np.uint8], list[TruthRow] | None]:
        """Frame bytes (and truth rows) of ticks lo..hi-1, computed ahead in one batch.

        Frames are a pure function of the tick time, the configuration and the scene,
        so a batch of about FRAME_LOOKAHEAD ticks (`_batch_end`) is computed at once
        and served slice by slice; any change of what they depend on (a register
        write, a fault window, a new operator script that starts before the batch
        ends) discards the batch.
        The noise generator is drawn per batch, so the noise values differ from a
        tick-by-tick run, not their law.
        """
        key = self._cache_key(rate)
        scene = self.env.version()  # read before the frames: a later change shows next call
        cache = self._cache
        # The operator's scripts and their perturbations are planned from now on: all
        # the chips dropping their batches at once stalled every bus (16 frame batches
        # in one round of answers, 2026-12-18). A batch that ends before the change stays.
        if (
            cache is not None
            and cache.scene != scene
            and cache.key == key
            and self.env.changed_from(cache.scene) > cache.t_last
        ):
            cache = self._cache = dataclasses.replace(cache, scene=scene)
        if (
            cache is None
            or cache.key != key
            or cache.scene != scene
            or lo < cache.lo
            or hi > cache.hi
        ):
            top = self._batch_end(lo, hi, rate)
            t = self._tick_t0 + np.arange(lo, top) / rate
            frames, truth = self._frames(t, self.regs[reg.FIFO_EN], self._slv0())
            cache = self._cache = _FrameBatch(key, lo, top, frames, truth, scene, float(t[-1]))
        a, b = lo - cache.lo, hi - cache.lo
        rows: list[TruthRow] | None = None
        if cache.truth is not None:
            tt, acc, gyr, mag, fresh = cache.truth
            rows = [(float(tt[i]), acc[i], gyr[i], mag[i], bool(fresh[i])) for i in range(a, b)]
        return cache.frames[a:b], rows

    def _batch_end(self, lo: int, hi: int, rate: float) -> int:
        """Where a batch that starts at tick lo ends: at the first point of this chip's
        grid at least half a batch on, and never before hi. The grid is one of
        simulated time (a batch's length apart, offset by `batch_phase`): tick indices
        count from each chip's own start, and chips set up 0.45 s apart had ended up
        on one grid there."""
        n = FRAME_LOOKAHEAD
        grid = self.batch_phase * n - self._tick_t0 * rate  # a grid point, in ticks
        end = lo + max(1, n // 2)
        end += math.ceil((grid - end) % n)
        return max(hi, end)

    def _advance_ak(self, t_last: float) -> None:
        if self.ak is not None and self._slv0() is not None:
            self.ak.last_m = self.ak.measurement_at(t_last)

    def _push(
        self,
        data: bytes,
        size: int,
        stop_mode: bool,
        truths: list[TruthRow] | None,
        skipped: bool,
    ) -> None:
        room = reg.FIFO_SIZE - len(self.fifo)
        if skipped or len(data) > room:
            self.regs[reg.INT_STATUS] |= reg.INT_STATUS_FIFO_OFLOW
        if stop_mode:
            self.fifo.extend(data[:room])
            if truths is not None:
                self._pending.extend(truths[: room // size])
        else:
            self.fifo.extend(data)
            if len(self.fifo) > reg.FIFO_SIZE:
                del self.fifo[: len(self.fifo) - reg.FIFO_SIZE]
                self._pending.clear()  # alignment is gone; nothing after this is trusted
                truths = None
            if truths is not None:
                self._pending.extend(truths)

    # --- frame generation ----------------------------------------------------
    def _frames(
        self, t: FloatArray, en: int, slv0: tuple[int, int] | None
    ) -> tuple[NDArray[np.uint8], TruthArrays | None]:
        """(n, frame size) bytes of the sources in `en` (FIFO_EN bits) for ticks at times t.

        Also the truth of each tick if recorded. The FIFO and the data registers
        both come from here, so they agree on scale, byte order and noise law.
        """
        n = t.shape[0]
        true = true_readings(self.env, self.truth, t)
        temp = self.truth.temperature(t)
        noise = self._rng.standard_normal((n, 9)) if self._noise else None
        if noise is not None:  # the DLPF bandwidth sets how much white noise gets through
            accel_factor, gyro_factor = (
                dlpf.accel_noise_factor(self.regs),
                dlpf.gyro_noise_factor(self.regs),
            )
            if accel_factor != 1.0:
                noise[:, 0:3] *= accel_factor
            if gyro_factor != 1.0:
                noise[:, 3:6] *= gyro_factor
        accel, gyro, _ = apply_errors(self.truth, true, temp, noise, self._kinv)
        cols: list[NDArray[np.uint8]] = []

        def be(values: NDArray[np.int64]) -> NDArray[np.uint8]:
            return values.astype(">i2").view(np.uint8).reshape(n, -1)

        if en & reg.FIFO_EN_ACCEL:
            lsb = ACCEL_LSB_PER_G[_ACCEL_FS[(self.regs[reg.ACCEL_CONFIG] >> 3) & 3]]
            cols.append(be(_int16(accel * (lsb / STANDARD_GRAVITY))))
        if en & reg.FIFO_EN_TEMP:
            cols.append(be(_int16((temp - TEMP_OFFSET_DEGC) * TEMP_LSB_PER_DEGC)))
        gyro_counts = _int16(
            np.degrees(gyro) * GYRO_LSB_PER_DPS[_GYRO_FS[(self.regs[reg.GYRO_CONFIG] >> 3) & 3]]
        )
        gyro_bits = en & reg.FIFO_EN_GYRO_XYZ
        if gyro_bits == reg.FIFO_EN_GYRO_XYZ:  # the usual case: all three in one go
            cols.append(be(gyro_counts))
        else:
            for bit, axis in ((0x40, 0), (0x20, 1), (0x10, 2)):
                if en & bit:
                    cols.append(be(gyro_counts[:, axis : axis + 1]))
        mag_true = np.full((n, 3), np.nan)
        fresh = np.zeros(n, bool)
        if en & reg.FIFO_EN_SLV0 and slv0 is not None:
            image, mag_true, fresh = self._ak_image(t)
            start, length = slv0
            window = np.zeros((n, length), np.uint8)
            usable = max(0, min(length, AK_IMAGE_REGISTERS - start))
            window[:, :usable] = image[:, start : start + usable]
            cols.append(window)
        data = np.hstack(cols) if cols else np.zeros((n, 0), np.uint8)
        if not self.record:
            return data, None
        return data, (t, true.accel, true.gyro, mag_true, fresh)

    def _ak_image(self, t: FloatArray) -> tuple[NDArray[np.uint8], FloatArray, NDArray[np.bool_]]:
        """AK8963 registers 0x00..0x0C as slave 0 sees them at each tick."""
        n = t.shape[0]
        image = np.zeros((n, AK_IMAGE_REGISTERS), np.uint8)
        image[:, reg.AK_WIA] = reg.AK_WIA_VALUE
        ak = self._ak_reachable(self.regs[reg.I2C_SLV0_ADDR] & 0x7F)
        truth_out = np.full((n, 3), np.nan)
        if ak is None:
            return np.zeros_like(image), truth_out, np.zeros(n, bool)
        image[:, reg.AK_CNTL1] = ak.cntl1
        m = ak.measurement_index(t)
        prev = np.concatenate([[ak.last_m], m[:-1]])
        fresh = m > prev
        ak.last_m = int(m[-1])
        if not (m > 0).any():
            return image, truth_out, fresh
        uniq, inverse = np.unique(m, return_inverse=True)
        counts_u, over_u, true_mag = self._ak_counts(ak.measurement_time(uniq))
        counts, over = counts_u[inverse], over_u[inverse]
        valid = m > 0
        image[:, reg.AK_ST1] = (fresh & valid) * reg.AK_ST1_DRDY | ((m - prev) > 1) * reg.AK_ST1_DOR
        image[:, reg.AK_HXL : reg.AK_HXL + 6] = (
            np.where(valid[:, None], counts, 0).astype("<i2").view(np.uint8).reshape(n, 6)
        )
        image[:, reg.AK_ST2] = (reg.AK_ST2_BITM if ak.bits16 else 0) | over * reg.AK_ST2_HOFL
        truth_out = np.where(valid[:, None], true_mag[inverse], np.nan)
        return image, truth_out, fresh & valid

    def _ak_counts(
        self, t_meas: FloatArray
    ) -> tuple[NDArray[np.int64], NDArray[np.bool_], FloatArray]:
        """HX/HY/HZ counts, HOFL and the true field of AK8963 measurements finished at t_meas."""
        ak = self.ak
        assert ak is not None
        true = true_readings(self.env, self.truth, t_meas, with_accel=False)
        noise = self._rng.standard_normal((t_meas.shape[0], 9)) if self._noise else None
        _, _, mag = apply_errors(
            self.truth, true, self.truth.temperature(t_meas), noise, self._kinv
        )
        chip_ut = mag @ _MAG_CHIP_FROM_ACCEL.T
        counts = _int16(chip_ut * ak.counts_per_ut(), ak.full_scale(ak.bits16))
        over = ak.overflowing(chip_ut)
        for a, b in self.faults.mag_overflow:
            over |= (t_meas >= a) & (t_meas < b)
        return counts, over, true.mag

    def _ak_sample(self, m: int) -> Sample:
        """Measurement m as the AK8963's data registers hold it, the same on every read."""
        ak = self.ak
        assert ak is not None
        f = self.faults
        key = (
            m,
            ak.base,
            ak.mode_since,
            ak.cntl1,
            self.env.version(),
            id(f),
            tuple(f.mag_overflow),
        )
        hit = self._ak_samples.get(key)
        if hit is not None:
            return hit
        counts, over, _ = self._ak_counts(ak.measurement_time(np.array([m], np.int64)))
        c = counts[0]
        sample: Sample = ((int(c[0]), int(c[1]), int(c[2])), bool(over[0]))
        if len(self._ak_samples) >= AK_SAMPLE_CACHE:
            self._ak_samples.clear()
        self._ak_samples[key] = sample
        return sample

    # --- the internal master's slaves 0-3 and the sensor data registers ----------
    def _ak_reachable(self, address: int) -> SimAk8963 | None:
        ak = self.ak
        if ak is None or address != reg.AK8963_ADDRESS or ak.interface_off:
            return None
        return ak

    def _tick_time(self, tick: int) -> float:
        return self._tick_t0 + tick / self.rate_hz

    def _run_writing_slaves(self, first: int, due: int, rate: float) -> None:
        """Writing slaves send I2C_SLVx_DO on their first tick among first..due.

        A slave that writes every tick writes the same byte again and again; the
        AK8963 model ignores a rewrite of the running mode, so applying it once
        per brought-up-to-date span is the same as applying it on every tick.
        """
        for slave in enabled_slaves(self.regs):
            if slave.reads:
                continue
            step = master_delay(self.regs) if slave.delayed else 1
            tick = -(-first // step) * step
            if tick > due:
                continue
            ak = self._ak_reachable(slave.address)
            if ak is None:
                self.regs[reg.I2C_MST_STATUS] |= I2C_MST_STATUS_SLV_NACK[slave.index]
                continue
            ak.write(
                slave.register, self.regs[slave.write_value_register], self._tick_t0 + tick / rate
            )

    def _slave_read(self, slave: Slave, tick: int) -> bytes | None:
        ak = self._ak_reachable(slave.address)
        if ak is None:
            return None
        now = self._tick_time(tick)
        data = bytes(
            ak.read_register(slave.register + i, now, self._ak_sample) for i in range(slave.length)
        )
        return swap_words(data, slave.register, slave.groups_start_odd) if slave.byte_swap else data

    def _update_ext_sens(self) -> None:
        """EXT_SENS_DATA as the reading slaves left it at the newest sample tick.

        Slaves fill the 24 bytes in slave order (RM-000008 4.22). Only the newest
        slave tick is evaluated, after replaying the one before it so that the
        AK8963 sees the reads that ended its previous measurement (its DRDY and
        DOR bits then come out as with a read on every tick).
        """
        k = self._ticks
        if not self.master_on or k <= self._ext_tick:
            return
        offset = 0
        for slave in enabled_slaves(self.regs):
            if not slave.reads:
                continue
            length = min(slave.length, EXT_SENS_BYTES - offset)
            if length <= 0:
                break
            step = master_delay(self.regs) if slave.delayed else 1
            tick = (k // step) * step
            if tick >= 1 and tick > self._ext_tick:
                if tick - step >= 1 and tick - step > self._ext_tick:
                    self._slave_read(slave, tick - step)
                data = self._slave_read(slave, tick)
                if data is None:
                    self.regs[reg.I2C_MST_STATUS] |= I2C_MST_STATUS_SLV_NACK[slave.index]
                else:
                    start = reg.EXT_SENS_DATA_00 + offset
                    self.regs[start : start + length] = data[:length]
            offset += length
        self._ext_tick = k

    def _update_data_registers(self) -> None:
        """ACCEL/TEMP/GYRO_OUT hold the newest sample tick (RM-000008 4.17-4.21)."""
        if not self.awake or self._ticks < 1 or self._ticks == self._data_tick:
            return
        t = np.array([self._tick_time(self._ticks)])
        frame, _ = self._frames(t, DATA_SOURCES, None)
        self.regs[DATA_REGISTERS.start : DATA_REGISTERS.stop] = frame[0].tobytes()
        self._data_tick = self._ticks

    # --- the AK8963 on the host bus (bypass mode) ---------------------------------
    def bypass_read(self, register: int, length: int, now: float) -> bytes:
        """A read at 0x0C: the AK8963's register pointer advances byte by byte."""
        ak = self._bypass_ak()
        return bytes(ak.read_register(register + i, now, self._ak_sample) for i in range(length))

    def bypass_write(self, register: int, values: bytes, now: float) -> None:
        ak = self._bypass_ak()
        self._epoch += 1  # the AK8963 may change mode
        for i, value in enumerate(values):
            ak.write(register + i, value, now)

    def _bypass_ak(self) -> SimAk8963:
        ak = self.ak
        if ak is None or ak.interface_off:
            raise OSError(errno.EREMOTEIO, "Remote I/O error")
        return ak

    # --- register access ---------------------------------------------------
    def fail_maybe(self, now: float, fifo_bytes: int = 0) -> None:
        """Raise the OSError a real adapter would report for this transaction, if any."""
        if self.faults.is_absent(now):
            raise OSError(errno.EREMOTEIO, "Remote I/O error")
        f = self.faults
        r = float(self._fault_rng.random()) if f.nack_rate + f.timeout_rate + f.eio_rate else 1.0
        code = (
            errno.EREMOTEIO
            if r < f.nack_rate
            else errno.ETIMEDOUT
            if r < f.nack_rate + f.timeout_rate
            else errno.EIO
            if r < f.nack_rate + f.timeout_rate + f.eio_rate
            else 0
        )
        if code:
            if fifo_bytes:  # the transfer broke off part-way: some bytes already left the FIFO
                self._pop_fifo(int(self._fault_rng.integers(1, fifo_bytes + 1)), deliver=False)
            raise OSError(code, "simulated I2C error")

    def read_burst(self, register: int, length: int) -> bytes:
        if register == reg.FIFO_R_W:
            out = self._pop_fifo(length)
        else:
            end = register + length
            if register < DATA_REGISTERS.stop and end > DATA_REGISTERS.start:
                self._update_data_registers()
            if register < EXT_SENS_REGISTERS.stop and end > EXT_SENS_REGISTERS.start:
                self._update_ext_sens()
            out = bytes(self._read_one(min(register + i, 127)) for i in range(length))
        if self.regs[reg.INT_PIN_CFG] & INT_PIN_CFG_ANYRD_2CLEAR:
            self.regs[reg.INT_STATUS] = 0
        return out

    def read(self, register: int) -> int:
        return self.read_burst(register, 1)[0]

    def _pop_fifo(self, length: int, *, deliver: bool = True) -> bytes:
        take = bytes(self.fifo[:length])
        del self.fifo[:length]
        if take:
            self._last_byte = take[-1]
        if len(take) < length:  # an empty FIFO repeats the last byte read (RM 4.37)
            take += bytes([self._last_byte]) * (length - len(take))
        if self.record and self._pending:
            self._consumed += length
            size = self.frame_size()
            while self._pending and self._consumed >= size:
                row = self._pending.pop(0)
                if deliver:  # bytes lost in a failed transfer never reach the driver
                    self.delivered.append(row)
                self._consumed -= size
        return take

    def _read_one(self, register: int) -> int:
        if register in (reg.FIFO_COUNTH, reg.FIFO_COUNTH + 1):
            count = len(self.fifo)
            return (count >> 8) & 0x1F if register == reg.FIFO_COUNTH else count & 0xFF
        value = self.regs[register]
        if register in (reg.INT_STATUS, reg.I2C_MST_STATUS):  # read-to-clear
            self.regs[register] = 0
        return value

    def write(self, register: int, value: int, now: float) -> None:
        self.write_log.append((register, value))
        self._epoch += 1
        value &= 0xFF
        if register == reg.PWR_MGMT_1:
            if value & reg.PWR_MGMT_1_H_RESET:
                ak = self.ak
                self.power_on(now)
                self.ak = ak  # the AK8963 is a separate die: an MPU reset leaves it alone
                return
            was_awake = self.awake
            self.regs[register] = value
            if self.awake and not was_awake:
                self._anchor(now)
        elif register == reg.USER_CTRL:
            if value & reg.USER_CTRL_FIFO_RST:
                self.fifo.clear()
                self._pending.clear()
                self._consumed = 0
            self.regs[register] = value & ~(reg.USER_CTRL_FIFO_RST | 0x03)
        elif register in (reg.SMPLRT_DIV, reg.CONFIG):
            self.regs[register] = value
            self._anchor(now)
        elif register == reg.GYRO_CONFIG:
            rate_changes = (value ^ self.regs[register]) & 0x03  # FCHOICE_B picks 32 kHz
            self.regs[register] = value
            if rate_changes:
                self._anchor(now)
        elif register == reg.I2C_SLV4_CTRL:
            self.regs[register] = value
            if value & reg.I2C_SLV_EN:
                self._slv4_due = now + 1.0 / self.rate_hz if self.master_on else math.inf
        elif register not in (reg.WHO_AM_I, reg.INT_STATUS, reg.FIFO_COUNTH):
            self.regs[register] = value

    def service_master(self, now: float) -> None:
        """Finish a pending slave-4 transfer once a sample tick has passed."""
        if now < self._slv4_due:
            return
        self._slv4_due = math.inf
        self._epoch += 1  # the AK8963 may change mode
        self.regs[reg.I2C_SLV4_CTRL] &= ~reg.I2C_SLV_EN & 0xFF
        address = self.regs[reg.I2C_SLV4_ADDR]
        register = self.regs[reg.I2C_SLV4_REG]
        if self.ak is None or (address & 0x7F) != reg.AK8963_ADDRESS:
            self.regs[reg.I2C_MST_STATUS] |= reg.I2C_MST_STATUS_SLV4_NACK
            return
        if address & reg.I2C_SLV_READ:
            self.regs[reg.I2C_SLV4_DI] = self.ak.read(register)
        else:
            self.ak.write(register, self.regs[reg.I2C_SLV4_DO], now)
        self.regs[reg.I2C_MST_STATUS] |= reg.I2C_MST_STATUS_SLV4_DONE
