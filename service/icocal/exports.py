"""Per-unit calibration documents for the production line: JSON, YAML and a C header.

A document holds, per sensor, x_cal = K (x_raw + b) in the paper's convention, and
the same model in the "offset + matrix" form most firmware uses:
x_cal = M (x_raw - o) with M = K and o = -b; and what the numbers assume about the raw
samples (`acquisition`: full-scale ranges, DLPF, sample rate, axis frame, magnetometer
remap, ASA), which is also in each calibration's provenance. Format 2: the C header's
symbols and include guard carry the serial (format 1 used icocal_accel_offset, ...).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import re
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

import pydantic_core
import yaml

import icocal
from icocal.quality import FieldFitQuality, quality_json
from icocal.store import AcquisitionSetup, CalibrationSet, Provenance, StoredCalibration
from icocal.vocabulary import Sensor

FORMAT_VERSION = 2
ExportFormat = Literal["json", "yaml", "c"]
EXPORT_FORMATS: tuple[ExportFormat, ...] = ("json", "yaml", "c")
MEDIA_TYPES: dict[ExportFormat, str] = {
    "json": "application/json",
    "yaml": "application/yaml",
    "c": "text/x-chdr",
}
_UNITS = {"accel": "m/s^2", "gyro": "rad/s", "mag": "uT"}
_PROVENANCE_FIELDS = tuple(f.name for f in dataclasses.fields(Provenance))
_ACQUISITION_FIELDS = tuple(f.name for f in dataclasses.fields(AcquisitionSetup))
_SCALARS = frozenset({str, int, float, bool, type(None)})


def sensor_entry(stored: StoredCalibration) -> dict[str, Any]:
    rec = stored.record
    k = [list(row) for row in rec.K]
    b = list(rec.b)
    acquisition = rec.provenance.acquisition
    return {
        "calibration_id": stored.calibration_id,
        "sensor": rec.sensor,
        "units": _UNITS.get(rec.sensor, ""),
        "model": rec.model,
        "K": k,
        "b": b,
        "offset": [-v for v in b],
        "matrix": k,
        "accepted": rec.accepted,
        "reasons": list(rec.reasons),
        "calibrated_at": rec.calibrated_at.isoformat(),
        "session_id": rec.session_id,
        "quality": quality_json(rec.quality),
        "provenance": provenance_dict(rec.provenance),
        # The same facts as provenance.acquisition, where firmware authors look first:
        # ranges, DLPF, rates, axis frame, magnetometer remap and ASA; null if unknown.
        "acquisition": _acquisition_dict(acquisition),
        "temperature": temperature_entry(stored),
    }


def temperature_entry(stored: StoredCalibration) -> dict[str, Any]:
    """The faces' temperature range (every sensor) and, where the fit found it, the bias's
    temperature coefficient: b(T) = b + bias_per_c (T - reference_c), units per degC."""
    rec = stored.record
    entry: dict[str, Any] = {
        "min_c": rec.provenance.temp_min_c,
        "max_c": rec.provenance.temp_max_c,
        "reference_c": None,
        "bias_per_c": None,
        "bias_per_c_standard_errors": None,
        "offset_per_c": None,
        "not_observable": None,  # the reason, where the fit looked and could not tell
    }
    quality = rec.quality
    if isinstance(quality, FieldFitQuality) and quality.temperature is not None:
        found = quality.temperature
        entry["reference_c"] = found.reference_c
        entry["not_observable"] = found.reason
        if found.bias_per_c is not None:
            entry["bias_per_c"] = list(found.bias_per_c)
            entry["bias_per_c_standard_errors"] = list(found.bias_per_c_standard_errors or ())
            entry["offset_per_c"] = [-v for v in found.bias_per_c]
    return entry


def _acquisition_dict(acquisition: AcquisitionSetup | None) -> dict[str, Any] | None:
    if acquisition is None:
        return None
    return {name: getattr(acquisition, name) for name in _ACQUISITION_FIELDS}


def provenance_dict(provenance: Provenance) -> dict[str, Any]:
    """`dataclasses.asdict` of the provenance, without its deep copy (a fifth of a fetch's
    document building): every member is immutable but the acquisition setup."""
    out = {name: getattr(provenance, name) for name in _PROVENANCE_FIELDS}
    out["acquisition"] = _acquisition_dict(provenance.acquisition)
    return out


def unit_document(serial: str, calibrations: Mapping[Sensor, StoredCalibration]) -> dict[str, Any]:
    """The latest calibration of each sensor of one unit, as a plain JSON-ready dict."""
    return {
        "format_version": FORMAT_VERSION,
        "convention": "x_cal = K (x_raw + b) = matrix (x_raw - offset)",
        "serial": serial,
        "sensors": {s: sensor_entry(c) for s, c in sorted(calibrations.items())},
    }


def _sorted_keys(value: Any) -> Any:
    """A copy of a JSON-ready tree with every object's keys in sorted order."""
    if type(value) is dict:
        return {k: v if type(v) in _SCALARS else _sorted_keys(v) for k, v in sorted(value.items())}
    if type(value) is list or type(value) is tuple:
        return [v if type(v) in _SCALARS else _sorted_keys(v) for v in value]
    return value


def render(document: Mapping[str, Any], fmt: ExportFormat) -> str:
    if fmt == "json":
        # Sorted keys and a two-space indent, as json.dumps(indent=2, sort_keys=True)
        # wrote them; pydantic-core's encoder does it 5x faster than json's, whose C
        # encoder is skipped whenever an indent is asked for. Numbers are the same
        # doubles, only spelt differently where an exponent is involved (0.00001, not 1e-05).
        return pydantic_core.to_json(_sorted_keys(dict(document)), indent=2).decode() + "\n"
    if fmt == "yaml":
        return yaml.safe_dump(dict(document), sort_keys=True)
    if fmt == "c":
        return c_header(document)
    raise ValueError(f"unknown export format {fmt!r}; use one of {', '.join(EXPORT_FORMATS)}")


def c_identifier(serial: str) -> str:
    """The serial as the part of a C identifier: letters and digits kept (case too),
    anything else "_". Serials that differ only in punctuation ("A-1", "A.1") collide."""
    return re.sub(r"[^A-Za-z0-9]", "_", serial)


def _c_float(value: float) -> str:
    # repr is the shortest text that reads back to the same double ("1.0", "1e-05"),
    # and every such text is a valid C float literal once suffixed.
    return f"{float(value)!r}f"


def _setup_lines(sensor: str, setup: Mapping[str, Any] | None) -> list[str]:
    """What the raw samples must be for this sensor's numbers to apply, as prose."""
    if setup is None:
        return [" *   acquisition setup not recorded (calibrated before icocal stored it)"]
    common = f"DLPF {setup['dlpf_bandwidth_hz']:g} Hz, sample rate {setup['sample_rate_hz']:g} Hz"
    if sensor == "accel":
        return [f" *   full scale +-{setup['accel_range_g']} g, {common}"]
    if sensor == "gyro":
        return [f" *   full scale +-{setup['gyro_range_dps']} dps, {common}"]
    asa = "applied" if setup["mag_asa_applied"] else "NOT applied"
    return [
        f" *   AK8963 16-bit, +-{setup['mag_range_ut']:g} uT, {setup['mag_rate_hz']:g} Hz,"
        f" fuse-ROM ASA {asa}",
        f" *   remapped to the {setup['axis_frame']} axes: {setup['mag_remap']}",
    ]


def _setup_defines(prefix: str, sensor: str, setup: Mapping[str, Any] | None) -> list[str]:
    if setup is None:
        return []
    name = f"{prefix}_{sensor.upper()}"
    lines = [
        f"#define {name}_SAMPLE_RATE_HZ {_c_float(setup['sample_rate_hz'])}",
        f"#define {name}_DLPF_HZ {_c_float(setup['dlpf_bandwidth_hz'])}",
    ]
    if sensor == "accel":
        lines.append(f"#define {name}_RANGE_G {int(setup['accel_range_g'])}")
    elif sensor == "gyro":
        lines.append(f"#define {name}_RANGE_DPS {int(setup['gyro_range_dps'])}")
    elif sensor == "mag":
        lines += [
            f"#define {name}_RANGE_UT {_c_float(setup['mag_range_ut'])}",
            f"#define {name}_ASA_APPLIED {1 if setup['mag_asa_applied'] else 0}",
        ]
    return lines


def _temperature_lines(temperature: Mapping[str, Any] | None) -> list[str]:
    if temperature is None or temperature["min_c"] is None:
        return [" *   temperature range not recorded"]
    span = f" *   calibrated between {temperature['min_c']:.2f} and {temperature['max_c']:.2f} degC"
    if temperature["bias_per_c"] is None:
        return [span + "; no temperature coefficient"]
    return [
        span + f"; offset(T) = offset + offset_per_c (T - {temperature['reference_c']:.2f} degC)"
    ]


def _temperature_symbols(
    prefix: str, name: str, sensor: str, temperature: Mapping[str, Any] | None
) -> list[str]:
    """The offset's temperature coefficient, where the fit found one (accelerometer), and
    `..._apply_at(raw, temp_c, cal)`: cal = matrix (raw - offset - offset_per_c (T - T0))."""
    if temperature is None or temperature["offset_per_c"] is None:
        return []
    per_c = ", ".join(_c_float(v) for v in temperature["offset_per_c"])
    ref = f"{prefix}_{sensor.upper()}_TEMP_REF_C"
    return [
        f"#define {ref} {_c_float(temperature['reference_c'])}",
        f"static const float {name}_offset_per_c[3] = {{{per_c}}};",
        f"static inline void {name}_apply_at(const float raw[3], float temp_c, float cal[3])",
        "{",
        "    float d[3];",
        "    int i;",
        "    for (i = 0; i < 3; ++i) {",
        f"        d[i] = raw[i] - ({name}_offset[i] + {name}_offset_per_c[i] * (temp_c - {ref}));",
        "    }",
        "    for (i = 0; i < 3; ++i) {",
        f"        cal[i] = {name}_matrix[i][0] * d[0] + {name}_matrix[i][1] * d[1]",
        f"               + {name}_matrix[i][2] * d[2];",
        "    }",
        "}",
    ]


def c_header(document: Mapping[str, Any]) -> str:
    """A self-contained C99 header, offset + matrix form, one set of symbols per unit.

    Every symbol and the include guard carry the serial, so the headers of several units
    build into one firmware image; `..._apply` computes cal = matrix (raw - offset).
    """
    serial = str(document["serial"])
    ident = c_identifier(serial)
    prefix, symbol = f"ICOCAL_{ident}", f"icocal_{ident}"
    guard = f"{prefix}_H"
    sensors: Mapping[str, Any] = document["sensors"]
    lines = [
        f"/* Generated by icocal: calibration of unit {serial}. Do not edit.",
        " *",
        " * Convention: cal = matrix * (raw - offset) per sensor, which is the fit's",
        " * x_cal = K (x_raw + b) with matrix = K and offset = -b.",
        " * Axis frame: every vector in the MPU-9255 accelerometer axes; the magnetometer's",
        " * own axes are remapped onto them before calibration (see mag below).",
        " * Units of raw and cal: "
        + ", ".join(f"{s} {entry['units']}" for s, entry in sensors.items())
        + "; raw is the chip's",
        " * output over the datasheet sensitivity of the full scale below (accel in g times",
        " * 9.80665 m/s^2, gyro in deg/s times pi/180, mag at 0.15 uT/LSB times ASA).",
        " * The raw samples must be read as they were for the calibration:",
    ]
    for sensor, entry in sensors.items():
        lines.append(f" * {sensor}:")
        lines += _setup_lines(sensor, entry.get("acquisition"))
        lines += _temperature_lines(entry.get("temperature"))
    lines += [
        " */",
        f"#ifndef {guard}",
        f"#define {guard}",
        "",
        f"#define {prefix}_FORMAT_VERSION {int(document['format_version'])}",
        "",
    ]
    for sensor, entry in sensors.items():
        name = f"{symbol}_{sensor}"
        offset = ", ".join(_c_float(v) for v in entry["offset"])
        rows = ", ".join("{" + ", ".join(_c_float(v) for v in row) + "}" for row in entry["matrix"])
        accepted = 1 if entry["accepted"] else 0
        lines += [
            f"/* {sensor} [{entry['units']}], model {entry['model']}, calibration "
            f"{entry['calibration_id']} of session {entry['session_id']} at "
            f"{entry['calibrated_at']}, accepted={accepted} */",
            f"#define {prefix}_{sensor.upper()}_ACCEPTED {accepted}",
            *_setup_defines(prefix, sensor, entry.get("acquisition")),
            f"static const float {name}_offset[3] = {{{offset}}};",
            f"static const float {name}_matrix[3][3] = {{{rows}}};",
            *_temperature_symbols(prefix, name, sensor, entry.get("temperature")),
            f"static inline void {name}_apply(const float raw[3], float cal[3])",
            "{",
            "    int i;",
            "    for (i = 0; i < 3; ++i) {",
            f"        cal[i] = {name}_matrix[i][0] * (raw[0] - {name}_offset[0])",
            f"               + {name}_matrix[i][1] * (raw[1] - {name}_offset[1])",
            f"               + {name}_matrix[i][2] * (raw[2] - {name}_offset[2]);",
            "    }",
            "}",
            "",
        ]
    lines.append(f"#endif /* {guard} */")
    return "\n".join(lines) + "\n"


def calibration_set_document(chosen: CalibrationSet) -> dict[str, Any]:
    """`unit_document` of a chosen set, saying how it was chosen and from which session."""
    document = unit_document(chosen.serial, chosen.calibrations)
    document["selection"] = chosen.selection
    document["session_id"] = chosen.session_id
    return document


def refusal(chosen: CalibrationSet) -> dict[str, Any] | None:
    """What a fetch of `chosen` says instead of parameters when a sensor's verdict is a
    failure (the problem's detail and extension members), None when all are accepted.
    A failed verdict is never served as parameters to flash."""
    failures = chosen.failures
    if not failures:
        return None
    listed = "; ".join(f"{s}: {', '.join(r)}" for s, r in failures.items())
    if chosen.selection == "current":
        detail = (
            f"unit {chosen.serial!r}: its latest calibration (session {chosen.session_id}) "
            f"failed ({listed}); an earlier accepted one is reachable with ?session=ID "
            "(see /calibrations)"
        )
    else:
        detail = f"unit {chosen.serial!r}: session {chosen.session_id} failed ({listed})"
    extensions: dict[str, Any] = {
        "serial": chosen.serial,
        "session_id": chosen.session_id,
        "failures": {s: list(r) for s, r in failures.items()},
        "calibration_ids": {s: c.calibration_id for s, c in chosen.calibrations.items()},
    }
    return {"detail": detail, "extensions": extensions}


# The modules whose code decides the bytes of a stored current document (the document,
# the quality reports' JSON, the records read back from rows).
_RENDERING_MODULES = ("icocal.exports", "icocal.quality", "icocal.store.records")


@functools.cache
def renderer_stamp() -> str:
    """Names the code that renders a current document, stored beside it in the registry:
    a stored document with another stamp was rendered by other code (a software upgrade,
    a changed format) and is rendered again instead of served. The package version alone
    does not change between commits of a source tree, so the modules' text counts too."""
    digest = hashlib.sha256()
    for name in _RENDERING_MODULES:
        module = sys.modules.get(name)
        source = getattr(module, "__file__", None)
        try:
            digest.update(Path(source).read_bytes() if source else name.encode())
        except OSError:  # no source beside the bytecode: the versions must do
            digest.update(name.encode())
    return (
        f"format {FORMAT_VERSION}; icocal {icocal.__version__}; "
        f"pydantic-core {pydantic_core.__version__}; {digest.hexdigest()[:16]}"
    )


def current_fetch(chosen: CalibrationSet) -> tuple[int, str]:
    """The answer to the default fetch (JSON, current) of `chosen`, as the registry keeps it:
    (200, the document as `render` writes it) or (409, the refusal as JSON)."""
    refused = refusal(chosen)
    if refused is not None:
        return 409, json.dumps(refused)
    return 200, render(calibration_set_document(chosen), "json")
