"""One vocabulary: each word's Literal and tuple agree, and no other module spells them out."""

from __future__ import annotations

import re
from pathlib import Path
from typing import get_args

import icocal
from icocal import calibration, vocabulary
from icocal.settings import CalibrationSettings, SessionSettings

SOURCE = Path(icocal.__file__).parent
# A Literal that lists sensors, methods or model kinds redefines a word of the vocabulary
# (one value alone, like GyroBiasQuality's sensor: Literal["gyro"], is a constant).
REDEFINITION = re.compile(r'Literal\[\s*"(accel|gyro|mag|robust|paper|lm|diagonal|full)"\s*,')


def test_each_tuple_lists_its_literal_in_order() -> None:
    assert vocabulary.SENSORS == get_args(vocabulary.Sensor) == ("accel", "gyro", "mag")
    assert vocabulary.FIELD_SENSORS == get_args(vocabulary.FieldSensor) == ("accel", "mag")
    assert set(vocabulary.FIELD_SENSORS) < set(vocabulary.SENSORS)
    assert vocabulary.METHODS == get_args(vocabulary.Method)
    assert vocabulary.MODEL_KINDS == get_args(vocabulary.ModelKind)


def test_the_old_names_still_say_the_same() -> None:
    assert calibration.FIELD_SENSORS == vocabulary.FIELD_SENSORS  # what fit() accepts
    assert calibration.METHODS == vocabulary.METHODS
    assert calibration.MODEL_KINDS == vocabulary.MODEL_KINDS


def test_no_module_but_the_vocabulary_spells_the_words_out() -> None:
    found = [
        f"{path.relative_to(SOURCE)}:{number}"
        for path in sorted(SOURCE.rglob("*.py"))
        if path.name != "vocabulary.py"
        for number, line in enumerate(path.read_text().splitlines(), start=1)
        if REDEFINITION.search(line)
    ]
    assert found == []


def test_the_settings_default_to_all_faces_and_speak_the_vocabulary() -> None:
    assert SessionSettings().faces_required == vocabulary.FACE_COUNT
    calibration_settings = CalibrationSettings()
    assert calibration_settings.method in vocabulary.METHODS
    assert calibration_settings.accel_model in vocabulary.MODEL_KINDS
