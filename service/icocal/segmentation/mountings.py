"""Finding every device's mounting during a session, from the holds all devices share.

All devices sit on one rigid fixture, so while it rests every device sees the same
gravity in its own frame, and the rotation between two devices' frames never changes.
One device is the reference (the first with a configured mounting, else the first
of the session):

- each other device's rotation into the reference's frame comes from the gravity
  directions both measured in the same holds (captures whose times overlap), by
  Wahba's problem; gravity only, because an uncalibrated magnetometer's hard iron
  (tens of uT against a ~50 uT field) bends its directions by tens of degrees;
- the reference's own mounting into the fixture frame is configured, or found from
  every distinct pose seen by any device so far (`mount_to_fixture`, accepted only
  when clearly better than its runner-up), or, in triggered mode, fitted to the
  faces the operator declared;
- a device whose shared holds stop fitting one rotation moved in its holder, and
  fails with code `mounting_moved`.

Plain attributes only: the finder lives inside the session's tracker, which is
pickled into snapshots by its worker process.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from icocal.geometry import Icosahedron
from icocal.geometry.mounting import (
    mount_to_fixture,
    residuals_deg,
    spans,
    symmetry_group,
    wahba,
)
from icocal.segmentation.events import FaceCapture

FloatArray = NDArray[np.float64]

MOUNTING_MOVED = "mounting_moved"
# Largest angle by which one shared hold may depart from the devices' fitted relative
# rotation. Two devices' gravity directions differ by both devices' accelerometer
# errors: biases of 0.15 m/s^2 (1-sigma, a tenth of the datasheet's +-80 mg) tilt each
# by ~1 deg, and 3-sigma on both sides adds up to ~5 deg; a board that slipped in its
# holder turns by more than that.
RIGID_TOLERANCE_DEG = 8.0
# The fixture fit's rms misfit limit: the same error budget, rms over many holds.
FIXTURE_MISFIT_DEG = 5.0
# Poses closer than this are one pose (faces are 41.8 deg apart).
SAME_POSE_DEG = 15.0


@dataclass
class _Held:
    label: int
    t_start: float
    t_end: float
    gravity: FloatArray  # mean specific force while held, sensor frame (points up)


@dataclass
class DeviceMounting:
    """What the finder knows of one device."""

    rotation: FloatArray | None = None  # sensor -> fixture, once known
    source: str = "estimated"  # "configured", "estimated", "declared"
    relative: FloatArray | None = None  # sensor -> reference sensor frame
    status: str = "waiting for holds shared with the reference device"
    failure: str | None = None
    holds: list[_Held] = field(default_factory=list)


class MountingFinder:
    """Mountings of one session's devices, updated as captures arrive."""

    def __init__(
        self,
        devices: list[str],
        configured: Mapping[str, FloatArray],
        fixture: Icosahedron,
        *,
        triggered: bool,
    ) -> None:
        self.fixture = fixture
        self.triggered = triggered
        self._group = symmetry_group(fixture)
        self._changed = False
        known = [d for d in devices if d in configured]
        self.reference = known[0] if known else devices[0]
        self.devices: dict[str, DeviceMounting] = {d: DeviceMounting() for d in devices}
        for dev, rotation in configured.items():
            if dev in self.devices:
                self.devices[dev] = DeviceMounting(
                    np.asarray(rotation, dtype=np.float64), "configured", status="configured"
                )
        ref = self.devices[self.reference]
        ref.relative = np.eye(3)
        if ref.rotation is None:
            ref.status = "needs holds on faces that fix its orientation"

    def rotation(self, dev: str) -> FloatArray | None:
        return self.devices[dev].rotation

    def add(self, dev: str, capture: FaceCapture) -> None:
        held = _Held(capture.face, capture.t_start, capture.t_end, np.array(capture.accel.mean))
        self.devices[dev].holds.append(held)
        self._changed = True

    def solve(self) -> dict[str, FloatArray]:
        """Update every estimate; return the mountings newly determined by this call."""
        new: dict[str, FloatArray] = {}
        if not self._changed:
            return new
        self._changed = False
        if self.triggered:
            for dev, m in self.devices.items():
                if m.rotation is None and m.failure is None and self._from_declared(m):
                    new[dev] = m.rotation  # type: ignore[assignment]
            return new
        for dev, m in self.devices.items():
            if dev != self.reference and m.failure is None:
                self._relative(dev, m)
        ref = self.devices[self.reference]
        if ref.rotation is None and self._reference_to_fixture(ref):
            new[self.reference] = ref.rotation  # type: ignore[assignment]
        if ref.rotation is not None:
            for dev, m in self.devices.items():
                if m.rotation is None and m.relative is not None and m.failure is None:
                    m.rotation = ref.rotation @ m.relative
                    m.status = "determined"
                    new[dev] = m.rotation
        return new

    # --------------------------------------------------------------- internals
    def _shared(self, dev: str) -> tuple[FloatArray, FloatArray]:
        """Gravity of the device and of the reference in holds both captured."""
        mine, theirs = [], []
        for h in self.devices[dev].holds:
            for r in self.devices[self.reference].holds:
                if max(h.t_start, r.t_start) < min(h.t_end, r.t_end):
                    mine.append(h.gravity)
                    theirs.append(r.gravity)
                    break
        return np.array(mine).reshape(-1, 3), np.array(theirs).reshape(-1, 3)

    def _relative(self, dev: str, m: DeviceMounting) -> None:
        mine, theirs = self._shared(dev)
        if not spans(theirs):
            return
        rel = wahba(mine, theirs)
        worst = float(np.max(residuals_deg(rel, mine, theirs)))
        if worst > RIGID_TOLERANCE_DEG:
            if m.relative is not None or mine.shape[0] >= 3:
                m.failure = (
                    f"{MOUNTING_MOVED}: a shared hold is {worst:.1f} deg from the rotation "
                    f"between this device and {self.reference} (limit {RIGID_TOLERANCE_DEG} "
                    "deg): the device moved in its holder"
                )
                m.status = m.failure
            return
        m.relative = rel
        if m.rotation is None:
            m.status = "relative mounting known; waiting for the reference's"
        elif m.source != "configured":
            ref = self.devices[self.reference].rotation
            if ref is not None:
                m.rotation = ref @ rel  # refined as shared holds accumulate

    def _reference_to_fixture(self, ref: DeviceMounting) -> bool:
        downs: list[FloatArray] = []
        for m in self.devices.values():
            if m.relative is None or m.failure is not None:
                continue
            for h in m.holds:
                d = -(m.relative @ h.gravity)
                if all(_angle(d, seen) > SAME_POSE_DEG for seen in downs):
                    downs.append(d / np.linalg.norm(d))
        if not downs:
            return False
        estimate = mount_to_fixture(
            np.array(downs), self.fixture, self._group, max_misfit_deg=FIXTURE_MISFIT_DEG
        )
        ref.status = estimate.reason
        if estimate.rotation is None:
            return False
        ref.rotation = estimate.rotation
        return True

    def _from_declared(self, m: DeviceMounting) -> bool:
        holds = [h for h in m.holds if h.label > 0]
        downs = np.array([-h.gravity for h in holds]).reshape(-1, 3)
        if not spans(downs):
            m.status = "needs two declared faces that are not opposite"
            return False
        normals = np.array([self.fixture.normal(h.label) for h in holds])
        rotation = wahba(downs, normals)
        worst = float(np.max(residuals_deg(rotation, downs, normals)))
        if worst > SAME_POSE_DEG:
            m.status = (
                f"the declared faces do not fit one mounting ({worst:.1f} deg off); "
                "check the declarations"
            )
            return False
        m.rotation, m.source, m.status = rotation, "declared", "determined"
        return True


def _angle(a: FloatArray, b: FloatArray) -> float:
    c = float(a @ b) / float(np.linalg.norm(a) * np.linalg.norm(b))
    return math.degrees(math.acos(min(1.0, max(-1.0, c))))
