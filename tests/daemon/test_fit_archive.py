"""Fit inputs through a real registry and back: the same FitJob, the same fit, bit for bit."""

from __future__ import annotations

import dataclasses
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pytest

from icocal.cli import main as icocal_main
from icocal.daemon.errors import RawArchiveFormatError, RefitNotCurrentError
from icocal.daemon.fit_archive import LABEL, archive_fit_inputs, fit_job_from_archive
from icocal.daemon.fit_records import DeviceRecordFacts, calibration_records
from icocal.daemon.fitjob import FitJob, run_fit_job
from icocal.daemon.refit import plan_refit, refit_unit, store_refit
from icocal.daemon.sessions.stored import load_stored_session
from icocal.daemon.sessions.tracker import FitInputs
from icocal.segmentation import ChannelStats, FaceCapture
from icocal.segmentation.transitions import GyroTransition
from icocal.store import CurrentChangedError, RawArchiveRequest, Registry
from tests.daemon.test_fitjob import job

BENCH, SERIAL, FINGERPRINT = "bench-a", "ARCH-1", "fp-1"


def _inputs(fit_job: FitJob, rng: np.random.Generator) -> FitInputs:
    """Face captures whose means are the job's (what the segmenter would have handed over)."""

    def stats(mean: np.ndarray, n: float) -> ChannelStats:
        return ChannelStats(mean, rng.uniform(1e-6, 1e-4, mean.shape), int(n))

    captures = tuple(
        FaceCapture(
            face=int(face),
            n=int(n),
            t_start=10.0 * i,
            t_end=10.0 * i + 3.0,
            accel=stats(accel, n),
            gyro=stats(gyro, n),
            mag=stats(np.zeros(3), 0),
            temp=stats(np.array([25.0 + i / 10]), n),
            excluded=0,
            angle_deg=1.0,
        )
        for i, (face, n, accel, gyro) in enumerate(
            zip(
                fit_job.face_numbers,
                fit_job.face_counts,
                fit_job.face_accel,
                fit_job.face_gyro,
                strict=True,
            )
        )
    )
    return FitInputs(captures, fit_job.mag_samples, fit_job.mag_coverage, 25.0, 26.9)


def _assert_same_capture(a: FaceCapture, b: FaceCapture) -> None:
    for name in ("face", "n", "t_start", "t_end", "excluded", "angle_deg"):
        assert getattr(a, name) == getattr(b, name), name
    for name in ("accel", "gyro", "mag", "temp"):
        x, y = getattr(a, name), getattr(b, name)
        assert np.array_equal(x.mean, y.mean) and np.array_equal(x.var, y.var), name
        assert x.n == y.n, name


def _assert_same_job(a: FitJob, b: FitJob) -> None:
    for field in dataclasses.fields(FitJob):
        x, y = getattr(a, field.name), getattr(b, field.name)
        if field.name == "transitions":
            assert len(x) == len(y)
            for s, t in zip(x, y, strict=True):
                assert (s.t_first, s.rate_hz) == (t.t_first, t.rate_hz)
                assert s.gyro.dtype == t.gyro.dtype and np.array_equal(s.gyro, t.gyro)
                _assert_same_capture(s.before, t.before)
                _assert_same_capture(s.after, t.after)
        elif isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and np.array_equal(x, y), field.name
        else:
            assert x == y and type(x) is type(y), field.name


def test_a_fit_job_archived_in_the_registry_comes_back_equal_and_fits_the_same(
    tmp_path: Path,
) -> None:
    rng = np.random.default_rng(11)
    fit_job, _ = job(rng)
    arrays, settings = archive_fit_inputs(
        fit_job, _inputs(fit_job, rng), mag_reference_mode="reference"
    )
    assert arrays["face_temp_c"].shape == (20,) and arrays["face_accel_var"].shape == (20, 3)
    with Registry.open(f"sqlite:///{tmp_path / 'r.sqlite3'}") as registry:
        registry.ensure_bench(BENCH)
        device = registry.ensure_device(BENCH, fit_job.device_id, FINGERPRINT)
        session = registry.create_session(BENCH, {})
        info = registry.archive_raw(
            session.session_id, arrays, device_id=device.device_id, label=LABEL, settings=settings
        )
        back = fit_job_from_archive(registry.load_raw(info.archive_id), info.settings or {})
    _assert_same_job(fit_job, back)
    assert back.digest() == fit_job.digest()
    for first, again in zip(run_fit_job(fit_job), run_fit_job(back), strict=True):
        assert (first.sensor, first.accepted, first.reasons) == (
            again.sensor,
            again.accepted,
            again.reasons,
        )
        assert first.K is not None and again.K is not None and np.array_equal(first.K, again.K)
        assert first.b is not None and again.b is not None and np.array_equal(first.b, again.b)


def test_the_gyroscopes_transitions_come_back_bit_for_bit(tmp_path: Path) -> None:
    rng = np.random.default_rng(13)
    plain, _ = job(rng, gyro_model="full")
    captures = _inputs(plain, rng).captures
    transitions = tuple(
        GyroTransition(
            before=captures[i],
            after=captures[i + 1],
            t_first=captures[i].t_end + 0.002,
            rate_hz=500.0,
            gyro=rng.normal(0.0, 0.5, size=(int(rng.integers(1, 900)), 3)).astype(np.float32),
        )
        for i in range(len(captures) - 1)
    )
    fit_job = dataclasses.replace(plain, transitions=transitions, transitions_not_kept=2)
    arrays, settings = archive_fit_inputs(
        fit_job, _inputs(fit_job, rng), mag_reference_mode="reference"
    )
    assert "transitions" not in settings["fit_job"]  # arrays, not JSON
    assert arrays["transition_gyro"].dtype == np.float32
    assert arrays["transition_lengths"].sum() == sum(t.gyro.shape[0] for t in transitions)
    with Registry.open(f"sqlite:///{tmp_path / 'r.sqlite3'}") as registry:
        registry.ensure_bench(BENCH)
        device = registry.ensure_device(BENCH, fit_job.device_id, FINGERPRINT)
        session = registry.create_session(BENCH, {})
        info = registry.archive_raw(
            session.session_id, arrays, device_id=device.device_id, label=LABEL, settings=settings
        )
        back = fit_job_from_archive(registry.load_raw(info.archive_id), info.settings or {})
    _assert_same_job(fit_job, back)
    assert back.digest() == fit_job.digest()
    # A mangled length table is refused, not read across spans.
    broken = {**arrays, "transition_lengths": arrays["transition_lengths"] + 1}
    with pytest.raises(RawArchiveFormatError, match="do not add up"):
        fit_job_from_archive(broken, settings)


@pytest.mark.parametrize("mode", ["reference", "estimated"])
def test_a_refit_of_a_stored_device_reproduces_it_exactly_and_says_where_it_came_from(
    tmp_path: Path, mode: str
) -> None:
    rng = np.random.default_rng(12)
    fit_job, _ = job(rng)
    inputs = _inputs(fit_job, rng)
    with Registry.open(f"sqlite:///{tmp_path / 'r.sqlite3'}") as registry:
        registry.ensure_bench(BENCH)
        registry.ensure_unit(SERIAL)
        device = registry.ensure_device(BENCH, fit_job.device_id, FINGERPRINT)
        settings = {"serials": {fit_job.device_id: SERIAL}, "sensors": list(fit_job.sensors)}
        sid = registry.create_session(BENCH, settings).session_id
        facts = DeviceRecordFacts(
            sid, SERIAL, device.device_id, FINGERPRINT, BENCH, "default", 25.0, 26.9,
            None, None, mag_estimated=mode == "estimated",
        )  # fmt: skip
        made = calibration_records(fit_job, run_fit_job(fit_job), facts, datetime.now(UTC))
        arrays, settings = archive_fit_inputs(fit_job, inputs, mag_reference_mode=mode)
        archive = RawArchiveRequest(sid, device.device_id, LABEL, arrays, settings)
        originals = registry.store_calibrations([r for r, _ in made], archive=archive)
        refit = refit_unit(registry, SERIAL)
        assert refit.session_id == sid and refit.stored and refit.current
        assert refit.largest_change == {"accel": 0.0, "gyro": 0.0, "mag": 0.0}
        assert sorted(refit.source_calibration_ids.values()) == sorted(originals)
        current = registry.current_calibration(SERIAL)
        assert current.session_id == sid
        mag = current.calibrations["mag"].record
        assert ("scale_unreferenced" in mag.reasons) == (mode == "estimated")
        for result in refit.results:
            stored = current.calibrations[result.sensor]
            assert stored.calibration_id == result.calibration_id
            assert stored.record.provenance.source_session_id == sid
            assert stored.record.provenance.input_digest == fit_job.digest()
        # The session, as the registry rebuilds it after a restart, shows what it produced
        # itself; the refit is in the unit's history.
        [run] = load_stored_session(registry, sid).devices.values()
        assert sorted(r.calibration_id for r in run.results) == sorted(originals)
        assert len(registry.history(SERIAL)) == 2 * len(originals)


def test_archives_that_are_not_fit_inputs_are_refused_with_the_reason() -> None:
    fit_job, _ = job(np.random.default_rng(13))
    arrays, settings = archive_fit_inputs(
        fit_job, _inputs(fit_job, np.random.default_rng(1)), mag_reference_mode="estimated"
    )
    with pytest.raises(RawArchiveFormatError, match="format"):
        fit_job_from_archive(arrays, {**settings, "format": "raw-samples/1"})
    without = {k: v for k, v in arrays.items() if k != "face_accel"}
    with pytest.raises(RawArchiveFormatError, match="'face_accel'"):
        fit_job_from_archive(without, settings)


def _store_session(
    registry: Registry, fit_job: FitJob, inputs: FitInputs, device_id: int
) -> tuple[str, list[int]]:
    settings = {"serials": {fit_job.device_id: SERIAL}, "sensors": list(fit_job.sensors)}
    sid = registry.create_session(BENCH, settings).session_id
    facts = DeviceRecordFacts(
        sid, SERIAL, device_id, FINGERPRINT, BENCH, "default", 25.0, 26.9,
        None, None, mag_estimated=False,
    )  # fmt: skip
    made = calibration_records(fit_job, run_fit_job(fit_job), facts, datetime.now(UTC))
    arrays, archived = archive_fit_inputs(fit_job, inputs, mag_reference_mode="reference")
    archive = RawArchiveRequest(sid, device_id, LABEL, arrays, archived)
    return sid, registry.store_calibrations([r for r, _ in made], archive=archive)


def test_a_refit_leaves_a_retired_calibration_withdrawn(tmp_path: Path) -> None:
    rng = np.random.default_rng(14)
    fit_job, _ = job(rng)
    with Registry.open(f"sqlite:///{tmp_path / 'r.sqlite3'}") as registry:
        registry.ensure_bench(BENCH)
        registry.ensure_unit(SERIAL)
        device = registry.ensure_device(BENCH, fit_job.device_id, FINGERPRINT)
        _, ids = _store_session(registry, fit_job, _inputs(fit_job, rng), device.device_id)
        mag_id = next(i for i in ids if registry.get_calibration(i).record.sensor == "mag")
        registry.retire_calibration(mag_id, "magnetometer damaged on the line", retired_by="qa")
        refit = refit_unit(registry, SERIAL)
        assert refit.stored and sorted(refit.largest_change) == ["accel", "gyro"]
        assert sorted(r.sensor for r in refit.results) == ["accel", "gyro"]
        assert sorted(registry.current_calibration(SERIAL).calibrations) == ["accel", "gyro"]
        mags = registry.history(SERIAL, sensor="mag")
        assert [(m.calibration_id, m.retired is not None) for m in mags] == [(mag_id, True)]


def test_a_conditional_store_refuses_when_another_session_became_current(
    tmp_path: Path,
) -> None:
    rng = np.random.default_rng(15)
    fit_job, _ = job(rng)
    with Registry.open(f"sqlite:///{tmp_path / 'r.sqlite3'}") as registry:
        registry.ensure_bench(BENCH)
        registry.ensure_unit(SERIAL)
        device = registry.ensure_device(BENCH, fit_job.device_id, FINGERPRINT)
        inputs = _inputs(fit_job, rng)
        first, _ = _store_session(registry, fit_job, inputs, device.device_id)
        plan = plan_refit(registry, SERIAL)
        assert plan.session_id == first
        second, _ = _store_session(registry, fit_job, inputs, device.device_id)  # meanwhile
        before = registry.history(SERIAL)
        with pytest.raises(RefitNotCurrentError, match=second):
            store_refit(registry, plan, run_fit_job(plan.job))
        assert registry.history(SERIAL) == before  # nothing stored
        assert registry.current_calibration(SERIAL).session_id == second
        # The registry's own precondition, which the refit relies on.
        records = [r.record for r in registry.history(SERIAL) if r.record.session_id == first]
        with pytest.raises(CurrentChangedError, match=f"not {first}"):
            registry.store_calibrations(records, while_current=(SERIAL, first))
        assert registry.history(SERIAL) == before


def test_refit_all_passes_over_a_unit_never_calibrated(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rng = np.random.default_rng(16)
    fit_job, _ = job(rng)
    url = f"sqlite:///{tmp_path / 'r.sqlite3'}"
    with Registry.open(url) as registry:
        registry.ensure_bench(BENCH)
        registry.ensure_unit(SERIAL)
        registry.ensure_unit("NEVER-CALIBRATED")  # named by a session that stored nothing
        device = registry.ensure_device(BENCH, fit_job.device_id, FINGERPRINT)
        _store_session(registry, fit_job, _inputs(fit_job, rng), device.device_id)
    assert icocal_main(["refit", "--db", url, "--all", "--dry-run"]) == 0
    lines = {line.split()[0]: line for line in capsys.readouterr().out.splitlines()[1:]}
    assert "skipped" in lines["NEVER-CALIBRATED"] and "no calibration" in lines["NEVER-CALIBRATED"]
    assert "dry-run" in lines[SERIAL]
