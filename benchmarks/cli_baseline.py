"""The baseline of benchmarks/cli_benchmark.py: a CSV fit as one would script it with scipy.

Run: python benchmarks/cli_baseline.py INPUT.csv REFERENCE   (one JSON object on stdout)

np.loadtxt; then scipy.optimize.least_squares (trf, loss cauchy, analytic Jacobian,
x_scale="jac", f_scale = 2 x 1.4826 MAD of the starting residuals) on the normalised
residuals 1 - |K (x + b)|^2 of the diagonal model, as benchmarks/fit_benchmark.py's
scipy_fit, from an algebraic ellipsoid start; then json.dumps. It imports nothing
of icocal, so its time is what such a script costs on its own.
"""

import json
import sys

import numpy as np
from scipy.optimize import least_squares


def main() -> None:
    path, reference = sys.argv[1], float(sys.argv[2])
    raw = np.loadtxt(path, delimiter=",", skiprows=1)
    centre = np.median(raw, axis=0)
    x = (raw - centre) / reference

    # Algebraic start: sum_i a_i x_i^2 + d_i x_i = 1 by linear least squares, then
    # completing the square gives b_i = d_i / (2 a_i) and s_i = sqrt(a_i / g),
    # g = 1 + sum_i d_i^2 / (4 a_i).
    coef = np.linalg.lstsq(np.hstack([x * x, x]), np.ones(len(x)), rcond=None)[0]
    a, d = coef[:3], coef[3:]
    g = 1.0 + float(np.sum(d * d / (4.0 * a)))
    start = np.concatenate([np.sqrt(a / g), d / (2.0 * a)])

    def residual(t: np.ndarray) -> np.ndarray:
        u = x + t[3:]
        return 1.0 - np.sum((t[:3] * u) ** 2, axis=1)

    def jac(t: np.ndarray) -> np.ndarray:
        s, u = t[:3], x + t[3:]
        return -np.hstack([2.0 * s * u * u, 2.0 * s * s * u])

    r0 = residual(start)
    f_scale = 2.0 * 1.4826 * float(np.median(np.abs(r0 - np.median(r0))))
    out = least_squares(
        residual, start, jac=jac, method="trf", loss="cauchy", f_scale=f_scale, x_scale="jac"
    )
    scale = np.diag(np.abs(out.x[:3]))
    bias = reference * out.x[3:] - centre  # calibrated = K (raw + bias), as icocal fit
    print(json.dumps({"scale": scale.tolist(), "bias": bias.tolist(), "nfev": int(out.nfev)}))


if __name__ == "__main__":
    main()
