"""Simulation mode only: the simulated devices' ground truth and the fixture's pose."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from fastapi import APIRouter
from scipy.linalg import sqrtm

from icocal.api.auth import ReaderDep
from icocal.api.deps import BenchDep
from icocal.api.problems import NotFoundError, problem_responses
from icocal.api.schemas import FixtureOut, SensorTruth, SimulatedDeviceTruth, WarmupTruth
from icocal.daemon.bench import HardwareBench

if TYPE_CHECKING:  # the routes never load the simulator: the bench brings it
    from icocal.daemon.bench import SimulatedBench

router = APIRouter(tags=["simulation"])


def _sim(bench: HardwareBench) -> SimulatedBench:
    if bench.sim is None:
        raise NotFoundError("This daemon runs on real hardware; there is no simulated truth.")
    return bench.sim


def observable_k(k: np.ndarray) -> np.ndarray:
    """The symmetric K a norm-based fit can recover: sqrt(K^T K).

    |K x| = |Q S x| = |S x| for the polar decomposition K = Q S, so a rotation
    left of K is invisible to any fit of |K (raw + b)| = reference.
    """
    return np.real(sqrtm(k.T @ k))


@router.get("/simulation/devices", responses=problem_responses(401, 403, 404, 503))
async def simulated_truth(_: ReaderDep, bench: BenchDep) -> list[SimulatedDeviceTruth]:
    sim = _sim(bench)
    out = []
    field = float(np.linalg.norm(sim.field_world_ut))
    for dev in sorted(sim.device_ids):
        t = sim.truth(dev)
        out.append(
            SimulatedDeviceTruth(
                device_id=dev,
                accel=SensorTruth(K=observable_k(t.accel_K).tolist(), b=t.accel_b.tolist()),
                accel_b_per_c=t.accel_b_per_c.tolist(),
                warmup=WarmupTruth(
                    start_c=t.temp_start_c, rise_c=t.temp_rise_c, tau_s=t.temp_tau_s
                ),
                mag=SensorTruth(K=observable_k(t.mag_K).tolist(), b=t.mag_b.tolist()),
                gyro=SensorTruth(K=t.gyro_K_observable().tolist(), b=t.gyro_b.tolist()),
                gyro_bias=t.gyro_bias.tolist(),
                mounting=t.mounting.tolist(),
                gravity_ms2=float(sim.gravity_ms2),
                field_ut=field,
            )
        )
    return out


@router.get("/simulation/fixture", responses=problem_responses(401, 403, 404, 503))
async def simulated_fixture(_: ReaderDep, bench: BenchDep) -> FixtureOut:
    sim = _sim(bench)
    return FixtureOut(
        face=sim.operator.face(), operator_done=sim.operator.done, sim_time_s=sim.clock.now()
    )
