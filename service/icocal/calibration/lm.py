"""Levenberg-Marquardt with Marquardt's diagonal damping (Peng et al. 2022, eq. 19-20, 36).

The solver sees the data only through two callables, so the same loop runs on
the moment sums (O(1) per iteration) or on the direct chunked accumulation.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from functools import lru_cache

import numpy as np

from icocal.calibration import small_linalg
from icocal.calibration.models import FloatArray
from icocal.calibration.normal_equations import NormalEquations

LAMBDA_START = 1e-3
LAMBDA_DOWN = 0.1
LAMBDA_UP = 10.0
LAMBDA_MAX = 1e12
LAMBDA_MIN = 1e-12
# Relative gain below which a step is not worth trying (the cost is then at its
# minimum to about 8 significant digits of the parameters; rounding noise in
# the cost is about 1e-16 relative). Without it a converged fit spent up to 15
# rejected trials raising lambda to LAMBDA_MAX before stopping.
PREDICTED_GAIN_FLOOR = 1e-15
# Stop on a step below XTOL relative to theta or a relative cost gain below FTOL.
XTOL = 1e-10
FTOL = 1e-14


@lru_cache(maxsize=4)
def _identity(n: int) -> FloatArray:
    """A read-only n x n identity (np.diagflat's wrapper cost 4x a 6 x 6 product)."""
    eye = np.eye(n)
    eye.setflags(write=False)
    return eye


class LmOutcome:
    """LM's result: theta, the normal equations there, iterations used, convergence.

    normal is evaluated on first use when LM stopped at its iteration limit: the
    outer loop's capped one-step fits discard it (the next fit has new weights)."""

    __slots__ = ("_evaluate", "_normal", "converged", "iterations", "theta")

    def __init__(
        self,
        theta: FloatArray,
        normal: NormalEquations | None,
        iterations: int,
        converged: bool,
        evaluate: Callable[[FloatArray], NormalEquations] | None = None,
    ) -> None:
        self.theta = theta
        self.iterations = iterations
        self.converged = converged
        self._normal = normal
        self._evaluate = evaluate

    @property
    def normal(self) -> NormalEquations:  # at theta
        if self._normal is None:
            assert self._evaluate is not None
            self._normal = self._evaluate(self.theta)
        return self._normal


def levenberg_marquardt(
    theta0: FloatArray,
    evaluate: Callable[[FloatArray], NormalEquations],
    cost: Callable[[FloatArray], float],
    *,
    max_iterations: int = 100,
    xtol: float = XTOL,
    ftol: float = FTOL,
    initial: NormalEquations | None = None,
) -> LmOutcome:
    """Minimise the cost from theta0; stops on a tiny step, a tiny relative cost gain,
    or when no damping makes progress (a minimum within rounding).

    initial: the normal equations at theta0 if the caller has them already.
    An outcome with converged=False just ran out of iterations; it is still
    the best point found and may be refined by another call."""
    # theta0 itself, not a copy (no step writes into a theta; each is a new array): the
    # cost's cache of its last point is keyed on the array, so an outer iteration that
    # resumes from the last fit's point finds a, G a and the cost computed already.
    theta = np.asarray(theta0, dtype=np.float64)
    normal = evaluate(theta) if initial is None else initial
    lam = LAMBDA_START
    for iteration in range(1, max_iterations + 1):
        gamma, phi, current = normal.gamma, normal.phi, normal.cost
        # diag(Gamma) as a matrix once per iteration: each damping trial is then one
        # sum (the zeros off the diagonal add nothing, so the entries round as before).
        diag = _identity(gamma.shape[0]) * np.maximum(gamma.diagonal(), 1e-300)
        while True:
            damped = gamma + lam * diag
            try:
                step = small_linalg.solve(damped, phi)
            except np.linalg.LinAlgError:
                step = None
            # |step|^2 is finite exactly when every entry is (short of overflow
            # beyond 1e154, a step no cost survives), and the stop test needs it.
            step_squared = float(step @ step) if step is not None else math.nan
            if step is not None and math.isfinite(step_squared):
                # Gain the local quadratic model predicts: L - L(theta + step).
                predicted = float(step @ (2.0 * phi - gamma @ step))
                if predicted <= PREDICTED_GAIN_FLOOR * current:
                    # Not even the model expects progress: a minimum within rounding.
                    return LmOutcome(theta, normal, iteration, True)
                trial = theta + step
                trial_cost = cost(trial)
                if math.isfinite(trial_cost) and trial_cost <= current:
                    break
            lam *= LAMBDA_UP
            if lam > LAMBDA_MAX:
                # No descent direction left at machine precision: a minimum.
                return LmOutcome(theta, normal, iteration, True)
        lam = max(lam * LAMBDA_DOWN, LAMBDA_MIN)
        theta = trial
        small_step = math.sqrt(step_squared) <= xtol * (math.sqrt(float(theta @ theta)) + xtol)
        small_gain = current - trial_cost <= ftol * max(current, 1e-300)
        if small_step or small_gain:
            return LmOutcome(theta, evaluate(theta), iteration, True)
        if iteration == max_iterations:
            break
        normal = evaluate(theta)
    else:
        return LmOutcome(theta, normal, max_iterations, False)  # max_iterations == 0
    return LmOutcome(theta, None, max_iterations, False, evaluate)
