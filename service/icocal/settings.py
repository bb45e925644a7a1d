"""Daemon settings: one typed tree, read from a TOML file, the environment and systemd credentials.

Precedence, highest first: keyword overrides (the CLI), environment variables
(``ICOCAL_SERVER__PORT=9000``), the systemd credential ``icocal-tokens``, the
TOML file given with ``--config``, then the defaults below. Unknown keys in any
section are an error that names them, so a typo never silently falls back to a
default. This module does not import FastAPI: hardware and CLI code can read it.
"""

from __future__ import annotations

import os
import re
import socket
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Literal
from urllib.parse import urlsplit

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    SecretStr,
    ValidationError,
    field_validator,
    model_validator,
)
from pydantic_settings import (
    BaseSettings,
    PydanticBaseSettingsSource,
    SettingsConfigDict,
    TomlConfigSettingsSource,
)

from icocal.errors import IcocalError
from icocal.geometry import GeometryError
from icocal.geometry.mounting import check_rotation
from icocal.vocabulary import FACE_COUNT, Method, ModelKind

ENV_PREFIX = "ICOCAL_"
ENV_NESTED_DELIMITER = "__"
# systemd LoadCredential= name of the token file (see docs/api.md, "Tokens from systemd").
TOKENS_CREDENTIAL = "icocal-tokens"

Scope = Literal["operator", "reader", "admin"]
_SHA256_HEX = re.compile(r"^[0-9a-f]{64}$")
_TOKEN_NAME = re.compile(r"^[A-Za-z0-9._-]{1,64}$")


class SettingsError(IcocalError, ValueError):
    """Settings could not be loaded; the message is one line that names every problem."""


def default_state_dir() -> Path:
    # systemd's StateDirectory= exports $STATE_DIRECTORY (colon-separated when several).
    state = os.environ.get("STATE_DIRECTORY")
    if state:
        return Path(state.split(":")[0])
    return Path.home() / ".local" / "state" / "icocal"


def default_worker_count() -> int:
    return max(1, min(2, os.cpu_count() or 1))


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid")


class ServerSettings(_Section):
    host: str = "127.0.0.1"
    port: int = Field(default=8155, ge=1, le=65535)
    # How long a unit's fetched calibration may be served from memory. Stores made by
    # this daemon drop the entry at once; the limit bounds staleness when other
    # benches write to a shared registry. 0 turns the cache off.
    unit_cache_s: float = Field(default=1.0, ge=0.0, le=3600.0)
    # Request bodies above this are refused with 413 before they are parsed. The largest
    # legitimate body (a session of 64 devices) is under 10 kB.
    max_body_bytes: int = Field(default=64 * 1024, ge=1024, le=64 * 1024 * 1024)


class StoreSettings(_Section):
    # Empty means the embedded SQLite registry in the state directory.
    url: str = ""


class MountingSetting(_Section):
    """A device slot whose mounting (sensor frame to fixture frame) is known.

    Without any, every mounting is found during the session and face numbers are fixed
    only up to the icosahedron's 60 rotational symmetries (docs/daemon.md, "Mountings").
    """

    slot: str = Field(min_length=1, description="device id, e.g. i2c-1/0x68")
    # Row-major 3x3 matrix mapping sensor-frame vectors into the fixture frame, or
    # "aligned": the sensor's axes are the fixture's.
    rotation: Literal["aligned"] | list[list[float]] = "aligned"

    @field_validator("rotation")
    @classmethod
    def _check_rotation(cls, value: Literal["aligned"] | list[list[float]]) -> Any:
        if value == "aligned":
            return value
        try:
            check_rotation(value, "the rotation")
        except GeometryError as exc:
            raise ValueError(str(exc)) from None
        return value

    def matrix(self) -> Any:
        """The rotation as a (3, 3) float array."""
        if self.rotation == "aligned":
            return np.eye(3)
        return np.asarray(self.rotation, dtype=np.float64)


class HardwareSettings(_Section):
    buses: list[str] = Field(default_factory=lambda: ["/dev/i2c-1"])
    # 7-bit addresses of I2C multiplexers on each bus; 0x08-0x77 is the range
    # not reserved by the I2C specification (NXP UM10204 rev 7, 3.1.12).
    mux_addresses: list[int] = Field(default_factory=list)
    # MPU-9255 ODR = 1 kHz / (1 + SMPLRT_DIV) with the DLPF on (register map rev 1.6, 4.4).
    sample_rate_hz: float = Field(default=500.0, gt=0.0, le=1000.0)
    mountings: list[MountingSetting] = Field(default_factory=list)
    # Nice value of the acquisition process (and of the realtime simulated bench's,
    # which stands for the chips). A FIFO overflows 46 ms after its last drain, so the
    # bus threads should not queue for a CPU behind the API. Below the daemon's own
    # value it needs CAP_SYS_NICE or RLIMIT_NICE (the systemd unit's LimitNICE=);
    # refused, the process stays at the daemon's value and says so in the log.
    acquisition_nice: int = Field(default=-10, ge=-20, le=19)
    # SCHED_FIFO priority of the same processes' threads, 1-99 (sched(7)); 0 leaves them
    # under the ordinary scheduler at the nice value above. A nice value only weighs a
    # thread's share: on a busy machine a woken bus thread still waits for the running
    # one's time slice, long enough to overflow a FIFO now and then; a FIFO thread takes
    # the CPU at once. 10 stays below the kernel's interrupt threads (50), the I2C
    # controller's among them, which a transfer waits for. It needs RLIMIT_RTPRIO (the
    # unit's LimitRTPRIO=) or CAP_SYS_NICE; refused, the nice value stays and the log
    # says so.
    acquisition_realtime_priority: int = Field(default=10, ge=0, le=99)

    @field_validator("mountings")
    @classmethod
    def _one_per_slot(cls, value: list[MountingSetting]) -> list[MountingSetting]:
        slots = [m.slot for m in value]
        twice = sorted({s for s in slots if slots.count(s) > 1})
        if twice:
            raise ValueError(f"more than one mounting for slot {', '.join(twice)}")
        return value

    @field_validator("mux_addresses")
    @classmethod
    def _check_addresses(cls, value: list[int]) -> list[int]:
        bad = [f"0x{a:02x}" if a >= 0 else str(a) for a in value if not 0x08 <= a <= 0x77]
        if bad:
            raise ValueError(f"mux addresses outside 0x08-0x77: {', '.join(bad)}")
        return value


class OperatorSettings(_Section):
    """The virtual operator that turns the simulated fixture.

    It holds each face for the session's own hold time plus a margin
    (hardware/sim/virtual_operator.py), so it has no hold time of its own.
    """

    transition_s: float = Field(default=1.5, gt=0.0)
    face_order: Literal["sequential", "random"] = "sequential"
    perturbations: bool = True


class FixtureSettings(_Section):
    # The fixture's engraved numbers: face_numbering[i] is the number printed on the
    # face the daemon's convention calls i+1 (docs/segmentation.md); a permutation of 1..20.
    face_numbering: list[int] | None = None

    @field_validator("face_numbering")
    @classmethod
    def _permutation(cls, value: list[int] | None) -> list[int] | None:
        if value is not None and sorted(value) != list(range(1, FACE_COUNT + 1)):
            raise ValueError(f"must be a permutation of 1..{FACE_COUNT}")
        return value


class LocationSettings(_Section):
    """Where the simulated bench stands: its gravity and Earth field are those of this place.

    The daemon in simulation mode is told the same place as its `[calibration]` location,
    as a real bench is told its own, and computes its references from it.
    """

    # Munich, Germany: a mid-latitude site (field ~49 uT, inclination ~64 deg).
    latitude_deg: float = Field(default=48.14, ge=-90.0, le=90.0)
    longitude_deg: float = Field(default=11.58, ge=-180.0, le=180.0)
    height_m: float = Field(default=520.0, ge=-1000.0, le=10000.0)


class SimulationSettings(_Section):
    devices: int = Field(default=0, ge=0, le=64)  # 0 = real hardware
    speed: float = Field(default=1.0, gt=0.0)
    # The chips run on the wall clock, unpaced, and every transfer takes its 400 kHz
    # bus time: FIFOs overflow when acquisition falls behind, as on hardware.
    realtime: bool = False
    seed: int = 0
    # How the simulated boards sit in the fixture: "random" (any orientation, as real
    # boards in holders do) or "aligned" (within a few degrees of the fixture's axes).
    mounting: Literal["random", "aligned"] = "random"
    # The chips' warm-up (each its own, hardware/sim/truth.py) and the accelerometer
    # bias's temperature drift, 1-sigma per axis in m/s^2/degC; 0 keeps the truth
    # independent of temperature (docs/calibration.md, "Temperature", says why).
    warmup_rise_c: float = Field(default=3.0, ge=0.0, le=60.0)
    warmup_tau_s: float = Field(default=300.0, gt=0.0)
    accel_bias_drift_ms2_per_c: float = Field(default=0.0, ge=0.0, le=1.0)
    location: LocationSettings = Field(default_factory=LocationSettings)
    operator: OperatorSettings = Field(default_factory=OperatorSettings)

    @model_validator(mode="after")
    def _realtime_runs_at_speed_one(self) -> SimulationSettings:
        if self.realtime and self.speed != 1.0:
            raise ValueError(f"simulation.realtime runs at speed 1, got speed {self.speed}")
        return self


# The segmenter judges stillness over 0.2 s windows (SegmenterConfig.window_s): a
# shorter hold is no hold at all. Ten minutes per face is already far past any use.
# A session request (api/schemas.py) and the configured default share these bounds.
MIN_HOLD_S, MAX_HOLD_S = 0.2, 600.0
# Under a second no fixture is even turned once; a day bounds a bench left alone.
MIN_TIMEOUT_S, MAX_TIMEOUT_S = 1.0, 86400.0


class SessionSettings(_Section):
    # At least 3 s per static pose (calibration-anchors, six-position practice); the
    # paper's experiment held 10 s (Peng et al. 2022, sec. 5).
    hold_s: float = Field(default=3.0, ge=MIN_HOLD_S, le=MAX_HOLD_S)
    faces_required: int = Field(default=FACE_COUNT, ge=1, le=FACE_COUNT)
    # Fraction of the segmenter's 192 equal-area magnetometer direction cells that must
    # hold samples. MotionCal asks for a sphere "well covered" before it trusts a fit;
    # 0.8 leaves room for a fixture that cannot reach every orientation by hand.
    mag_coverage_required: float = Field(default=0.8, ge=0.0, le=1.0)
    # Wall-clock limit on collection when a request names none: a bench left alone
    # must not hold its devices forever. 20 faces at 10 s with handling fit in minutes.
    timeout_s: float = Field(default=3600.0, ge=MIN_TIMEOUT_S, le=MAX_TIMEOUT_S)


class CalibrationSettings(_Section):
    """How devices are fitted, and the reference magnitudes the fits aim for.

    Gravity: `gravity_ms2` if given, else WGS84 normal gravity at `latitude_deg` and
    `height_m`, else standard gravity 9.80665 m/s^2. Earth field: `field_ut` if
    given, else the World Magnetic Model at latitude, longitude and height for the
    session's date. Without either, a session with the magnetometer needs
    `"mag_reference": "estimated"` in its request. In simulation mode the location is
    `simulation.location` (the simulated world's), and the latitude, longitude and
    height here are not used.
    """

    accel_model: ModelKind = "full"
    mag_model: ModelKind = "full"
    # "full": the gyroscope's K from the turns between holds (docs/calibration.md,
    # "Gyroscope K"); "bias": K = I, the bias from the holds alone.
    gyro_model: Literal["bias", "full"] = "full"
    method: Method = "robust"
    kappa: float = Field(default=2.0, gt=0.0)  # Peng et al. 2022, eq. 24: kappa = 2
    gravity_ms2: float | None = Field(default=None, gt=9.7, lt=9.9)
    field_ut: float | None = Field(default=None, gt=10.0, lt=80.0)
    latitude_deg: float | None = Field(default=None, ge=-90.0, le=90.0)
    longitude_deg: float | None = Field(default=None, ge=-180.0, le=180.0)
    height_m: float = Field(default=0.0, ge=-1000.0, le=10000.0)


class WorkerSettings(_Section):
    count: int = Field(default_factory=default_worker_count, ge=1, le=32)
    job_timeout_s: float = Field(default=300.0, gt=0.0)
    # A hosted object (per-device segmenter) sends a snapshot of itself every k calls.
    snapshot_every: int = Field(default=50, ge=1)


# MQTT topic names may not hold the wildcards + and # or NUL (MQTT 3.1.1, 4.7.1 and
# 1.5.3); a "/" inside one value would add topic levels a subscriber does not expect.
_TOPIC_FORBIDDEN = frozenset("+#\x00")
# IANA-registered ports for MQTT and MQTT over TLS.
MQTT_PORT, MQTTS_PORT = 1883, 8883


@dataclass(frozen=True)
class BrokerAddress:
    host: str
    port: int
    tls: bool


def topic_problem(name: str, value: str, *, levels: bool) -> str | None:
    """Why `value` cannot be used in a topic (None when it can)."""
    bad = sorted(_TOPIC_FORBIDDEN & set(value)) + (["/"] if "/" in value and not levels else [])
    if bad:
        shown = ", ".join(repr(c) for c in bad)
        return f"{name} {value!r} holds {shown}, not allowed in MQTT topics"
    if levels and (value.startswith("/") or value.endswith("/") or "//" in value):
        return f"{name} {value!r} has an empty topic level"
    if value.startswith("$"):
        # Topics starting with $ are the broker's own ($SYS, MQTT 3.1.1, 4.7.2).
        return f"{name} {value!r} starts with '$', which brokers reserve for themselves"
    return None


class MqttSettings(_Section):
    """Publishing to a plant's MQTT broker (docs/mqtt.md); off while `url` is empty."""

    url: str = ""  # mqtt://host:1883 or mqtts://host:8883
    username: str | None = None
    password: SecretStr | None = None
    # CA bundle (PEM) that signs the broker's certificate for mqtts://; unset: system CAs.
    ca_file: Path | None = None
    topic_prefix: str = "icocal"
    # Empty: "icocal-<bench_id>". The broker drops an older connection with the same id.
    client_id: str = ""
    keepalive_s: int = Field(default=60, ge=5, le=3600)
    # Reconnects wait reconnect_min_s, doubling each failed attempt up to reconnect_max_s.
    reconnect_min_s: int = Field(default=1, ge=1, le=3600)
    reconnect_max_s: int = Field(default=60, ge=1, le=3600)

    @property
    def enabled(self) -> bool:
        return bool(self.url)

    @field_validator("url")
    @classmethod
    def _check_url(cls, value: str) -> str:
        if value:
            _broker_address(value)
        return value

    @field_validator("topic_prefix")
    @classmethod
    def _check_prefix(cls, value: str) -> str:
        problem = topic_problem("topic_prefix", value, levels=True) if value else "empty"
        if problem is not None:
            raise ValueError(problem if value else "topic_prefix must not be empty")
        return value

    @model_validator(mode="after")
    def _check_backoff(self) -> MqttSettings:
        if self.reconnect_max_s < self.reconnect_min_s:
            raise ValueError("reconnect_max_s must be at least reconnect_min_s")
        if self.ca_file is not None and self.url and not self.url.startswith("mqtts://"):
            raise ValueError("ca_file is only used with an mqtts:// url")
        return self

    @property
    def broker(self) -> BrokerAddress:
        return _broker_address(self.url)


def _broker_address(url: str) -> BrokerAddress:
    parts = urlsplit(url)
    if parts.scheme not in ("mqtt", "mqtts"):
        raise ValueError(f"url {url!r} must start with mqtt:// or mqtts://")
    if parts.username or parts.password:
        raise ValueError("put the broker's username and password in their own keys, not the url")
    if parts.path not in ("", "/") or parts.query or parts.fragment:
        raise ValueError(f"url {url!r} must be only mqtt[s]://host[:port]")
    try:
        port = parts.port
    except ValueError:
        raise ValueError(f"url {url!r} has a port outside 1-65535") from None
    if not parts.hostname:
        raise ValueError(f"url {url!r} names no host")
    tls = parts.scheme == "mqtts"
    return BrokerAddress(parts.hostname, port or (MQTTS_PORT if tls else MQTT_PORT), tls)


class TokenEntry(_Section):
    name: str
    sha256: str
    scopes: list[Scope] = Field(min_length=1)

    @field_validator("name")
    @classmethod
    def _check_name(cls, value: str) -> str:
        if not _TOKEN_NAME.match(value):
            raise ValueError("token name must be 1-64 characters of A-Z a-z 0-9 . _ -")
        return value

    @field_validator("sha256")
    @classmethod
    def _check_hash(cls, value: str) -> str:
        value = value.strip().lower()
        if not _SHA256_HEX.match(value):
            raise ValueError("sha256 must be 64 hexadecimal digits (the hash, not the token)")
        return value


class AuthSettings(_Section):
    tokens: list[TokenEntry] = Field(default_factory=list)

    @field_validator("tokens")
    @classmethod
    def _unique(cls, tokens: list[TokenEntry]) -> list[TokenEntry]:
        names = [t.name for t in tokens]
        dupes = sorted({n for n in names if names.count(n) > 1})
        if dupes:
            raise ValueError(f"duplicate token names: {', '.join(dupes)}")
        hashes = [t.sha256 for t in tokens]
        shared = sorted({t.name for t in tokens if hashes.count(t.sha256) > 1})
        if shared:
            # One token would match several entries with possibly different scopes.
            raise ValueError(f"tokens {', '.join(shared)} have the same sha256")
        return tokens

    @property
    def enabled(self) -> bool:
        return bool(self.tokens)


class CredentialTokensSource(PydanticBaseSettingsSource):
    """Reads ``$CREDENTIALS_DIRECTORY/icocal-tokens``: TOML holding only ``[[auth.tokens]]``."""

    def get_field_value(self, field: Any, field_name: str) -> tuple[Any, str, bool]:
        return None, field_name, False  # unused: __call__ reads the whole file

    def __call__(self) -> dict[str, Any]:
        directory = os.environ.get("CREDENTIALS_DIRECTORY")
        if not directory:
            return {}
        path = Path(directory) / TOKENS_CREDENTIAL
        if not path.is_file():
            return {}
        data = _read_toml(path)
        if not data:  # an empty or comments-only file: no tokens yet
            return {}
        auth = data.get("auth")
        if set(data) - {"auth"} or not isinstance(auth, dict) or set(auth) - {"tokens"}:
            raise SettingsError(f"{path}: a token credential may only contain [[auth.tokens]]")
        return {"auth": {"tokens": auth.get("tokens", [])}}


class Settings(BaseSettings):
    model_config = SettingsConfigDict(
        env_prefix=ENV_PREFIX,
        env_nested_delimiter=ENV_NESTED_DELIMITER,
        extra="forbid",
        validate_default=True,
    )

    bench_id: str = Field(default_factory=socket.gethostname, min_length=1)
    fixture_id: str | None = None
    state_dir: Path = Field(default_factory=default_state_dir)
    server: ServerSettings = Field(default_factory=ServerSettings)
    store: StoreSettings = Field(default_factory=StoreSettings)
    hardware: HardwareSettings = Field(default_factory=HardwareSettings)
    fixture: FixtureSettings = Field(default_factory=FixtureSettings)
    simulation: SimulationSettings = Field(default_factory=SimulationSettings)
    sessions: SessionSettings = Field(default_factory=SessionSettings)
    workers: WorkerSettings = Field(default_factory=WorkerSettings)
    calibration: CalibrationSettings = Field(default_factory=CalibrationSettings)
    auth: AuthSettings = Field(default_factory=AuthSettings)
    mqtt: MqttSettings = Field(default_factory=MqttSettings)

    # Set by load_settings; a class attribute because pydantic-settings builds
    # the sources inside __init__ and has no per-call TOML path.
    toml_path: ClassVar[Path | None] = None

    @model_validator(mode="after")
    def _resolve_store_url(self) -> Settings:
        if not self.store.url:
            self.store.url = f"sqlite:///{self.state_dir / 'registry.sqlite3'}"
        return self

    @model_validator(mode="after")
    def _check_bench_id_in_topics(self) -> Settings:
        # The bench id is one level of every MQTT topic the daemon publishes.
        if self.mqtt.enabled:
            problem = topic_problem("bench_id", self.bench_id, levels=False)
            if problem is not None:
                raise ValueError(problem)
        return self

    @property
    def simulated(self) -> bool:
        return self.simulation.devices > 0

    @classmethod
    def settings_customise_sources(
        cls,
        settings_cls: type[BaseSettings],
        init_settings: PydanticBaseSettingsSource,
        env_settings: PydanticBaseSettingsSource,
        dotenv_settings: PydanticBaseSettingsSource,
        file_secret_settings: PydanticBaseSettingsSource,
    ) -> tuple[PydanticBaseSettingsSource, ...]:
        sources: list[PydanticBaseSettingsSource] = [
            init_settings,
            env_settings,
            CredentialTokensSource(settings_cls),
        ]
        if cls.toml_path is not None:
            sources.append(TomlConfigSettingsSource(settings_cls, toml_file=cls.toml_path))
        return tuple(sources)


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        with path.open("rb") as f:
            return tomllib.load(f)
    except OSError as exc:
        raise SettingsError(f"cannot read {path}: {exc.strerror or exc}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise SettingsError(f"{path} is not valid TOML: {exc}") from exc


def describe_validation_error(exc: ValidationError) -> str:
    """One line naming every bad key, e.g. ``server.port: ... ; unknown key 'server.hots'``."""
    parts = []
    for error in exc.errors(include_url=False):
        key = ".".join(str(p) for p in error["loc"]) or "(root)"
        if error["type"] == "extra_forbidden":
            parts.append(f"unknown key '{key}'")
        else:
            parts.append(f"{key}: {error['msg']}")
    return "invalid settings: " + "; ".join(parts)


def load_settings(config_path: str | os.PathLike[str] | None = None, **overrides: Any) -> Settings:
    """Build Settings from `config_path` (TOML), the environment, credentials and `overrides`.

    Overrides are nested dicts (``server={"port": 9000}``) and merge into the other
    sources key by key. Raises SettingsError with one line naming every problem.
    """
    overrides = {k: v for k, v in overrides.items() if v is not None}
    path: Path | None = None
    if config_path is not None:
        path = Path(config_path)
        _read_toml(path)  # fail early with the path named; the source itself ignores missing files
    try:
        if path is None:
            return Settings(**overrides)
        # A throwaway subclass carries the path, so concurrent loads never share it.
        with_file = type("Settings", (Settings,), {"__module__": __name__, "toml_path": path})
        return Settings.model_validate(with_file(**overrides).model_dump())
    except ValidationError as exc:
        raise SettingsError(describe_validation_error(exc)) from None


def merge_overrides(base: Mapping[str, Any], extra: Mapping[str, Any]) -> dict[str, Any]:
    """Deep-merge two override dicts (CLI flags on top of programmatic overrides)."""
    merged = dict(base)
    for key, value in extra.items():
        if isinstance(value, Mapping) and isinstance(merged.get(key), Mapping):
            merged[key] = merge_overrides(merged[key], value)
        else:
            merged[key] = value
    return merged
