"""The systemd unit: `systemd-analyze verify` accepts every shipped directive, and they say what
docs/deploy.md promises (notify, the i2c group, state and credentials, the hardening)."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

from icocal.settings import TOKENS_CREDENTIAL
from tests.deploy.paths import INSTALLER, UDEV_RULE, UNIT

SYSTEMD_ANALYZE = shutil.which("systemd-analyze") or "/usr/bin/systemd-analyze"
needs_systemd_analyze = pytest.mark.skipif(
    not Path(SYSTEMD_ANALYZE).exists(), reason="systemd-analyze is not installed on this machine"
)
# `systemd-analyze security` score above which the unit counts as too exposed (0 = locked
# down, 10 = no sandboxing; systemd labels below 2.0 "OK").
MAX_EXPOSURE = 2.5


def directives(text: str) -> dict[str, list[str]]:
    """`Section.Key` -> values in order (systemd allows a key several times)."""
    found: dict[str, list[str]] = {}
    section = ""
    for raw in text.splitlines():
        line = raw.strip()
        if not line or line.startswith(("#", ";")):
            continue
        if line.startswith("["):
            section = line.strip("[]")
            continue
        key, _, value = line.partition("=")
        found.setdefault(f"{section}.{key.strip()}", []).append(value.strip())
    return found


def runnable_copy(text: str, tmp_path: Path) -> Path:
    """The unit with only ExecStart's program swapped for a stub, since verify wants it to exist."""
    stub = tmp_path / "icocal"
    stub.write_text("#!/bin/sh\nexit 0\n")
    stub.chmod(0o755)
    program = directives(text)["Service.ExecStart"][0].split()[0]
    unit = tmp_path / UNIT.name
    unit.write_text(text.replace(f"ExecStart={program} ", f"ExecStart={stub} "))
    return unit


def verify_problems(text: str, tmp_path: Path) -> list[str]:
    unit = runnable_copy(text, tmp_path)
    result = subprocess.run(
        [SYSTEMD_ANALYZE, "verify", "--man=no", str(unit)],
        capture_output=True, text=True, timeout=60, check=False,
    )  # fmt: skip
    # verify only warns about an unknown key or a bad value ("..., ignoring") and still exits
    # 0, so every line that names this unit counts as a problem.
    problems = [line for line in result.stderr.splitlines() if unit.name in line]
    if result.returncode != 0:
        problems.append(f"exit status {result.returncode}: {result.stderr.strip()}")
    return problems


@needs_systemd_analyze
def test_systemd_analyze_verify_accepts_the_shipped_unit(tmp_path: Path) -> None:
    assert verify_problems(UNIT.read_text(), tmp_path) == []


@needs_systemd_analyze
@pytest.mark.parametrize(
    ("directive", "broken"),
    [
        ("ProtectSystem=strict", "ProtectSystm=strict"),
        ("DevicePolicy=closed", "DevicePolicy=closd"),
        ("DeviceAllow=char-i2c rw", "DeviceAllow=char-i2c rx"),
        ("Type=notify", "Type=notfy"),
        ("SystemCallFilter=@system-service", "SystemCallFilter=@system-servce"),
    ],
)
def test_the_verify_check_catches_a_misspelled_directive(
    tmp_path: Path, directive: str, broken: str
) -> None:
    text = UNIT.read_text()
    assert f"\n{directive}\n" in text
    problems = verify_problems(text.replace(f"\n{directive}\n", f"\n{broken}\n"), tmp_path)
    assert problems, f"{broken} went unnoticed"


@needs_systemd_analyze
def test_hardening_keeps_the_exposure_score_low(tmp_path: Path) -> None:
    unit = runnable_copy(UNIT.read_text(), tmp_path)
    result = subprocess.run(
        [SYSTEMD_ANALYZE, "security", "--offline=yes", str(unit)],
        capture_output=True, text=True, timeout=60, check=False,
    )  # fmt: skip
    score = re.search(r"Overall exposure level for \S+: ([0-9.]+)", result.stdout)
    assert score is not None, result.stdout + result.stderr
    assert float(score.group(1)) <= MAX_EXPOSURE, result.stdout


def test_the_unit_runs_the_daemon_as_documented() -> None:
    unit = directives(UNIT.read_text())

    def one(key: str) -> str:
        values = unit[key]
        assert len(values) == 1, f"{key} is set {len(values)} times"
        return values[0]

    assert one("Service.Type") == "notify"
    assert one("Service.User") == "icocal"
    assert one("Service.SupplementaryGroups") == "i2c"
    assert one("Service.StateDirectory") == "icocal"
    assert one("Service.ConfigurationDirectory") == "icocal"
    assert one("Service.LoadCredential") == f"{TOKENS_CREDENTIAL}:/etc/icocal/tokens.toml"
    program, *arguments = one("Service.ExecStart").split()
    assert arguments == ["serve", "--config", "/etc/icocal/icocal.toml"]
    # The installer builds the venv where ExecStart looks for the program.
    prefix = re.search(r"^PREFIX=(\S+)$", INSTALLER.read_text(), re.MULTILINE)
    assert prefix is not None and program == f"{prefix.group(1)}/venv/bin/icocal"
    assert one("Service.KillMode") == "mixed"
    assert one("Service.Restart") == "on-failure"
    assert int(one("Service.TimeoutStopSec")) >= 10  # uvicorn's graceful shutdown takes 10 s
    for key, value in {
        "NoNewPrivileges": "yes",
        "ProtectSystem": "strict",
        "ProtectHome": "yes",
        "PrivateTmp": "yes",
        "DevicePolicy": "closed",
        "CapabilityBoundingSet": "",
    }.items():
        assert one(f"Service.{key}") == value, key
    assert unit["Service.DeviceAllow"] == ["char-i2c rw"]
    assert "@system-service" in unit["Service.SystemCallFilter"]
    assert set(one("Service.RestrictAddressFamilies").split()) == {"AF_UNIX", "AF_INET", "AF_INET6"}
    # char-i2c resolves only once i2c-dev is loaded, so the unit loads it first.
    assert "modprobe@i2c_dev.service" in one("Unit.After").split()
    assert "PrivateDevices" not in " ".join(unit), "PrivateDevices would hide /dev/i2c-*"
    assert "Service.PrivateUsers" not in unit, "PrivateUsers would drop the i2c group"


def test_udev_rule_gives_the_units_group_access_to_i2c_dev() -> None:
    rules = [
        line for line in UDEV_RULE.read_text().splitlines() if line and not line.startswith("#")
    ]
    assert len(rules) == 1
    pairs = dict(re.findall(r'([A-Z]+)(?:==|=)"([^"]*)"', rules[0]))
    assert pairs == {"SUBSYSTEM": "i2c-dev", "GROUP": "i2c", "MODE": "0660"}
    assert 'SUBSYSTEM=="i2c-dev"' in rules[0], "SUBSYSTEM must be a match (==), not a set"
    assert directives(UNIT.read_text())["Service.SupplementaryGroups"] == [pairs["GROUP"]]
