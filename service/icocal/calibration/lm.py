"""Levenberg-Marquardt with Marquardt's diagonal damping (Peng et al. 2022, eq. 19-20, 36).

The solver sees the data only through two callables, so the same loop runs on
the moment sums (O(1) per iteration) or on the direct chunked accumulation.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from icocal.calibration.models import FloatArray
from icocal.calibration.normal_equations import NormalEquations

LAMBDA_START = 1e-3
LAMBDA_DOWN = 0.1
LAMBDA_UP = 10.0
LAMBDA_MAX = 1e12
LAMBDA_MIN = 1e-12


@dataclass(frozen=True)
class LmOutcome:
    theta: FloatArray
    normal: NormalEquations  # at theta
    iterations: int
    converged: bool


def levenberg_marquardt(
    theta0: FloatArray,
    evaluate: Callable[[FloatArray], NormalEquations],
    cost: Callable[[FloatArray], float],
    *,
    max_iterations: int = 100,
    xtol: float = 1e-10,
    ftol: float = 1e-14,
) -> LmOutcome:
    """Minimise the cost from theta0; stops on a tiny step, a tiny relative cost gain,
    or when no damping makes progress (a minimum within rounding)."""
    theta = np.array(theta0, dtype=np.float64)
    normal = evaluate(theta)
    lam = LAMBDA_START
    for iteration in range(1, max_iterations + 1):
        gamma, phi, current = normal.gamma, normal.phi, normal.cost
        diag = np.diag(gamma).copy()
        diag[diag <= 0.0] = 1e-300
        while True:
            try:
                step = np.linalg.solve(gamma + lam * np.diag(diag), phi)
            except np.linalg.LinAlgError:
                step = None
            if step is not None and np.all(np.isfinite(step)):
                trial = theta + step
                trial_cost = cost(trial)
                if np.isfinite(trial_cost) and trial_cost <= current:
                    break
            lam *= LAMBDA_UP
            if lam > LAMBDA_MAX:
                # No descent direction left at machine precision: a minimum.
                return LmOutcome(theta, normal, iteration, True)
        lam = max(lam * LAMBDA_DOWN, LAMBDA_MIN)
        theta = trial
        small_step = float(np.linalg.norm(step)) <= xtol * (float(np.linalg.norm(theta)) + xtol)
        small_gain = current - trial_cost <= ftol * max(current, 1e-300)
        normal = evaluate(theta)
        if small_step or small_gain:
            return LmOutcome(theta, normal, iteration, True)
    return LmOutcome(theta, normal, max_iterations, False)
