"""Compiled Levenberg-Marquardt on the moment sums (the reference: calibration.lm).

Same damping, acceptance and stopping rules and the same constants (imported
from the reference, so the two cannot drift apart); the data enter only
through G, so an iteration costs O(1) whatever the sample count.
"""

from __future__ import annotations

import math

import numpy as np

from icocal.calibration.compiled.algebra import moments_cost, moments_normal_equations, solve
from icocal.calibration.compiled.jit import kernel
from icocal.calibration.lm import (
    FTOL,
    LAMBDA_DOWN,
    LAMBDA_MAX,
    LAMBDA_MIN,
    LAMBDA_START,
    LAMBDA_UP,
    PREDICTED_GAIN_FLOOR,
    XTOL,
)
from icocal.calibration.models import FloatArray

# (theta, Gamma, Phi, cost at theta, iterations, converged)
Outcome = tuple[FloatArray, FloatArray, FloatArray, float, int, bool]


@kernel
def levenberg_marquardt(
    G: FloatArray,
    theta0: FloatArray,
    kind: int,
    max_iterations: int,
    gamma: FloatArray,
    phi: FloatArray,
    current: float,
) -> Outcome:
    """Minimise sum w (1 - |K (x + b)|^2)^2 with moment sums G from theta0.

    (gamma, phi, current): the normal equations at theta0 (the caller has them
    or gets them from moments_normal_equations). The returned Gamma/Phi/cost
    always belong to the returned theta under G."""
    theta = theta0.copy()
    n = theta.shape[0]
    if max_iterations == 0:
        return theta, gamma, phi, current, 0, False
    lam = LAMBDA_START
    trial = theta
    trial_cost = current
    step = np.zeros(n)
    for iteration in range(1, max_iterations + 1):
        diag = np.maximum(np.diag(gamma).copy(), 1e-300)
        while True:
            damped = gamma.copy()
            for i in range(n):
                damped[i, i] += lam * diag[i]
            step, ok = solve(damped, phi)
            if ok and np.isfinite(step).all():
                # Gain the local quadratic model predicts: L - L(theta + step).
                predicted = 0.0
                for i in range(n):
                    row = 0.0
                    for j in range(n):
                        row += gamma[i, j] * step[j]
                    predicted += step[i] * (2.0 * phi[i] - row)
                if predicted <= PREDICTED_GAIN_FLOOR * current:
                    return theta, gamma, phi, current, iteration, True
                trial = theta + step
                trial_cost = moments_cost(G, trial, kind)
                if math.isfinite(trial_cost) and trial_cost <= current:
                    break
            lam *= LAMBDA_UP
            if lam > LAMBDA_MAX:
                return theta, gamma, phi, current, iteration, True
        lam = max(lam * LAMBDA_DOWN, LAMBDA_MIN)
        theta = trial
        small_step = math.sqrt(float(step @ step)) <= XTOL * (
            math.sqrt(float(theta @ theta)) + XTOL
        )
        small_gain = current - trial_cost <= FTOL * max(current, 1e-300)
        gamma, phi, current = moments_normal_equations(G, theta, kind)
        if small_step or small_gain:
            return theta, gamma, phi, current, iteration, True
    return theta, gamma, phi, current, max_iterations, False


@kernel
def start_and_run(G: FloatArray, theta0: FloatArray, kind: int, max_iterations: int) -> Outcome:
    """levenberg_marquardt with the normal equations at theta0 evaluated here."""
    gamma, phi, current = moments_normal_equations(G, theta0, kind)
    return levenberg_marquardt(G, theta0, kind, max_iterations, gamma, phi, current)
