"""What ignoring the accelerometer bias's temperature drift costs (issue 16, part 3).

Run: .venv/bin/python -m benchmarks.temperature_benchmark [--trials N]

Simulated chips (the simulator's truth and error law: icocal.hardware.sim.truth and
sensor.apply_errors, the datasheet's +-1.5 mg/degC drift as 1-sigma per axis) warm up
while an operator holds the 20 faces for 3 s each with 1.5 s turns, from 20 s after
power-on; each face mean carries the noise of its 1 500 samples. Each session is
fitted twice: the paper's model (K, b: the baseline) and K, b0 with the coefficient
(icocal.calibration.temperature). Both are then scored against the truth on 2 000
fresh orientations at temperatures spread over that session's warm-up, noise-free:
the RMS and max of |calibrated| / g - 1. "ratio" is baseline / with-coefficient.
The coefficient's error is given in its own standard errors (RMS over axes and chips).
"""

from __future__ import annotations

import argparse
import datetime as dt
from dataclasses import dataclass

import numpy as np

from benchmarks.machine import describe
from icocal.calibration import fit
from icocal.calibration.models import FloatArray
from icocal.calibration.temperature import DATASHEET_BIAS_DRIFT_MS2_PER_C, calibrate_at
from icocal.calibration.temperature import fit_bias_temperature as fit_with_temperature
from icocal.geometry import Icosahedron
from icocal.hardware.sim.sensor import TrueReadings, apply_errors
from icocal.hardware.sim.truth import GroundTruth, TruthSpread, random_truth
from icocal.units import STANDARD_GRAVITY

GEOMETRY = Icosahedron()
HOLD_S, TURN_S, FIRST_FACE_S = 3.0, 1.5, 20.0
RATE_HZ = 500.0
FRESH = 2000


@dataclass(frozen=True)
class Scenario:
    name: str
    rise_c: float
    tau_s: float
    order: str  # "walk": to an unvisited neighbour (the virtual operator's random order)


SCENARIOS = (
    Scenario("flat", 0.0, 300.0, "walk"),
    Scenario("sim default 3 C/300 s", 3.0, 300.0, "walk"),
    Scenario("warm-up 8 C/150 s", 8.0, 150.0, "walk"),
    Scenario("warm-up 15 C/150 s", 15.0, 150.0, "walk"),
    Scenario("warm-up 15 C/150 s, 1..20", 15.0, 150.0, "numbered"),
)


def _order(rng: np.random.Generator, order: str) -> list[int]:
    if order == "numbered":
        return list(range(1, 21))
    walk = [int(rng.integers(1, 21))]
    while len(walk) < 20:
        fresh = [f for f in GEOMETRY.neighbours(walk[-1]) if f not in walk]
        pool = fresh or [f for f in range(1, 21) if f not in walk]
        walk.append(int(rng.choice(pool)))
    return walk


def _raw(
    truth: GroundTruth, force: FloatArray, temps: FloatArray, noise: FloatArray | None
) -> FloatArray:
    """Raw accelerometer readings of specific forces `force` at `temps`: the simulator's law."""
    zeros = np.zeros_like(force)
    accel, _, _ = apply_errors(
        truth,
        TrueReadings(force, zeros, zeros),
        temps,
        noise,
        (np.asarray(np.linalg.inv(truth.accel_K), np.float64), np.eye(3), np.eye(3)),
    )
    return accel


def _session(
    truth: GroundTruth, rng: np.random.Generator, order: str
) -> tuple[FloatArray, FloatArray]:
    """The 20 face means of one session and their mean temperatures."""
    faces = _order(rng, order)
    normals = GEOMETRY.normals[np.array(faces) - 1]
    # Gravity in the sensor frame with the fixture on each face (its sign is immaterial
    # to a magnitude fit).
    force = STANDARD_GRAVITY * normals @ truth.mounting
    starts = FIRST_FACE_S + (HOLD_S + TURN_S) * np.arange(20)
    hold = np.linspace(0.0, HOLD_S, 31)
    temps = truth.temperature((starts[:, None] + hold[None, :]).ravel()).reshape(20, -1).mean(1)
    n = HOLD_S * RATE_HZ
    noise = np.zeros((20, 9))
    noise[:, :3] = rng.normal(size=(20, 3)) / np.sqrt(n)
    return _raw(truth, force, temps, noise), temps


def _score(calibrated: FloatArray) -> tuple[float, float]:
    err = np.abs(np.linalg.norm(calibrated, axis=1) / STANDARD_GRAVITY - 1.0) * 100.0
    return float(np.sqrt(np.mean(err**2))), float(err.max())


def run(scenario: Scenario, trials: int, seed: int) -> dict[str, float]:
    rng = np.random.default_rng(seed)
    spread = TruthSpread(
        mounting="random",
        temp_rise_c=scenario.rise_c,
        temp_tau_s=scenario.tau_s,
        accel_b_per_c=DATASHEET_BIAS_DRIFT_MS2_PER_C,
    )
    rows: dict[str, list[float]] = {
        k: [] for k in ("span", "obs", "z2", "se", "bi", "bm", "wi", "wm")
    }
    for trial in range(trials):
        truth = random_truth(f"bench/{trial}", rng, spread)
        means, temps = _session(truth, rng, scenario.order)
        weights = np.ones(20)
        paper = fit(means, sensor="accel", reference=STANDARD_GRAVITY, model="full")
        found = fit_with_temperature(
            means,
            temps,
            reference=STANDARD_GRAVITY,
            model="full",
            method="robust",
            kappa=2.0,
            sample_weights=weights,
        )
        u = rng.normal(size=(FRESH, 3))
        u /= np.linalg.norm(u, axis=1)[:, None]
        at = rng.uniform(temps.min(), temps.max(), FRESH)
        raw = _raw(truth, STANDARD_GRAVITY * u, at, None)
        base_rms, base_max = _score(paper.model.apply(raw))
        with_rms, with_max = _score(calibrate_at(found.result.model, found.temperature, raw, at))
        t = found.temperature
        rows["span"].append(t.max_c - t.min_c)
        rows["obs"].append(float(t.observable))
        if t.coefficient is not None and t.standard_error is not None:
            z = (t.coefficient - truth.accel_b_per_c) / t.standard_error
            rows["z2"].extend((z * z).tolist())
            rows["se"].append(float(np.median(t.standard_error)))
        rows["bi"].append(base_rms)
        rows["bm"].append(base_max)
        rows["wi"].append(with_rms)
        rows["wm"].append(with_max)
    med = {k: float(np.median(v)) if v else float("nan") for k, v in rows.items()}
    return {
        "span": med["span"],
        "observable": float(np.mean(rows["obs"])),
        "z_rms": float(np.sqrt(np.mean(rows["z2"]))) if rows["z2"] else float("nan"),
        "se_mg": med["se"] / STANDARD_GRAVITY * 1e3,
        "base_rms": med["bi"],
        "base_max": float(np.max(rows["bm"])),
        "with_rms": med["wi"],
        "with_max": float(np.max(rows["wm"])),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=40)
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args(argv)
    print(f"# temperature benchmark, {dt.datetime.now(dt.UTC):%Y-%m-%d %H:%M} UTC")
    print(f"# {describe()}")
    print(f"# {args.trials} chips per scenario, seed {args.seed}; drift 1-sigma 1.5 mg/degC")
    print("# |g| error in % of g over each session's warm-up (median over chips; max: worst)")
    header = (
        f"{'scenario':28} {'span C':>6} {'obs':>5} {'z rms':>6} {'se mg/C':>7} "
        f"{'paper rms':>9} {'with-c rms':>10} {'ratio':>6} {'paper max':>9} {'with-c max':>10}"
    )
    print(header)
    print("-" * len(header))
    for i, scenario in enumerate(SCENARIOS):
        r = run(scenario, args.trials, args.seed + i)
        ratio = r["base_rms"] / r["with_rms"] if r["with_rms"] > 0 else float("nan")
        print(
            f"{scenario.name:28} {r['span']:6.2f} {r['observable']:5.0%} {r['z_rms']:6.2f} "
            f"{r['se_mg']:7.3f} {r['base_rms']:9.4f} {r['with_rms']:10.4f} {ratio:6.1f} "
            f"{r['base_max']:9.4f} {r['with_max']:10.4f}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
