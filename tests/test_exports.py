"""Exports firmware can use as they are: two units' C headers in one strict C99 build,
their arithmetic against Python's, and the acquisition facts in every format."""

from __future__ import annotations

import dataclasses
import json
import shutil
import subprocess
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from icocal.daemon.acquisition_facts import remap_text
from icocal.exports import c_identifier, render, unit_document
from icocal.store import AcquisitionSetup, StoredCalibration
from icocal.vocabulary import Sensor
from tests.store.factories import calibration, provenance

GCC_FLAGS = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic"]
SETUP = AcquisitionSetup(
    axis_frame="accelerometer",
    mag_remap=remap_text(),
    mag_asa_applied=True,
    accel_range_g=4,
    gyro_range_dps=500,
    mag_range_ut=4912.0,
    dlpf_bandwidth_hz=92.0,
    sample_rate_hz=500.0,
    mag_rate_hz=100.0,
)
# Serials that are no C identifiers as they are: a dash, a leading digit, dots and colons.
SERIALS = ("SN-0001", "7b:02.x")
RAW = np.array([[9.7, -0.2, 0.4], [-0.05, 9.9, 0.3], [31.5, -12.25, 40.0]])


def stored(serial: str, sensor: Sensor, seed: int) -> StoredCalibration:
    rng = np.random.default_rng(seed)
    record = calibration(f"{serial}/{sensor}", serial, sensor=sensor)
    K = np.eye(3) + rng.normal(0, 0.02, (3, 3))
    b = rng.normal(0, 0.3, 3)
    record = dataclasses.replace(
        record,
        K=tuple(tuple(float(v) for v in row) for row in K),
        b=tuple(float(v) for v in b),
        provenance=dataclasses.replace(provenance(), acquisition=SETUP),
        session_id="5e55" * 8,
    )
    return StoredCalibration(seed, record, datetime(2026, 12, 1, tzinfo=UTC))


def document(serial: str, seed: int) -> dict[str, Any]:
    sensors: tuple[Sensor, ...] = ("accel", "gyro", "mag")
    return unit_document(
        serial, {s: stored(serial, s, seed * 10 + i) for i, s in enumerate(sensors)}
    )


def c_program(documents: list[dict[str, Any]]) -> str:
    """Includes every header (twice, for the guards) and prints each unit's results."""
    lines = ["#include <stdio.h>"]
    lines += [f'#include "{c_identifier(d["serial"])}.h"' for d in documents]
    lines += [f'#include "{c_identifier(d["serial"])}.h"' for d in documents]
    lines += ["int main(void)", "{", "    float cal[3];"]
    rows = ", ".join("{" + ", ".join(f"{float(v)!r}f" for v in r) + "}" for r in RAW)
    lines.append(f"    static const float raw[{len(RAW)}][3] = {{{rows}}};")
    lines.append("    int k;")
    for d in documents:
        ident = c_identifier(d["serial"])
        for sensor in d["sensors"]:
            lines += [
                f"    for (k = 0; k < {len(RAW)}; ++k) {{",
                f"        icocal_{ident}_{sensor}_apply(raw[k], cal);",
                f'        printf("{d["serial"]} {sensor} %.9g %.9g %.9g\\n", '
                "(double)cal[0], (double)cal[1], (double)cal[2]);",
                "    }",
            ]
        prefix = f"ICOCAL_{ident}"
        lines.append(
            f'    printf("{d["serial"]} facts %d %d %.9g %.9g %d %.9g\\n", '
            f"{prefix}_ACCEL_RANGE_G, {prefix}_GYRO_RANGE_DPS, (double){prefix}_ACCEL_DLPF_HZ, "
            f"(double){prefix}_ACCEL_SAMPLE_RATE_HZ, {prefix}_MAG_ASA_APPLIED, "
            f"(double){prefix}_MAG_RANGE_UT);"
        )
    lines += ["    return 0;", "}"]
    return "\n".join(lines) + "\n"


def float32_apply(entry: dict[str, Any], raw: np.ndarray) -> np.ndarray:
    """The header's arithmetic in single precision, in the header's order of operations."""
    m = np.asarray(entry["matrix"], dtype=np.float32)
    o = np.asarray(entry["offset"], dtype=np.float32)
    r = raw.astype(np.float32)
    d = r - o
    return np.array(
        [(m[i, 0] * d[0] + m[i, 1] * d[1]) + m[i, 2] * d[2] for i in range(3)],
        dtype=np.float32,
    )


@pytest.mark.skipif(shutil.which("gcc") is None, reason="no gcc on this machine")
def test_two_units_headers_build_in_one_strict_c99_file_and_compute_as_python(
    tmp_path: Path,
) -> None:
    documents = [document(serial, i + 1) for i, serial in enumerate(SERIALS)]
    for d in documents:
        (tmp_path / f"{c_identifier(d['serial'])}.h").write_text(render(d, "c"))
    (tmp_path / "main.c").write_text(c_program(documents))
    build = subprocess.run(
        ["gcc", *GCC_FLAGS, "-o", str(tmp_path / "main"), str(tmp_path / "main.c")],
        capture_output=True,
        text=True,
        check=False,
    )
    assert build.returncode == 0, build.stderr
    run = subprocess.run([str(tmp_path / "main")], capture_output=True, text=True, check=True)
    out: dict[tuple[str, str], list[list[float]]] = {}
    for line in run.stdout.splitlines():
        serial, what, *values = line.split()
        out.setdefault((serial, what), []).append([float(v) for v in values])

    for d in documents:
        for sensor, entry in d["sensors"].items():
            got = np.array(out[(d["serial"], sensor)])
            exact = np.array([float32_apply(entry, raw) for raw in RAW])
            # %.9g names a float exactly (9 digits tell any two floats apart).
            assert np.array_equal(got.astype(np.float32), exact), f"{d['serial']} {sensor}"
            # And the double-precision model the fit stored: x_cal = K (x_raw + b).
            K, b = np.asarray(entry["K"]), np.asarray(entry["b"])
            truth = (K @ (RAW + b).T).T
            np.testing.assert_allclose(got, truth, rtol=2e-6, atol=2e-5)
        assert out[(d["serial"], "facts")] == [[4, 500, 92.0, 500.0, 1, 4912.0]]
    # Distinct units give distinct numbers: each header's symbols are its own.
    assert out[(SERIALS[0], "accel")] != out[(SERIALS[1], "accel")]


def test_the_header_states_what_its_numbers_assume() -> None:
    header = render(document("SN-0001", 1), "c")
    for fact in (
        "x_cal = K (x_raw + b) with matrix = K and offset = -b",
        "MPU-9255 accelerometer axes",
        "remapped to the accelerometer axes: x = m_y, y = m_x, z = -m_z",
        "fuse-ROM ASA applied",
        "full scale +-4 g, DLPF 92 Hz, sample rate 500 Hz",
        "full scale +-500 dps",
        "+-4912 uT, 100 Hz",
        "accel m/s^2, gyro rad/s, mag uT",
        "#ifndef ICOCAL_SN_0001_H",
        "#define ICOCAL_SN_0001_FORMAT_VERSION 2",
    ):
        assert fact in header, fact


def test_json_yaml_and_provenance_carry_the_same_facts() -> None:
    doc = document("SN-0001", 1)
    as_json = json.loads(render(doc, "json"))
    as_yaml = yaml.safe_load(render(doc, "yaml"))
    facts = dataclasses.asdict(SETUP)
    for loaded in (as_json, as_yaml):
        for entry in loaded["sensors"].values():
            assert entry["acquisition"] == facts
            assert entry["provenance"]["acquisition"] == facts


def test_a_calibration_without_a_recorded_setup_says_so() -> None:
    old = stored("OLD-1", "accel", 3)
    old = dataclasses.replace(
        old,
        record=dataclasses.replace(
            old.record, provenance=dataclasses.replace(old.record.provenance, acquisition=None)
        ),
    )
    doc = unit_document("OLD-1", {"accel": old})
    assert doc["sensors"]["accel"]["acquisition"] is None
    assert "acquisition setup not recorded" in render(doc, "c")


def _keys_sorted_everywhere(value: Any) -> bool:
    if isinstance(value, dict):
        return list(value) == sorted(value) and all(
            _keys_sorted_everywhere(v) for v in value.values()
        )
    if isinstance(value, list):
        return all(_keys_sorted_everywhere(v) for v in value)
    return True


def test_the_json_document_is_the_document_with_sorted_keys_and_a_two_space_indent() -> None:
    doc = document("SN-0001", 3)
    # Numbers JSON spells with an exponent, which the renderer spells out: same doubles.
    doc["sensors"]["accel"]["b"] = [1e-05, -2.5e-12, 1e16]
    text = render(doc, "json")
    read = json.loads(text, object_pairs_hook=dict)
    assert read == json.loads(json.dumps(doc))  # every value, tuples as lists
    assert read["sensors"]["accel"]["b"] == [1e-05, -2.5e-12, 1e16]
    assert _keys_sorted_everywhere(read)
    lines = text.splitlines()
    assert lines[0] == "{" and lines[1].startswith('  "') and text.endswith("}\n")
    # Laid out as json.dumps(indent=2, sort_keys=True) lays it out, line for line.
    expected = json.dumps(doc, indent=2, sort_keys=True).splitlines()
    assert len(lines) == len(expected)
    assert [len(x) - len(x.lstrip()) for x in lines] == [len(x) - len(x.lstrip()) for x in expected]
