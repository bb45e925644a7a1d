"""MPU-9255 / MPU-9250 (and the magnetometer-less MPU-6500) over the bus seam.

The chip samples into its 512-byte FIFO; `read_block` drains whole frames in
one `i2c_rdwr` burst and decodes them in one vectorised step. The AK8963 is
read by the MPU's internal I2C master (slave 0) into the same FIFO frames.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

import numpy as np

from icocal.hardware import registers as reg
from icocal.hardware.ak8963 import InternalMaster, MagnetometerSetup
from icocal.hardware.bus import (
    RETRYABLE_ERRNOS,
    I2CBus,
    SystemTimebase,
    Timebase,
    describe_errno,
    i2c_msg,
)
from icocal.hardware.config import ACCEL_FS_SEL, GYRO_FS_SEL, DriverConfig
from icocal.hardware.decode import decode_frames, frame_bytes
from icocal.hardware.errors import BusError, HardwareError, UnknownChipError
from icocal.hardware.mux import MuxPath, device_id
from icocal.hardware.sample_clock import SampleClock
from icocal.samples import SampleBlock

T = TypeVar("T")

RESET_WAIT_S = 0.1  # start-up after H_RESET: 100 ms max (MPU-9255 DS 3.4.2)
CLOCK_WAIT_S = 0.01  # PLL settle after CLKSEL (kernel inv_mpu6050_set_power_itg)
MASTER_OFF_WAIT_S = 0.01  # let aux-bus slaves finish before reset (ArduPilot _hardware_init)
SENSOR_START_S = 0.07  # gyro start-up for the MPU-6500 class (kernel hw_info startup_time)
SMBUS_BLOCK_MAX = 32  # smbus2 I2C_SMBUS_BLOCK_MAX
# Escalation when no FIFO frame arrives for stuck_timeout_s (design choice): each
# strike resets the FIFO, except this one, which re-initialises the chip, and the
# last, which marks the device faulty.
STUCK_REINIT_STRIKE = 2
STUCK_FAULT_STRIKE = 4
# A drain that finds the FIFO at least this full counts as near full: at 500 Hz with
# the magnetometer (23 frames, 46 ms) a poll due every 20 ms came 15 ms late or more.
# Overflows only say that a schedule failed; this says how close it runs (design choice).
NEAR_FULL_SHARE = 0.75


class Mpu9255:
    """One MPU-9255/9250/6500 at `address` on `bus` (optionally behind a mux channel)."""

    def __init__(
        self,
        bus: I2CBus,
        address: int,
        *,
        bus_name: str,
        mux: MuxPath | None = None,
        config: DriverConfig | None = None,
        timebase: Timebase | None = None,
        epoch: float | None = None,
    ) -> None:
        """epoch: the timebase's time of sample index 0, shared by the devices of one
        bench (None: this device's first successful initialise)."""
        if address not in reg.MPU_ADDRESSES:
            raise ValueError(f"an MPU-9255 answers at 0x68 or 0x69, not 0x{address:02x}")
        self._bus = bus
        self.address = address
        self.bus_name = bus_name
        self.mux = mux
        self.config = config or DriverConfig()
        self._time = timebase or SystemTimebase()
        self.device_id = device_id(bus_name, address, mux)
        self.who_am_i: int | None = None
        self.chip: str | None = None
        self._mag: MagnetometerSetup | None = None
        self._with_mag = False
        self._frame = frame_bytes(False)
        self._initialised = False
        self.status = "uninitialised"  # "ok" | "faulty" | "uninitialised"
        self.fault_reason: str | None = None
        # counters
        self.samples = 0
        self.fifo_overflows = 0
        self.fifo_resets = 0
        self.i2c_errors = 0
        self.retries = 0
        self.mag_overflows = 0
        self.reinitialisations = 0
        self.fifo_near_full = 0
        # stream state
        self._index = 0
        # When the very first initialise() failed: the sample clock counts from then, so a
        # device that comes up late keeps its neighbours' timeline (holds are matched
        # across devices by time) instead of starting at 0 seconds later.
        self._first_failure: float | None = None
        # Holds are matched across devices by sample time, and a bench initialises its
        # devices one after another (a few hundred ms each), so each device counting
        # from its own start put the eighth device's timeline 1.8 s behind the first's,
        # more than a 1 s hold overlaps: one epoch for the bench keeps them together.
        self._epoch = epoch
        self._origin = 0.0  # timebase time of t = 0: set by the first initialise
        self._clock = SampleClock(self.config.rate_hz)
        self._last_drain = 0.0
        self._last_frame = 0.0
        self._last_health = 0.0
        self._last_recover = 0.0
        self._failures = 0
        self._stuck_strikes = 0
        self._gap = False

    # --- identity ---------------------------------------------------------
    @property
    def has_magnetometer(self) -> bool:
        return self.who_am_i in reg.CHIPS_WITH_MAGNETOMETER

    @property
    def fingerprint(self) -> str | None:
        """Hex of the AK8963 ASA fuse bytes (the chip has no serial number)."""
        return self._mag.fingerprint if self._mag is not None else None

    @property
    def asa(self) -> tuple[int, int, int] | None:
        return self._mag.asa if self._mag is not None else None

    @property
    def frame_bytes(self) -> int:
        return self._frame

    @property
    def counters(self) -> dict[str, int]:
        return {
            "samples": self.samples,
            "fifo_overflows": self.fifo_overflows,
            "fifo_resets": self.fifo_resets,
            "i2c_errors": self.i2c_errors,
            "retries": self.retries,
            "mag_overflows": self.mag_overflows,
            "reinitialisations": self.reinitialisations,
            "fifo_near_full": self.fifo_near_full,
        }

    def identify(self) -> int:
        """Read WHO_AM_I; unknown values raise UnknownChipError naming value and address."""
        self._select()
        value = self._read(reg.WHO_AM_I)
        if value not in reg.CHIP_NAMES:
            raise UnknownChipError(self.device_id, value)
        self.who_am_i = value
        self.chip = reg.CHIP_NAMES[value]
        return value

    # --- bus access with bounded retries -----------------------------------
    def _xfer(self, what: str, action: Callable[[], T], *, retry: bool = True) -> T:
        attempt = 0
        retries = self.config.retries if retry else 0
        while True:
            try:
                return action()
            except OSError as exc:
                self.i2c_errors += 1
                if exc.errno not in RETRYABLE_ERRNOS or attempt >= retries:
                    tries = attempt + 1
                    raise BusError(
                        f"{self.device_id}: {describe_errno(exc.errno)} on {what} "
                        f"after {tries} attempt{'s' if tries > 1 else ''}",
                        exc.errno,
                    ) from exc
                self._time.sleep(self.config.retry_backoff_s * (2**attempt))
                attempt += 1
                self.retries += 1

    def _select(self) -> None:
        mux = self.mux
        if mux is not None:
            self._xfer(f"mux {mux.label} select", lambda: mux.select(self._bus))

    def _read(self, register: int) -> int:
        return self._xfer(
            f"read 0x{register:02x}",
            lambda: self._bus.read_byte_data(self.address, register),
        )

    def _write(self, register: int, value: int) -> None:
        self._xfer(
            f"write 0x{register:02x}",
            lambda: self._bus.write_byte_data(self.address, register, value),
        )

    def _burst(self, register: int, length: int, *, retry: bool = True) -> bytes:
        def run() -> bytes:
            if length <= SMBUS_BLOCK_MAX:
                return bytes(self._bus.read_i2c_block_data(self.address, register, length))
            write = i2c_msg.write(self.address, [register])
            read = i2c_msg.read(self.address, length)
            self._bus.i2c_rdwr(write, read)
            return bytes(read)

        return self._xfer(f"{length}-byte read from 0x{register:02x}", run, retry=retry)

    # --- configuration -----------------------------------------------------
    @property
    def _user_ctrl_base(self) -> int:
        return reg.USER_CTRL_I2C_MST_EN if self._with_mag else 0

    def initialise(self) -> None:
        """Reset and configure the chip; on failure the device is marked faulty and it raises."""
        try:
            self._configure()
        except HardwareError as exc:
            if not self._initialised and self._first_failure is None:
                self._first_failure = self._time.now()
            self._mark_faulty(str(exc))
            raise
        self.status = "ok"
        self.fault_reason = None
        self._failures = 0
        self._stuck_strikes = 0

    def _configure(self) -> None:
        cfg = self.config
        self.identify()
        self._with_mag = cfg.use_magnetometer and self.has_magnetometer
        self._write(reg.USER_CTRL, 0x00)  # stop the internal master before the reset
        self._time.sleep(MASTER_OFF_WAIT_S)
        self._write(reg.PWR_MGMT_1, reg.PWR_MGMT_1_H_RESET)
        self._time.sleep(RESET_WAIT_S)
        self._write(reg.PWR_MGMT_1, reg.PWR_MGMT_1_CLK_PLL)  # also clears SLEEP
        self._time.sleep(CLOCK_WAIT_S)
        power = self._read(reg.PWR_MGMT_1)
        if power != reg.PWR_MGMT_1_CLK_PLL:
            raise HardwareError(f"{self.device_id}: PWR_MGMT_1 reads 0x{power:02x} after wake-up")
        self._write(reg.PWR_MGMT_2, 0x00)  # all accel and gyro axes on
        self._write(reg.CONFIG, reg.CONFIG_FIFO_MODE_STOP | cfg.dlpf_cfg)
        self._write(reg.SMPLRT_DIV, cfg.sample_rate_div)
        self._write(reg.GYRO_CONFIG, GYRO_FS_SEL[cfg.gyro_range_dps] << 3)  # FCHOICE_B = 00
        self._write(reg.ACCEL_CONFIG, ACCEL_FS_SEL[cfg.accel_range_g] << 3)
        self._write(reg.ACCEL_CONFIG2, cfg.dlpf_cfg)  # ACCEL_FCHOICE_B = 0
        self._write(reg.INT_PIN_CFG, 0x00)  # BYPASS_EN off; INT_ANYRD_2CLEAR off keeps the flag
        self._write(reg.INT_ENABLE, 0x00)  # polled, no INT pin
        if self._with_mag:
            self._write(reg.USER_CTRL, reg.USER_CTRL_I2C_MST_EN)
            self._write(reg.I2C_MST_CTRL, reg.I2C_MST_CTRL_WAIT_FOR_ES | reg.I2C_MST_CLK_400KHZ)
            master = InternalMaster(
                self._read, self._write, self._time.sleep, self._time.now, self.device_id
            )
            self._mag = master.set_up()
        else:
            self._mag = None
        self._frame = frame_bytes(self._with_mag)
        self._time.sleep(SENSOR_START_S)
        fifo_sources = reg.FIFO_EN_TEMP | reg.FIFO_EN_GYRO_XYZ | reg.FIFO_EN_ACCEL
        if self._with_mag:
            fifo_sources |= reg.FIFO_EN_SLV0
        self._write(reg.FIFO_EN, 0x00)
        self._write(reg.USER_CTRL, self._user_ctrl_base | reg.USER_CTRL_FIFO_RST)
        self._write(reg.FIFO_EN, fifo_sources)
        self._write(reg.USER_CTRL, self._user_ctrl_base | reg.USER_CTRL_FIFO_EN)
        self._read(reg.INT_STATUS)  # clear a stale overflow flag
        now = self._time.now()
        if self._initialised:  # a re-initialisation: the samples in between are lost
            self._skip_lost(now)
        else:  # the first success: count from the bench's epoch, or the first failure
            origin = self._epoch if self._epoch is not None else self._first_failure
            self._origin = origin if origin is not None else now
            self._index = max(0, round((now - self._origin) * cfg.rate_hz))
            self._gap = self._first_failure is not None
            self._clock.anchor(self._index, now - self._origin)
        self._last_drain = self._last_frame = self._last_health = now
        self._initialised = True

    def sleep(self) -> None:
        """Put the chip to sleep (used after a scan)."""
        self._select()
        self._write(reg.USER_CTRL, 0x00)
        self._write(reg.PWR_MGMT_1, reg.PWR_MGMT_1_SLEEP)

    # --- reading -------------------------------------------------------------
    def _mark_faulty(self, reason: str) -> None:
        self.status = "faulty"
        self.fault_reason = reason
        self._last_recover = self._time.now()

    def _skip_lost(self, now: float) -> None:
        """Advance the sample index over the samples that arrived since the last drain,
        and put the next sample at `now` on the sample clock."""
        self._index += max(0, round((now - self._last_drain) / self._clock.period_s))
        self._clock.anchor(self._index, now - self._origin)
        self._last_drain = now
        self._gap = True

    def _reset_fifo(self) -> None:
        # FIFO_EN stays set in the same write: USER_CTRL has no separate set/clear bits,
        # and I2C_MST_EN must survive too or the magnetometer stops.
        ctrl = self._user_ctrl_base | reg.USER_CTRL_FIFO_EN | reg.USER_CTRL_FIFO_RST
        self._write(reg.USER_CTRL, ctrl)
        self.fifo_resets += 1
        self._skip_lost(self._time.now())
        self._last_frame = self._last_drain

    def restart_stream(self) -> None:
        """Empty the FIFO before polling starts.

        Initialising several devices one after another takes longer than one FIFO
        holds (46 ms at 500 Hz), so the first devices' FIFOs are full by the time
        polling begins; discarding them here keeps that start-up artefact out of
        the overflow count, which then means what it says: a late poll.
        """
        if self.status != "ok":
            return
        try:
            self._select()
            self._reset_fifo()
            self._read(reg.INT_STATUS)  # clear the overflow flag the full FIFO latched
        except HardwareError as exc:
            self._mark_faulty(str(exc))

    def _empty(self) -> SampleBlock:
        return SampleBlock.empty(self.device_id, self._index, self.config.rate_hz)

    def read_block(self) -> SampleBlock:
        """Drain the FIFO. Returns an empty block (never invented data) when nothing is usable."""
        # A faulty device is retried first, also one whose very first initialise() failed
        # (absent or slow at start-up): it is marked faulty, and must come back like one
        # that failed later rather than raise on every poll.
        if self.status == "faulty":
            if self._time.now() - self._last_recover < self.config.recover_interval_s:
                return self._empty()
            self._last_recover = self._time.now()
            try:
                self.initialise()
            except HardwareError:
                return self._empty()
            self.reinitialisations += 1
        if not self._initialised:
            raise HardwareError(f"{self.device_id}: initialise() must succeed before read_block()")
        try:
            block = self._drain()
        except HardwareError as exc:
            self._failures += 1
            self._gap = True
            if self._failures >= self.config.failures_before_faulty:
                self._mark_faulty(str(exc))
            return self._empty()
        self._failures = 0
        return block

    def _drain(self) -> SampleBlock:
        self._select()
        now = self._time.now()
        if now - self._last_health >= self.config.health_interval_s:
            self._last_health = now
            if not self._health_check():
                return self._empty()
        hi, lo = self._burst(reg.FIFO_COUNTH, 2)
        count = ((hi & 0x1F) << 8) | lo
        if count > (reg.FIFO_SIZE // self._frame) * self._frame:
            # More than whole frames: the FIFO filled up and took part of a frame (512
            # is no multiple of the frame size), so alignment is gone; drop everything
            # rather than guess.
            return self._overflowed()
        frames = count // self._frame
        if frames == 0:
            self._check_stuck(now)
            return self._empty()
        if frames >= NEAR_FULL_SHARE * (reg.FIFO_SIZE // self._frame):
            self.fifo_near_full += 1
        try:
            # No retry here: a transfer that broke off may already have taken bytes out
            # of the FIFO, so a second attempt would start mid-frame.
            data = self._burst(reg.FIFO_R_W, frames * self._frame, retry=False)
        except BusError:
            self._reset_fifo()  # the only safe way back to a frame boundary
            return self._empty()
        self._stuck_strikes = 0
        self._last_drain = self._last_frame = now
        block = self._decode(data, frames)
        # FIFO_COUNT was read just after `now`: every sample before the next index
        # had been produced by then.
        self._clock.observe(self._index, now - self._origin)
        if count > reg.FIFO_SIZE - self.config.fifo_margin_frames * self._frame:
            self._check_overflow_after_count()
        return block

    def _check_overflow_after_count(self) -> None:
        """The FIFO was near full when counted: did it overflow before the burst?

        The frames counted are whole and in order either way (in stop mode the chip
        writes nothing over them), so a late poll keeps them; only what came after is
        lost, and the partial frame an overflow leaves behind needs a reset. The chip's
        flag tells, cleared by every reset and health check; one more read, in this
        case only. A read that fails counts as an overflow: a reset is always safe.
        """
        try:
            overflowed = bool(self._read(reg.INT_STATUS) & reg.INT_STATUS_FIFO_OFLOW)
        except BusError:
            overflowed = True
        if overflowed:
            self._overflowed()

    def _decode(self, data: bytes, frames: int) -> SampleBlock:
        cfg = self.config
        mag_scale = self._mag.scale if self._mag is not None else np.ones(3)
        dec = decode_frames(
            data,
            with_magnetometer=self._with_mag,
            accel_scale=cfg.accel_scale,
            gyro_scale=cfg.gyro_scale,
            mag_scale=mag_scale,
        )
        # The block's first sample where the sample clock puts it on the host's clock,
        # the rest at the nominal rate: rate_hz is what the samples are integrated at,
        # as the firmware that uses the calibration will, and a block's samples keep
        # that spacing exactly for the segmenter. The clock's correction, a few us a
        # block, shows between blocks.
        t = self._clock.time_of(self._index) + np.arange(frames, dtype=np.float64) / cfg.rate_hz
        block = SampleBlock(
            device_id=self.device_id,
            t=t,
            accel=dec.accel,
            gyro=dec.gyro,
            temp=dec.temp,
            mag_t=t[dec.mag_rows],
            mag=dec.mag,
            first_index=self._index,
            rate_hz=cfg.rate_hz,
            discontinuity=self._gap,
        )
        self._gap = False
        self._index += frames
        self.samples += frames
        self.mag_overflows += dec.mag_overflows
        return block

    def _overflowed(self) -> SampleBlock:
        self.fifo_overflows += 1
        self._reset_fifo()
        self._read(reg.INT_STATUS)  # clear the flag this overflow raised
        return self._empty()

    def _health_check(self) -> bool:
        """Catch a power-cycled chip (configuration gone) and overflows the count hid."""
        power = self._read(reg.PWR_MGMT_1)
        user = self._read(reg.USER_CTRL)
        expected_user = self._user_ctrl_base | reg.USER_CTRL_FIFO_EN
        if power != reg.PWR_MGMT_1_CLK_PLL or user != expected_user:
            self.reinitialisations += 1
            self._configure()
            return False
        if self._read(reg.INT_STATUS) & reg.INT_STATUS_FIFO_OFLOW:
            self.fifo_overflows += 1
            self._reset_fifo()
            return False
        return True

    def _check_stuck(self, now: float) -> None:
        if now - self._last_frame < self.config.stuck_timeout_s:
            return
        self._stuck_strikes += 1
        if self._stuck_strikes >= STUCK_FAULT_STRIKE:
            raise HardwareError(
                f"{self.device_id}: FIFO stuck, no frame for "
                f"{now - self._last_drain:.2f} s despite resets and re-initialisation"
            )
        if self._stuck_strikes == STUCK_REINIT_STRIKE:
            self.reinitialisations += 1
            self._configure()
        else:
            self._reset_fifo()
        self._last_frame = self._time.now()
