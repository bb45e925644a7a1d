"""deploy/config/icocal.toml: it loads, states the true defaults, and mentions every setting.

Keys whose default is computed on the machine are shown commented out (`# key = value`);
uncommenting them must give a valid file too, so their sample values are checked as well.
"""

from __future__ import annotations

import re
import tomllib
from pathlib import Path
from typing import Any

import pytest

from icocal.settings import load_settings
from tests.deploy.paths import EXAMPLE_CONFIG, setting_paths
from tests.support.env import isolate_icocal_environment

# "# key = value" and "# [table]" / "# [[array]]" lines are settings switched off; any other
# comment is prose, and no prose line may look like that.
COMMENTED_SETTING = re.compile(r"^# ?((?:[a-z_][a-z0-9_]* = .*)|(?:\[\[?[a-z_.]+\]\]?))$")


@pytest.fixture(autouse=True)
def _isolated(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    isolate_icocal_environment(monkeypatch)
    monkeypatch.setenv("HOME", str(tmp_path))


def uncommented(text: str) -> str:
    return "\n".join(
        m.group(1) if (m := COMMENTED_SETTING.match(line)) else line for line in text.splitlines()
    )


def key_paths(data: dict[str, Any], prefix: tuple[str, ...] = ()) -> set[tuple[str, ...]]:
    paths: set[tuple[str, ...]] = set()
    for key, value in data.items():
        path = (*prefix, key)
        if isinstance(value, dict):
            paths |= key_paths(value, path)
        elif isinstance(value, list) and value and all(isinstance(v, dict) for v in value):
            for item in value:
                paths |= key_paths(item, path)
        else:
            paths.add(path)
    return paths


def test_the_example_loads_and_its_values_are_the_defaults() -> None:
    from_example = load_settings(EXAMPLE_CONFIG)
    assert from_example.model_dump() == load_settings().model_dump()


def test_every_setting_is_mentioned_and_nothing_else(tmp_path: Path) -> None:
    full = uncommented(EXAMPLE_CONFIG.read_text())
    mentioned = key_paths(tomllib.loads(full))
    expected = setting_paths()
    assert not expected - mentioned, (
        f"settings the example does not mention: {expected - mentioned}"
    )
    assert not mentioned - expected, (
        f"keys in the example that icocal lacks: {mentioned - expected}"
    )
    # The sample values behind the comments are valid too.
    path = tmp_path / "full.toml"
    path.write_text(full)
    settings = load_settings(path)
    assert settings.bench_id == "line3-bench2"
    assert [t.name for t in settings.auth.tokens] == ["line3-operator"]


def test_every_setting_has_an_explanation() -> None:
    lines = EXAMPLE_CONFIG.read_text().splitlines()
    for number, line in enumerate(lines):
        if not re.match(r"^(# ?)?[a-z_][a-z0-9_]* = ", line):
            continue
        above = number - 1  # the nearest line that is not a switched-off setting or table
        while above >= 0 and COMMENTED_SETTING.match(lines[above]):
            above -= 1
        assert above >= 0 and lines[above].startswith("#"), (
            f"line {number + 1} ({line.removeprefix('# ').split()[0]}) has no comment above it"
        )
