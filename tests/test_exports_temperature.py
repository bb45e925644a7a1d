"""The temperature range and the bias's temperature coefficient in the unit document."""

from __future__ import annotations

import dataclasses
import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import yaml

from icocal.calibration import SensorModel
from icocal.calibration.temperature import BiasTemperature, calibrate_at
from icocal.exports import c_identifier, render, unit_document
from icocal.quality import BiasTemperatureRecord, FieldFitQuality
from icocal.store import StoredCalibration
from tests.test_exports import GCC_FLAGS, RAW, stored

COEFFICIENT = (0.012, -0.018, 0.009)  # m/s^2/degC
REFERENCE_C = 31.25
TEMPS = (27.0, 31.25, 36.5)  # one per RAW row: below, at and above T0


def _with_temperature(entry: StoredCalibration, observable: bool) -> StoredCalibration:
    rec = entry.record
    assert isinstance(rec.quality, FieldFitQuality)
    found = BiasTemperatureRecord(
        min_c=27.5,
        max_c=35.0,
        reference_c=REFERENCE_C,
        observable=observable,
        bias_per_c=COEFFICIENT if observable else None,
        bias_per_c_standard_errors=(4e-4, 5e-4, 3e-4) if observable else None,
        reason=None if observable else "temperature span 0.10 degC is below the 0.5 degC needed",
    )
    record = dataclasses.replace(
        rec,
        quality=rec.quality.model_copy(update={"temperature": found}),
        provenance=dataclasses.replace(rec.provenance, temp_min_c=27.5, temp_max_c=35.0),
    )
    return dataclasses.replace(entry, record=record)


def test_json_and_yaml_state_the_range_always_and_the_coefficient_when_known() -> None:
    known = _with_temperature(stored("T-1", "accel", 1), observable=True)
    unknown = _with_temperature(stored("T-2", "accel", 2), observable=False)
    gyro = stored("T-1", "gyro", 3)
    doc = unit_document("T-1", {"accel": known, "gyro": gyro})
    for loaded in (json.loads(render(doc, "json")), yaml.safe_load(render(doc, "yaml"))):
        accel = loaded["sensors"]["accel"]["temperature"]
        assert (accel["min_c"], accel["max_c"], accel["reference_c"]) == (27.5, 35.0, REFERENCE_C)
        assert accel["bias_per_c"] == list(COEFFICIENT)
        assert accel["offset_per_c"] == [-v for v in COEFFICIENT]
        assert accel["not_observable"] is None
        # A sensor without a temperature fit still states the range it was calibrated over.
        other = loaded["sensors"]["gyro"]["temperature"]
        assert other["bias_per_c"] is None and other["reference_c"] is None
        assert (other["min_c"], other["max_c"]) == (
            gyro.record.provenance.temp_min_c,
            gyro.record.provenance.temp_max_c,
        )
    flat = unit_document("T-2", {"accel": unknown})["sensors"]["accel"]["temperature"]
    assert flat["bias_per_c"] is None and "span" in flat["not_observable"]
    header = render(unit_document("T-2", {"accel": unknown}), "c")
    assert "calibrated between 27.50 and 35.00 degC; no temperature coefficient" in header
    assert "offset_per_c" not in header


@pytest.mark.skipif(shutil.which("gcc") is None, reason="no gcc on this machine")
def test_the_header_applies_the_coefficient_as_the_fit_model_does(tmp_path: Path) -> None:
    entry = _with_temperature(stored("T-1", "accel", 1), observable=True)
    doc = unit_document("T-1", {"accel": entry})
    header = render(doc, "c")
    assert f"offset(T) = offset + offset_per_c (T - {REFERENCE_C:.2f} degC)" in header
    ident = c_identifier("T-1")
    (tmp_path / "unit.h").write_text(header)
    rows = ", ".join("{" + ", ".join(f"{float(v)!r}f" for v in r) + "}" for r in RAW)
    temps = ", ".join(f"{t!r}f" for t in TEMPS)
    program = "\n".join(
        [
            "#include <stdio.h>",
            '#include "unit.h"',
            "int main(void)",
            "{",
            f"    static const float raw[{len(RAW)}][3] = {{{rows}}};",
            f"    static const float temp[{len(RAW)}] = {{{temps}}};",
            "    float cal[3];",
            "    int k;",
            f"    for (k = 0; k < {len(RAW)}; ++k) {{",
            f"        icocal_{ident}_accel_apply_at(raw[k], temp[k], cal);",
            '        printf("%.9g %.9g %.9g\\n", (double)cal[0], (double)cal[1], (double)cal[2]);',
            "    }",
            "    return 0;",
            "}",
        ]
    )
    (tmp_path / "main.c").write_text(program + "\n")
    build = subprocess.run(
        ["gcc", *GCC_FLAGS, "-o", str(tmp_path / "main"), str(tmp_path / "main.c")],
        capture_output=True,
        text=True,
        check=False,
    )
    assert build.returncode == 0, build.stderr
    run = subprocess.run([str(tmp_path / "main")], capture_output=True, text=True, check=True)
    got = np.array([[float(v) for v in line.split()] for line in run.stdout.splitlines()])
    rec = entry.record
    model = SensorModel(np.asarray(rec.K), np.asarray(rec.b), "full")
    found = BiasTemperature(27.5, 35.0, REFERENCE_C, np.asarray(COEFFICIENT), None, None)
    expected = calibrate_at(model, found, RAW, np.asarray(TEMPS))
    np.testing.assert_allclose(got, expected, rtol=2e-6, atol=2e-5)
    # At T0 the header's two functions agree: the coefficient only moves the offset.
    assert not np.allclose(got[0], model.apply(RAW[0]), atol=1e-3)
    np.testing.assert_allclose(got[1], model.apply(RAW[1]), rtol=2e-6, atol=2e-5)
