"""Typed calibration errors, each with a machine-readable ``code``."""

from __future__ import annotations

from icocal.errors import IcocalError


class CalibrationError(IcocalError):
    """A fit that cannot produce a trustworthy result. ``code`` is stable for machines."""

    code: str = "calibration_error"

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message

    def __str__(self) -> str:
        return self.message


class TooFewPointsError(CalibrationError):
    code = "too_few_points"


class NonFiniteInputError(CalibrationError):
    code = "non_finite_input"


class InsufficientPoseDiversityError(CalibrationError):
    code = "insufficient_pose_diversity"


class NoConvergenceError(CalibrationError):
    code = "no_convergence"


class InvalidArgumentError(CalibrationError):
    code = "invalid_argument"


class ReferenceUnavailableError(CalibrationError):
    code = "reference_unavailable"
