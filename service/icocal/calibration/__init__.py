"""The calibration core: sensor models, LM, the paper's IWLMA and a robust default.

Pure numpy/scipy: no I/O, no global state. Start with :func:`fit`.
"""

from icocal.calibration.errors import (
    CalibrationError,
    InsufficientPoseDiversityError,
    InvalidArgumentError,
    NoConvergenceError,
    NonFiniteInputError,
    ReferenceUnavailableError,
    TooFewPointsError,
)
from icocal.calibration.fit import FitResult, OuterIteration, fit
from icocal.calibration.models import PARAMETER_NAMES, SensorModel
from icocal.calibration.quality import QualityReport
from icocal.vocabulary import (
    FIELD_SENSORS,  # the sensors fit() accepts
    METHODS,
    MODEL_KINDS,
)

__all__ = [
    "FIELD_SENSORS",
    "METHODS",
    "MODEL_KINDS",
    "PARAMETER_NAMES",
    "CalibrationError",
    "FitResult",
    "InsufficientPoseDiversityError",
    "InvalidArgumentError",
    "NoConvergenceError",
    "NonFiniteInputError",
    "OuterIteration",
    "QualityReport",
    "ReferenceUnavailableError",
    "SensorModel",
    "TooFewPointsError",
    "fit",
]
