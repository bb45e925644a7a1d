"""Translate the daemon's and the registry's values into the API's response bodies."""

from __future__ import annotations

from icocal.api.schemas import (
    BindingOut,
    CalibrationOut,
    DeviceCounters,
    DeviceOut,
    MountingOut,
    PoseOut,
    RetirementOut,
    SensorResultOut,
    SessionDeviceOut,
    SessionOut,
)
from icocal.daemon.bench import HardwareBench
from icocal.daemon.sessions.model import CalibrationSession, DeviceRun, SensorResult
from icocal.exports import provenance_dict
from icocal.hardware import DeviceInfo
from icocal.quality import quality_json
from icocal.store import Binding, StoredCalibration


def device_out(bench: HardwareBench, info: DeviceInfo, busy_in: str | None) -> DeviceOut:
    driver = bench.devices.get(info.id)
    who = driver.who_am_i if driver is not None and driver.who_am_i is not None else info.who_am_i
    status = info.status
    if driver is not None and info.status in ("ok", "accel-gyro-only"):
        status = driver.status if driver.status != "ok" else info.status
    return DeviceOut(
        id=info.id,
        bus=info.bus,
        address=f"0x{info.address:02x}",
        mux=info.mux.label if info.mux is not None else None,
        chip=driver.chip if driver is not None and driver.chip else info.chip,
        who_am_i=f"0x{who:02x}" if who is not None else None,
        fingerprint=(driver.fingerprint if driver is not None else None) or info.fingerprint,
        status=status,
        fault_reason=driver.fault_reason if driver is not None else info.detail,
        has_magnetometer=bool(driver is not None and driver.has_magnetometer),
        sample_rate_hz=driver.config.rate_hz if driver is not None else None,
        session_id=busy_in,
        counters=DeviceCounters(**driver.counters) if driver is not None else None,
    )


def _device_run_out(run: DeviceRun) -> SessionDeviceOut:
    return SessionDeviceOut(
        device_id=run.device_id,
        serial=run.serial,
        state=run.state.value,
        reason=run.reason,
        pose=PoseOut(state=run.pose, face=run.face, fraction=min(max(run.fraction, 0.0), 1.0)),
        next_face=run.next_face,
        faces_captured=sorted(run.faces),
        faces={str(k): v for k, v in sorted(run.faces.items())},
        mag_coverage=run.coverage,
        mag_cells=run.mag_cells or None,
        samples=run.samples,
        mounting=MountingOut(
            rotation=[list(row) for row in run.mounting] if run.mounting else None,
            status=run.mounting_status,
        ),
        results=[sensor_result_out(r) for r in run.results],
    )


def sensor_result_out(result: SensorResult) -> SensorResultOut:
    return SensorResultOut(
        sensor=result.sensor,
        model=result.model,
        K=result.K,
        b=result.b,
        accepted=result.accepted,
        reasons=list(result.reasons),
        quality=quality_json(result.quality),
        error=result.error,
        calibration_id=result.calibration_id,
    )


def session_out(session: CalibrationSession) -> SessionOut:
    spec = session.spec
    return SessionOut(
        id=session.session_id,
        state=session.state.value,
        reason=session.reason,
        mode=spec.mode,
        sensors=list(spec.sensors),
        hold_s=spec.hold_s,
        faces_required=spec.faces_required,
        mag_coverage_required=spec.mag_coverage_required,
        created_at=session.created_at,
        started_at=session.started_at,
        finished_at=session.finished_at,
        devices=[_device_run_out(r) for r in session.devices.values()],
    )


def calibration_out(stored: StoredCalibration) -> CalibrationOut:
    rec = stored.record
    return CalibrationOut(
        calibration_id=stored.calibration_id,
        serial=rec.serial,
        sensor=rec.sensor,
        model=rec.model,
        K=[list(row) for row in rec.K],
        b=list(rec.b),
        accepted=rec.accepted,
        reasons=list(rec.reasons),
        calibrated_at=rec.calibrated_at,
        session_id=rec.session_id,
        quality=quality_json(rec.quality),
        provenance=provenance_dict(rec.provenance),
        retired=(
            None
            if stored.retired is None
            else RetirementOut(
                retired_at=stored.retired.retired_at,
                reason=stored.retired.reason,
                retired_by=stored.retired.retired_by,
            )
        ),
    )


def binding_out(binding: Binding) -> BindingOut:
    who = binding.chip.who_am_i
    return BindingOut(
        kind=binding.kind,
        who_am_i=f"0x{who:02x}" if who is not None else None,
        fingerprint=binding.chip.fingerprint,
        session_id=binding.session_id,
        bench_id=binding.bench_id,
        slot=binding.slot,
        bound_by=binding.bound_by,
        bound_at=binding.bound_at,
    )
