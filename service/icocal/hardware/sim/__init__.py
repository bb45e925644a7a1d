"""The simulated bench: a peer of the real I2C bus, not a mock.

Register-level MPU-9255 + AK8963 chips behind `SimulatedBus` objects, an
icosahedron fixture moved by a scripted operator, per-device ground truth in
the fit's convention (calibrated = K (raw + b)), injectable faults, and clocks
that run in real time, faster, or only when stepped.
"""

from icocal.hardware.sim.bench import DEFAULT_FIELD_UT, DeliveredTruth, SimBench, SimDeviceRef
from icocal.hardware.sim.bus import SimMux, SimulatedBus
from icocal.hardware.sim.chip import SimMpu9255
from icocal.hardware.sim.clock import RealTimeClock, SimClock, SteppedClock
from icocal.hardware.sim.faults import Faults
from icocal.hardware.sim.operator import Operator, Script, ScriptHold
from icocal.hardware.sim.perturbations import Perturbations
from icocal.hardware.sim.truth import GroundTruth, TruthSpread

__all__ = [
    "DEFAULT_FIELD_UT",
    "DeliveredTruth",
    "Faults",
    "GroundTruth",
    "Operator",
    "Perturbations",
    "RealTimeClock",
    "Script",
    "ScriptHold",
    "SimBench",
    "SimClock",
    "SimDeviceRef",
    "SimMpu9255",
    "SimMux",
    "SimulatedBus",
    "SteppedClock",
    "TruthSpread",
]
