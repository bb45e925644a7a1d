"""`IcocalError`: the one root of every exception icocal raises on purpose.

Each package keeps its own errors beside its code; they all derive from this class, so a
caller that wants "anything icocal refused" catches one name. Argument checks that are a
programmer's mistake (a negative pool size, a bus number below zero) stay plain ``ValueError``.
The whole tree, in one place (httpx writes its hierarchy out the same way)::

    IcocalError
    ├── SettingsError (also ValueError)       icocal.settings: a setting cannot be loaded
    ├── HardwareError                          icocal.hardware
    │   ├── UnknownChipError                   WHO_AM_I is not an MPU-9255/9250/6500
    │   ├── MagnetometerError                  the AK8963 behind the internal master is silent
    │   ├── BusError                           an I2C transfer failed after the bounded retries
    │   └── DeviceFaultyError                  a working device was needed, this one is faulty
    ├── GeometryError (also ValueError)        icocal.geometry: no such face, or no icosahedron
    ├── SegmentationError (also ValueError)    icocal.segmentation: a segmenter set up or fed
    │                                          with values it cannot use
    ├── CalibrationError                       icocal.calibration: no trustworthy fit; `code`
    │   ├── TooFewPointsError
    │   ├── NonFiniteInputError
    │   ├── InsufficientPoseDiversityError
    │   ├── NoConvergenceError
    │   ├── InvalidArgumentError
    │   └── ReferenceUnavailableError
    ├── RegistryError                          icocal.store
    │   ├── UnsupportedDatabaseError (also ValueError)
    │   ├── RegistryCorruptError               SQLite integrity_check failed
    │   ├── InvalidRecordError (also ValueError)
    │   │   ├── RawArchiveTooLargeError
    │   │   └── InvalidCursorError             a session-list cursor it did not hand out
    │   ├── InvalidTransitionError             a session state change the life cycle forbids
    │   ├── IdempotencyConflictError           same key, different content
    │   ├── SerialBoundElsewhereError          a bound serial put on another chip
    │   ├── CalibrationRetiredError            retiring a retired calibration
    │   ├── CurrentChangedError                a conditional write found another session current
    │   ├── DocumentBusyError                  a stored document SQLite could not read at once
    │   └── NotFoundError (also LookupError)
    │       ├── UnknownBenchError, UnknownDeviceError, UnknownUnitError, UnknownSessionError
    │       ├── UnknownCalibrationError, UnknownRawArchiveError
    │       └── NoCalibrationError             a known unit without the calibration asked for
    ├── DaemonError                            icocal.daemon: a session request refused; `code`
    │   ├── UnknownDeviceError                 no such device on this bench
    │   ├── DeviceBusyError
    │   ├── DeviceUnavailableError
    │   ├── SessionNotFoundError
    │   ├── SessionStateError
    │   ├── InvalidSessionRequestError
    │   ├── NoFieldReferenceError              mag requested, no Earth-field reference
    │   ├── NoRawArchiveError                  a refit of a session that archived no fit inputs
    │   ├── RefitNotCurrentError               storing the refit would put an old session current
    │   └── RawArchiveFormatError              an archive that is not a fit's inputs
    ├── WorkerError                            icocal.daemon.workers: the worker machinery
    │   ├── WorkerCrashedError
    │   ├── JobTimeoutError
    │   ├── RemoteError
    │   ├── WorkerClosedError
    │   └── ChildDiedError                     internal: pools and actors turn it into the above
    ├── PublishError                           icocal.daemon.publish: the MQTT publisher
    │   └── BrokerSetupError                   the connection cannot be set up (TLS CA file)
    ├── ProblemError                           icocal.api.problems: one RFC 9457 problem type
    │   ├── NotFoundError                      404 (below: icocal.api.domain_errors)
    │   │   ├── UnknownDeviceProblemError, SessionNotFoundProblemError
    │   │   ├── UnitNotFoundProblemError, NoCalibrationProblemError
    │   │   └── CalibrationNotFoundProblemError
    │   ├── ConflictError                      409
    │   │   ├── DeviceBusyProblemError, DeviceUnavailableProblemError
    │   │   ├── SessionStateProblemError, SerialBoundElsewhereProblemError
    │   │   ├── LatestCalibrationFailedProblemError, CalibrationFailedProblemError
    │   │   ├── CalibrationRetiredProblemError
    │   │   └── NoRawArchiveProblemError, RefitNotCurrentProblemError,
    │   │       RawArchiveUnusableProblemError
    │   ├── InvalidError                       422
    │   │   ├── InvalidSessionProblemError, NoFieldReferenceProblemError
    │   │   └── InvalidSerialProblemError, InvalidCursorProblemError
    │   ├── UnauthorisedError                  401
    │   ├── ForbiddenError                     403
    │   └── UnavailableError                   503
    ├── BindRefusedError (also ValueError)     icocal.api.auth: no token, not loopback
    └── CliError                               icocal.cli: one line on stderr, an exit code

The HTTP client (``icocal_client``) has a tree of its own under its own ``IcocalError``: it is
installed without this package.
"""

from __future__ import annotations


class IcocalError(Exception):
    """Base class of every exception icocal raises on purpose."""
