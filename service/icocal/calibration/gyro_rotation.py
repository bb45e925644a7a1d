"""The gyroscope's scale and misalignment from the turns between captured holds.

After Tedaldi, Pretto and Menegatti (ICRA 2014): the bias comes from the still
holds; then K is the matrix whose calibrated rates, integrated over each
transition, turn the first hold's directions into the second's. Here the
directions are gravity (the calibrated accelerometer's hold means) and, where a
magnetometer is present, the field (the calibrated magnetometer's hold means):
gravity alone leaves each turn's rotation about the vertical unobserved; the
field, and the variety of turn axes over a session, supply it.

Conventions. The body orientation R (body -> world) obeys dR/dt = R [w]x with w
the body-frame rate, so over a transition R_after = R_before D with
D = prod_k exp([w_k dt]x) in time order (each step an exact exponential map,
rates held constant over their sample period), and a world-fixed direction
reads v_after = D^T v_before in the body frame. Calibrated rates are
w = K (raw + b) with b from the holds. K is found in the accelerometer's
calibrated frame (the frame of its fitted symmetric K); the magnetometer's
calibrated frame may be turned slightly from it (its own fit fixes no
rotation), so a small rotation vector `mag_alignment` is fitted alongside.
Time is the samples' own (the chip's sample clock): a clock running fast by
a factor scales K down by it, which is the K that integrates correctly on
the same chip.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares

FloatArray = NDArray[np.float64]

K_NAMES = ("k_xx", "k_xy", "k_xz", "k_yx", "k_yy", "k_yz", "k_zx", "k_zy", "k_zz")
# At least this many turning transitions (9 unknowns of K, 2-3 equations each,
# with a margin for the axes they leave unobserved); imu_tk refuses below 12
# static intervals, i.e. 11 transitions.
MIN_TRANSITIONS = 11
# A transition that turns less than this carries next to no scale information.
TURN_MIN_DEG = 10.0
# The median turn must be at least this: adjacent icosahedron faces are 41.8 deg apart.
MEDIAN_TURN_MIN_DEG = 20.0
# Turn axes must span 3-D: smallest over largest eigenvalue of sum(theta^2 a a^T).
AXIS_SPREAD_MIN = 0.05
# A rate within this fraction of full scale counts as saturated (the int16 limit).
SATURATION_FRACTION = 0.995
# More saturated transitions than this fraction: the operator turns too fast.
SATURATED_MAX_FRACTION = 0.25
# RMS gravity misfit after the fit (rad): 0.3 deg; still holds give ~1e-4 rad.
GRAVITY_MISFIT_MAX_RAD = math.radians(0.3)
# |K - I| beyond this (any element): MPU-9255 product specification rev 1.0, 3.1:
# sensitivity scale factor tolerance +-3 %, cross-axis sensitivity +-2 %; thrice that.
K_DEVIATION_MAX = 0.1
# Direction uncertainty floors (rad): quantisation and hold-edge effects.
GRAVITY_SE_FLOOR_RAD = 5e-5
FIELD_SE_FLOOR_RAD = 5e-4


@dataclass(frozen=True, slots=True)
class Turn:
    """One transition as the fit needs it: raw rates and the holds' calibrated directions.

    gravity_*: calibrated accelerometer means (accelerometer's calibrated frame);
    field_*: calibrated magnetometer means (its calibrated frame) or None;
    *_se: direction uncertainty of the pair, rad.
    """

    rates: FloatArray  # (n, 3) raw rad/s
    dt: float
    gravity_before: FloatArray
    gravity_after: FloatArray
    gravity_se: float
    field_before: FloatArray | None = None
    field_after: FloatArray | None = None
    field_se: float = FIELD_SE_FLOOR_RAD


@dataclass(frozen=True)
class GyroFit:
    """calibrated = K (raw + b); the figures behind the verdict."""

    K: FloatArray
    b: FloatArray
    standard_errors: dict[str, float | None]
    mag_alignment_deg: FloatArray  # rotation vector, magnetometer -> accelerometer frame
    turns_used: int
    turns_saturated: int
    turns_rejected: int  # misfits far beyond the others' (a slipped board, a bump)
    turn_angles_deg: FloatArray  # per used turn, integrated with the fitted K
    axis_spread: float
    gravity_misfit_rms_rad: float
    field_misfit_rms_rad: float | None
    reasons: tuple[str, ...]

    @property
    def accepted(self) -> bool:
        return not self.reasons


def exp_steps(omega_dt: FloatArray) -> FloatArray:
    """(n, 3, 3) exp([v]x) for each rotation vector v (Rodrigues, exact)."""
    theta = np.linalg.norm(omega_dt, axis=1)
    small = theta < 1e-8
    safe = np.where(small, 1.0, theta)
    # sin(t)/t and (1 - cos t)/t^2, with their series where t is tiny
    a = np.where(small, 1.0 - theta**2 / 6.0, np.sin(safe) / safe)
    c = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    x, y, z = omega_dt[:, 0], omega_dt[:, 1], omega_dt[:, 2]
    k = np.zeros((omega_dt.shape[0], 3, 3))
    k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -z, y, -x
    k[:, 1, 0], k[:, 2, 0], k[:, 2, 1] = z, -y, x
    out: FloatArray = np.eye(3)[None] + a[:, None, None] * k + c[:, None, None] * (k @ k)
    return out


def ordered_product(m: FloatArray) -> FloatArray:
    """m[0] @ m[1] @ ... @ m[n-1] by pairwise halving (log2 n batched products)."""
    while m.shape[0] > 1:
        if m.shape[0] % 2:
            m = np.concatenate([m, np.eye(3)[None]])
        m = m[0::2] @ m[1::2]
    out: FloatArray = m[0] if m.shape[0] else np.eye(3)
    return out


def integrate(rates: FloatArray, dt: float) -> FloatArray:
    """D with R_after = R_before D for body rates (n, 3) held over dt each."""
    return ordered_product(exp_steps(rates * dt))


def _rotation_vector_matrix(v: FloatArray) -> FloatArray:
    out: FloatArray = exp_steps(v[None])[0]
    return out


def _angle_deg(d: FloatArray) -> float:
    return math.degrees(math.acos(min(1.0, max(-1.0, (float(np.trace(d)) - 1.0) / 2.0))))


def _axis(d: FloatArray) -> FloatArray:
    v = np.array([d[2, 1] - d[1, 2], d[0, 2] - d[2, 0], d[1, 0] - d[0, 1]])
    n = float(np.linalg.norm(v))
    return v / n if n > 0 else v


def _unit(v: FloatArray) -> FloatArray:
    out: FloatArray = v / np.linalg.norm(v)
    return out


class _Problem:
    """Residuals of all turns for x = (9 K elements row-major[, 3 mag alignment])."""

    def __init__(self, turns: list[Turn], b: FloatArray, with_field: bool) -> None:
        self.turns = turns
        self.corrected = [t.rates + b for t in turns]
        self.with_field = with_field

    def residuals(self, x: FloatArray) -> FloatArray:
        k = x[:9].reshape(3, 3)
        align = _rotation_vector_matrix(x[9:12]) if self.with_field else np.eye(3)
        out: list[FloatArray] = []
        for turn, raw in zip(self.turns, self.corrected, strict=True):
            d = integrate(raw @ k.T, turn.dt)
            g1, g2 = _unit(turn.gravity_before), _unit(turn.gravity_after)
            out.append((d.T @ g1 - g2) / turn.gravity_se)
            if self.with_field:
                if turn.field_before is None or turn.field_after is None:
                    out.append(np.zeros(3))
                    continue
                m1 = align @ _unit(turn.field_before)
                m2 = align @ _unit(turn.field_after)
                out.append((d.T @ m1 - m2) / turn.field_se)
        return np.concatenate(out)


def saturated(rates: FloatArray, full_scale_rad_s: float) -> bool:
    return bool(np.abs(rates).max(initial=0.0) >= SATURATION_FRACTION * full_scale_rad_s)


def fit_gyro(turns: list[Turn], b: FloatArray, full_scale_rad_s: float) -> GyroFit:
    """Fit K given the bias b (calibrated = K (raw + b)), and judge what it rests on."""
    usable = [t for t in turns if not saturated(t.rates, full_scale_rad_s)]
    n_sat = len(turns) - len(usable)
    angles0 = np.array([_angle_deg(integrate(t.rates + b, t.dt)) for t in usable])
    turning = [t for t, a in zip(usable, angles0, strict=True) if a >= TURN_MIN_DEG]
    with_field = sum(t.field_before is not None and t.field_after is not None for t in turning) > 0
    x0 = np.concatenate([np.eye(3).ravel(), np.zeros(3 if with_field else 0)])
    rejected = 0
    x, jac, res = x0, np.zeros((0, x0.size)), np.zeros(0)
    if len(turning) >= 3:
        x, jac, res = _solve(_Problem(turning, b, with_field), x0)
        # One pass against gross misfits (a board that slipped, a bump inside a turn):
        # a turn whose misfit is 10x the median's is left out and the fit repeated.
        per = _per_turn_misfit(res, len(turning))
        bad = per > 10.0 * max(float(np.median(per)), 1.0)
        if bad.any() and len(turning) - int(bad.sum()) >= 3:
            rejected = int(bad.sum())
            turning = [t for t, out in zip(turning, bad, strict=True) if not out]
            x, jac, res = _solve(_Problem(turning, b, with_field), x)
    k = x[:9].reshape(3, 3)
    final = [integrate((t.rates + b) @ k.T, t.dt) for t in turning]
    angles = np.array([_angle_deg(d) for d in final])
    spread = _axis_spread(final, angles)
    ses = _standard_errors(jac, res)
    g_mis, f_mis = _misfits(turning, final, x, with_field)
    reasons: list[str] = []
    if len(turning) < MIN_TRANSITIONS:
        reasons.append("too_few_rotations")
    elif float(np.median(angles)) < MEDIAN_TURN_MIN_DEG:
        reasons.append("rotations_too_small")
    elif spread < AXIS_SPREAD_MIN:
        reasons.append("rotation_axes_degenerate")
    if turns and n_sat > SATURATED_MAX_FRACTION * len(turns):
        reasons.append("transitions_saturated")
    if len(turning) >= 3 and g_mis > GRAVITY_MISFIT_MAX_RAD:
        reasons.append("residual_too_high")
    if float(np.abs(k - np.eye(3)).max()) > K_DEVIATION_MAX:
        reasons.append("scale_out_of_bounds")
    return GyroFit(
        K=k,
        b=np.asarray(b, dtype=np.float64),
        standard_errors=dict(zip(K_NAMES, ses[:9], strict=True)),
        mag_alignment_deg=np.degrees(x[9:12]) if with_field else np.zeros(3),
        turns_used=len(turning),
        turns_saturated=n_sat,
        turns_rejected=rejected,
        turn_angles_deg=angles,
        axis_spread=spread,
        gravity_misfit_rms_rad=g_mis,
        field_misfit_rms_rad=f_mis,
        reasons=tuple(reasons),
    )


def _solve(problem: _Problem, x0: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    sol = least_squares(problem.residuals, x0, method="lm", x_scale=1e-2, diff_step=1e-7)
    x: FloatArray = sol.x
    return x, np.asarray(sol.jac, dtype=np.float64), np.asarray(sol.fun, dtype=np.float64)


def _per_turn_misfit(res: FloatArray, n: int) -> FloatArray:
    per: FloatArray = np.sqrt(np.mean(res.reshape(n, -1) ** 2, axis=1))
    return per


def _standard_errors(jac: FloatArray, res: FloatArray) -> list[float | None]:
    m, p = jac.shape
    if m <= p:
        return [None] * p
    scale = float(res @ res) / (m - p)  # residuals are already in units of their sigma
    try:
        cov = np.linalg.inv(jac.T @ jac) * max(scale, 1.0)
    except np.linalg.LinAlgError:
        return [None] * p
    diag = np.diag(cov)
    return [float(math.sqrt(v)) if v >= 0 and math.isfinite(v) else None for v in diag]


def _axis_spread(final: list[FloatArray], angles: FloatArray) -> float:
    if not final:
        return 0.0
    axes = np.array([_axis(d) for d in final])
    w = np.radians(angles) ** 2
    values = np.linalg.eigvalsh((axes * w[:, None]).T @ axes)
    return float(values[0] / values[-1]) if values[-1] > 0 else 0.0


def _misfits(
    turns: list[Turn], final: list[FloatArray], x: FloatArray, with_field: bool
) -> tuple[float, float | None]:
    """RMS angle (rad) between predicted and measured directions, gravity and field."""
    if not turns:
        return math.nan, None
    align = _rotation_vector_matrix(x[9:12]) if with_field else np.eye(3)
    g = [np.linalg.norm(d.T @ _unit(t.gravity_before) - _unit(t.gravity_after))
         for t, d in zip(turns, final, strict=True)]  # fmt: skip
    f = [
        np.linalg.norm(d.T @ align @ _unit(t.field_before) - align @ _unit(t.field_after))
        for t, d in zip(turns, final, strict=True)
        if t.field_before is not None and t.field_after is not None
    ]
    g_rms = float(np.sqrt(np.mean(np.square(g))))
    f_rms = float(np.sqrt(np.mean(np.square(f)))) if f else None
    return g_rms, f_rms
