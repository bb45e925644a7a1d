"""The timetable of the hand-held magnetometer dance: a spherical spiral of the field.

The dance turns the fixture so that the Earth's field, seen from the fixture,
sweeps the whole sphere once, the way an operator tumbles a magnetometer while
watching a coverage plot (e.g. PJRC MotionCal). With f the unit field (world)
and e a unit vector perpendicular to it, the dance rotation is

    D(t) = Rot(f, chi) Rot(e, sigma) Rot(f, -phi),    fixture -> world = D R0,

so the field in the fixture's start frame, D^T f = Rot(f, phi) Rot(e, -sigma) f,
sits at polar angle sigma from f and azimuth phi. All three angles are functions
of one path parameter p:

* spiral, 0 <= p <= P: sigma = pi p / P, phi = 2 pi p (P whole turns, spaced
  pi / P apart on the sphere, from f to -f);
* return, P < p <= 2P: sigma goes on from pi to 2 pi with phi fixed, straight
  through -f and back up to f along one meridian.

chi' = phi' cos(sigma) keeps the angular velocity perpendicular to f: no turn
is wasted spinning about the field, so the field moves over the sphere exactly
as fast as the fixture turns. It integrates to chi = 2 P sin(sigma), which is
0 at the end, and phi ends at 2 pi P, so D(end) = identity: the dance
ends in the pose it started from.

The speed along the path is capped near the poles (where the spiral turns
tightly, a hand would have to wobble fast) and ramps from and to rest with a
minimum-jerk profile; the time map p(t) is tabulated once and read through a
cubic Hermite interpolant, so p, p' (and hence the angular velocity) are
continuous, and p'' is piecewise linear.

A dance too short for one spiral turn under the rate limit rocks the fixture
about e instead, out to at most half a turn and back.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

RAMP_S = 0.5  # start and stop take half a second each: a hand, not a motor
POLE_WOBBLE_RAD_S = 3.0 * math.pi  # near a pole the path direction turns <= 1.5 rev/s
POLE_FLOOR_RAD = 0.05  # speed at a pole itself, as a distance: a slow drift through it
MAX_TURNS = 18  # 10 degrees between turns: finer adds nothing at HEALPix nside 4 (~15 deg)
_TABLE_POINTS = 4001  # knots of the time map: over 100 per spiral turn at MAX_TURNS


@dataclass(frozen=True, slots=True)
class DanceAngles:
    """sigma, phi, chi and their first and second time derivatives, each (3, N)."""

    value: FloatArray
    rate: FloatArray
    accel: FloatArray


def _pole_speed_factor(sigma: FloatArray, spiral: NDArray[np.bool_], knee: float) -> FloatArray:
    """Relative speed (<= 1) allowed at polar angle sigma: slow where the spiral is tight."""
    to_far_pole = np.abs(math.pi - sigma)
    to_near_pole = np.where(spiral, np.minimum(sigma, to_far_pole), to_far_pole)
    out: FloatArray = np.minimum(1.0, (to_near_pole + POLE_FLOOR_RAD) / knee)
    return out


def _ramp_integral(s: FloatArray) -> FloatArray:
    """Integral from 0 to s of the minimum-jerk profile s^3 (10 - 15 s + 6 s^2)."""
    out: FloatArray = s**4 * (2.5 - 3.0 * s + s**2)
    return out


@dataclass(frozen=True, slots=True)
class DancePlan:
    """One dance of `duration` s; `turns` = 0 means the short rocking fallback."""

    duration: float
    turns: int
    peak_rate: float  # rad/s, the largest |omega| the plan reaches (the cruise speed)
    rock_amplitude: float  # rad, rocking fallback only
    # Time map (spiral only): p as a function of the unit-speed time u, at knots.
    knot_u: FloatArray
    knot_p: FloatArray
    knot_dp: FloatArray  # dp/du at the knots
    ramp_gain: float  # u = ramp_gain * (integral of the ramp profile r(t))

    @classmethod
    def create(cls, duration: float, max_rate: float) -> DancePlan:
        """The finest spiral that fits `duration` with |omega| <= max_rate (rad/s)."""
        if not (duration > 0 and math.isfinite(duration)):
            raise ValueError(f"dance duration must be a finite number > 0, got {duration}")
        if not max_rate > 0:
            raise ValueError(f"dance max_rate must be > 0 rad/s, got {max_rate}")
        empty = np.zeros(0)
        cruise = duration - RAMP_S  # the two ramps cost half their length each
        best: DancePlan | None = None
        # the two ramps must fit; then more turns for as long as the rate limit allows
        for turns in range(1, MAX_TURNS + 1 if duration >= 2.0 * RAMP_S else 1):
            u, p, dp = _time_map(turns, max_rate)
            gain = float(u[-1]) / cruise
            if gain > max_rate:
                break
            best = cls(duration, turns, gain, 0.0, u, p, dp, gain)
        if best is not None:
            return best
        # Rocking: sigma = A (1 - cos(2 pi t / T)) / 2, peak rate A pi / T.
        amplitude = min(math.pi, max_rate * duration / math.pi)
        return cls(duration, 0, amplitude * math.pi / duration, amplitude, empty, empty, empty, 0)

    def angles(self, tau: FloatArray) -> DanceAngles:
        """Angles at times tau (s from the dance's start, clipped to the dance)."""
        tau = np.clip(tau, 0.0, self.duration)
        n = tau.shape[0]
        zero = np.zeros(n)
        if self.turns == 0:
            w = 2.0 * math.pi / self.duration
            a = 0.5 * self.rock_amplitude
            sig = a * (1.0 - np.cos(w * tau))
            sig_d = a * w * np.sin(w * tau)
            sig_dd = a * w * w * np.cos(w * tau)
            stack = np.stack
            return DanceAngles(
                stack([sig, zero, zero]), stack([sig_d, zero, zero]), stack([sig_dd, zero, zero])
            )
        u, du, ddu = self._ramped_clock(tau)
        p, dp_du, ddp_du = self._p_of_u(u)
        p_t = dp_du * du
        p_tt = ddp_du * du * du + dp_du * ddu
        turns = float(self.turns)
        k = math.pi / turns  # sigma per unit p
        spiral = p <= turns
        sig = k * p
        phi = 2.0 * math.pi * np.minimum(p, turns)
        dphi = np.where(spiral, 2.0 * math.pi, 0.0)
        # chi = (2 pi / k) sin(sigma) on the spiral: chi' = phi' cos(sigma) exactly.
        chi = np.where(spiral, (2.0 * math.pi / k) * np.sin(sig), 0.0)
        dchi = dphi * np.cos(sig)  # d chi / dp
        ddchi = np.where(spiral, -2.0 * math.pi * k * np.sin(sig), 0.0)  # d2 chi / dp2
        value = np.stack([sig, phi, chi])
        rate = np.stack([k * p_t, dphi * p_t, dchi * p_t])
        accel = np.stack([k * p_tt, dphi * p_tt, dchi * p_tt + ddchi * p_t * p_t])
        return DanceAngles(value, rate, accel)

    def _ramped_clock(self, tau: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """u(tau) with u' = gain r(tau): r rises 0 -> 1 over RAMP_S and falls at the end."""
        T, r = self.duration, RAMP_S
        g = self.ramp_gain
        s_in = np.clip(tau / r, 0.0, 1.0)
        s_out = np.clip((T - tau) / r, 0.0, 1.0)
        prof_in = s_in**3 * (10.0 - 15.0 * s_in + 6.0 * s_in**2)
        prof_out = s_out**3 * (10.0 - 15.0 * s_out + 6.0 * s_out**2)
        slope_in = 30.0 * s_in**2 * (1.0 - s_in) ** 2 / r
        slope_out = 30.0 * s_out**2 * (1.0 - s_out) ** 2 / r
        # integral of r: the ramp-in's area plus the cruise so far; in the ramp-out,
        # the full run (T - r) less the part of the ramp-out still to come
        area = np.where(
            tau > T - r,
            T - r - r * _ramp_integral(s_out),
            r * _ramp_integral(s_in) + np.clip(tau - r, 0.0, None),
        )
        rate = np.where(tau > T - r, prof_out, prof_in)
        slope = np.where(tau > T - r, -slope_out, slope_in)
        return g * area, g * rate, g * slope

    def _p_of_u(self, u: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Cubic Hermite interpolant of p(u) with its first and second derivative."""
        ku, kp, kd = self.knot_u, self.knot_p, self.knot_dp
        u = np.clip(u, ku[0], ku[-1])
        i = np.clip(np.searchsorted(ku, u, side="right") - 1, 0, ku.shape[0] - 2)
        h = ku[i + 1] - ku[i]
        s = (u - ku[i]) / h
        p0, p1, m0, m1 = kp[i], kp[i + 1], kd[i] * h, kd[i + 1] * h
        h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
        h01, h11 = -2 * s**3 + 3 * s**2, s**3 - s**2
        p = h00 * p0 + h10 * m0 + h01 * p1 + h11 * m1
        d1 = (
            (6 * s**2 - 6 * s) * p0
            + (3 * s**2 - 4 * s + 1) * m0
            + (-6 * s**2 + 6 * s) * p1
            + (3 * s**2 - 2 * s) * m1
        ) / h
        d2 = ((12 * s - 6) * p0 + (6 * s - 4) * m0 + (-12 * s + 6) * p1 + (6 * s - 2) * m1) / (
            h * h
        )
        return p, d1, d2


def _time_map(turns: int, max_rate: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Knots (u, p, dp/du) of the path at unit cruise speed, slowed near the poles.

    u is the time the path takes at a cruise speed of 1 rad/s; the field moves at
    speed g(p) |dX/dp| per unit u, where |dX/dp| is the path length per unit p.
    """
    p = np.linspace(0.0, 2.0 * turns, _TABLE_POINTS)
    k = math.pi / turns
    sigma = k * p
    spiral = p <= turns
    path_rate = np.where(spiral, np.hypot(k, 2.0 * math.pi * np.sin(sigma)), k)
    knee = max_rate / POLE_WOBBLE_RAD_S  # a circle of this radius at full speed: the limit
    factor = _pole_speed_factor(sigma, spiral, knee)
    du_dp = path_rate / factor
    u = np.concatenate([[0.0], np.cumsum(0.5 * (du_dp[1:] + du_dp[:-1]) * np.diff(p))])
    return u, p, 1.0 / du_dp
