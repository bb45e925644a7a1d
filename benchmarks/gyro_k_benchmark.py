"""How well the turns between holds recover the gyroscope's K (issue 16, part 2).

Run: .venv/bin/python -m benchmarks.gyro_k_benchmark [--trials N]

Each trial is one simulated chip (random truth, random mounting) on the
register-level bench, turned by the operator over all 20 faces (3 s holds,
1.5 s turns) and read through the driver into a FaceSegmenter, then fitted by
the daemon's own fit job (accelerometer and magnetometer fitted first, then
the gyroscope from the transitions). The error is the largest element of
|K - K_truth| with K_truth the simulator's recoverable K (GroundTruth.
gyro_K_observable). Baseline: the bias-only model (K = I) the fit job gave
before, whose error is |I - K_truth|. Target: 2e-3 per element.
"""

from __future__ import annotations

import argparse
import datetime as dt
import statistics
import time

import numpy as np

from benchmarks.machine import describe
from icocal.daemon.fitjob import FitJob, run_fit_job
from icocal.hardware.sim import SimBench, TruthSpread
from icocal.segmentation import FaceSegmenter, SegmenterConfig
from icocal.segmentation.transitions import GyroTransition
from icocal.vocabulary import Sensor
from tests.integration.session import Session

TARGET = 2e-3
SCENARIOS: tuple[tuple[str, tuple[Sensor, ...], int], ...] = (
    ("20 faces, gravity + field", ("accel", "gyro", "mag"), 20),
    ("20 faces, gravity only", ("accel", "gyro"), 20),
    ("12 faces, gravity only", ("accel", "gyro"), 12),
)


def _session(seed: int) -> tuple[SimBench, FaceSegmenter]:
    bench = SimBench.stepped(1, seed=seed, spread=TruthSpread(mounting="random"))
    truth = bench.truth(bench.device_ids[0])

    def make(_: str) -> FaceSegmenter:
        centre = tuple(float(c) for c in -truth.mag_b)
        return FaceSegmenter(
            SegmenterConfig(hold_s=2.0, mag_center_ut=centre), mounting=truth.mounting
        )

    session = Session(bench, make, seed=seed)
    bench.operator.run("random", hold_s=3.0, transition_s=1.5, dance_s=20.0)
    session.run_to_end()
    return bench, session.devices[bench.device_ids[0]].segmenter


def _job(bench: SimBench, seg: FaceSegmenter, sensors: tuple[Sensor, ...], faces: int) -> FitJob:
    caps = sorted(seg.captures.values(), key=lambda c: c.t_start)[:faces]
    transitions: tuple[GyroTransition, ...] = seg.transitions()[: faces - 1]
    return FitJob(
        device_id=bench.device_ids[0],
        sensors=sensors,
        face_numbers=np.array([c.face for c in caps], dtype=np.float64),
        face_accel=np.array([c.accel.mean for c in caps]),
        face_counts=np.array([c.accel.n for c in caps], dtype=np.float64),
        face_gyro=np.array([c.gyro.mean for c in caps]),
        mag_samples=seg.mag_samples(),
        accel_reference=bench.gravity_ms2,
        mag_reference=float(np.linalg.norm(bench.field_world_ut)),
        mag_coverage=seg.coverage.fraction,
        faces_required=faces,
        mag_coverage_required=0.5,
        gyro_model="full",
        transitions=transitions,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=5)
    args = parser.parse_args()
    rows: dict[str, list[tuple[float, float, float, bool]]] = {s[0]: [] for s in SCENARIOS}
    for trial in range(args.trials):
        bench, seg = _session(100 + trial)
        expected = bench.truth(bench.device_ids[0]).gyro_K_observable()
        for name, sensors, faces in SCENARIOS:
            job = _job(bench, seg, sensors, faces)
            t0 = time.perf_counter()
            gyro = next(o for o in run_fit_job(job) if o.sensor == "gyro")
            seconds = time.perf_counter() - t0
            assert gyro.K is not None
            error = float(np.abs(gyro.K - expected).max())
            baseline = float(np.abs(np.eye(3) - expected).max())
            rows[name].append((error, baseline, seconds, gyro.accepted))
    print(f"# gyroscope K from transitions, {args.trials} trials, {dt.date.today()}")
    print(f"# {describe()}")
    print(f"# max |K - K_truth| per element; baseline: bias only (K = I); target {TARGET:g}")
    header = ("scenario", "median err", "max err", "baseline med", "ratio", "accepted", "job s")
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    for name, values in rows.items():
        err = [v[0] for v in values]
        base = [v[1] for v in values]
        ratio = statistics.median(base) / statistics.median(err)
        accepted = sum(v[3] for v in values)
        print(
            f"| {name} | {statistics.median(err):.1e} | {max(err):.1e} | "
            f"{statistics.median(base):.1e} | {ratio:.0f}x | {accepted}/{len(values)} | "
            f"{statistics.median(v[2] for v in values):.2f} |"
        )


if __name__ == "__main__":
    main()
