"""Does the held-out error predict the error at new orientations? (issue 16, part 4)

Run: .venv/bin/python -m benchmarks.validation_benchmark [--trials N]

For simulated sets with known truth (icocal.calibration.synthetic): fit, take the
held-out error (icocal.calibration.validation: leave-one-out over 20 face means,
folds of whole direction cells over magnetometer sets), and compare it with the
truth: for face means, the RMS of |calibrated| / reference - 1 over 2 000 fresh face
means at new, uniformly random orientations with the set's noise (what a new face
will show); for magnetometer sets, whose held-out figure takes the noise off, the
same without noise (the calibration's own error, the fit benchmark's "mag err").
Target: held-out / truth within a factor of 2 on every set. The in-sample RMS (the
fit's own report) is shown beside it: it is the figure that flatters the fit.
"""

from __future__ import annotations

import argparse
import datetime as dt
import statistics
from collections.abc import Callable

import numpy as np

from benchmarks.machine import describe
from icocal.calibration import SensorModel, fit
from icocal.calibration import synthetic as syn
from icocal.calibration.validation import calibrated_magnitude_errors, held_out_error
from icocal.geometry import Icosahedron
from icocal.units import STANDARD_GRAVITY
from icocal.vocabulary import FieldSensor, ModelKind

FACE_NOISE = 5e-3  # m/s^2, a 10 s face mean at 400 Hz (as benchmarks.fit)
MAG_REF = 32.0  # uT (Peng et al. 2022, Sec. IV-A)
MAG_NOISE = 0.6  # uT, one AK8963 sample
FRESH = 2000
TARGET = 2.0
# A scenario's set maker: (the set, the noise of one of its readings).
Maker = Callable[[np.random.Generator], tuple[syn.SyntheticSet, float]]


class Scenario:
    def __init__(
        self,
        name: str,
        sensor: FieldSensor,
        fit_model: ModelKind,
        make: Maker,
    ) -> None:
        self.name, self.sensor, self.fit_model, self.make = name, sensor, fit_model, make


def _faces(kind: str, outliers: int, cross: float = 0.0) -> Maker:
    def make(rng: np.random.Generator) -> tuple[syn.SyntheticSet, float]:
        truth = syn.random_model(rng, kind, STANDARD_GRAVITY, bias_fraction=0.1)
        if cross:
            K = truth.K.copy()
            K[0, 1] = K[1, 0] = cross
            truth = SensorModel(K, truth.b, "full")
        data = syn.face_means_set(
            truth,
            STANDARD_GRAVITY,
            Icosahedron().normals,
            FACE_NOISE,
            rng,
            outlier_count=outliers,
        )
        return data, FACE_NOISE

    return make


def _sphere(kind: str, n: int, fraction: float) -> Maker:
    def make(rng: np.random.Generator) -> tuple[syn.SyntheticSet, float]:
        truth = syn.random_model(rng, kind, MAG_REF)
        data = syn.sphere_set(truth, MAG_REF, n, MAG_NOISE, rng, outlier_fraction=fraction)
        return data, MAG_NOISE

    return make


SCENARIOS = (
    Scenario("20 faces, clean", "accel", "full", _faces("full", 0)),
    Scenario("20 faces, 3 disturbed", "accel", "full", _faces("full", 3)),
    Scenario("20 faces, diagonal fit, K_xy 0.02", "accel", "diagonal", _faces("diagonal", 0, 0.02)),
    Scenario("2 000 mag, clean", "mag", "full", _sphere("full", 2000, 0.0)),
    Scenario("2 000 mag, 15 % disturbed", "mag", "full", _sphere("full", 2000, 0.15)),
    Scenario("20 000 mag, 15 % disturbed", "mag", "full", _sphere("full", 20000, 0.15)),
)


def truth_errors(
    model: SensorModel, data: syn.SyntheticSet, noise: float, rng: np.random.Generator
) -> tuple[float, float]:
    """(RMS % over fresh noisy readings at new orientations, the same without noise)."""
    u = syn.random_directions(FRESH, rng)
    clean = data.truth.invert(data.reference * u)
    noisy = clean + rng.normal(scale=noise, size=clean.shape)
    fresh = calibrated_magnitude_errors(model, noisy, data.reference)
    own = calibrated_magnitude_errors(model, clean, data.reference)
    return 100.0 * float(np.sqrt(np.mean(fresh**2))), 100.0 * float(np.sqrt(np.mean(own**2)))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=20, help="sets per scenario")
    args = parser.parse_args(argv)
    now = dt.datetime.now().isoformat(timespec="minutes")
    print(f"# validation benchmark, {now}, {describe()}")
    print(f"{args.trials} sets per scenario; medians over the sets; ratio = held-out / truth\n")
    print(
        "| scenario | fit model | scheme | in-sample RMS % | held-out RMS % | truth: fresh "
        "readings RMS % | truth: noise-free % | ratio median | ratio range | within 2x |"
    )
    print("|---|---|---|---:|---:|---:|---:|---:|---|---:|")
    for index, sc in enumerate(SCENARIOS):
        rng = np.random.default_rng(1600 + index)
        inside, held, fresh, own, ratios = [], [], [], [], []
        scheme = ""
        for _ in range(args.trials):
            data, noise = sc.make(rng)
            result = fit(data.raw, sensor=sc.sensor, reference=data.reference, model=sc.fit_model)
            out = held_out_error(
                data.raw, result, sensor=sc.sensor, reference=data.reference, model=sc.fit_model
            )
            assert out is not None
            scheme = out.scheme
            f, o = truth_errors(result.model, data, noise, rng)
            inside.append(result.quality.magnitude_error_rms_pct)
            held.append(out.rms_pct)
            fresh.append(f)
            own.append(o)
            # Face means: the error of a new face mean; magnetometer cells: the
            # calibration's own error (the held-out figure takes the noise off).
            ratios.append(out.rms_pct / (f if sc.sensor == "accel" else o))
        within = sum(1 / TARGET <= r <= TARGET for r in ratios)
        print(
            f"| {sc.name} | {sc.fit_model} | {scheme} | {statistics.median(inside):.4f} | "
            f"{statistics.median(held):.4f} | {statistics.median(fresh):.4f} | "
            f"{statistics.median(own):.4f} | {statistics.median(ratios):.2f} | "
            f"{min(ratios):.2f}-{max(ratios):.2f} | {within}/{len(ratios)} |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
