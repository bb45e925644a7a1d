"""deploy/install.sh: valid bash, shellcheck-clean, and idempotent (run staged with --destdir)."""

from __future__ import annotations

import shutil
import subprocess
import tomllib
from pathlib import Path

import pytest

from tests.deploy.paths import EXAMPLE_CONFIG, INSTALLER, UDEV_RULE, UNIT

STAGED_FILES = {
    "etc/systemd/system/icocal.service": UNIT,
    "etc/udev/rules.d/60-icocal-i2c.rules": UDEV_RULE,
    "etc/icocal/icocal.toml": EXAMPLE_CONFIG,
}


def install(destdir: Path, *flags: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        ["bash", str(INSTALLER), "--destdir", str(destdir), "--no-venv", *flags],
        capture_output=True, text=True, timeout=60, check=False,
    )  # fmt: skip


def snapshot(root: Path) -> dict[str, tuple[bytes, int, int]]:
    return {
        str(p.relative_to(root)): (p.read_bytes(), p.stat().st_mtime_ns, p.stat().st_mode & 0o777)
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def test_bash_accepts_the_syntax() -> None:
    result = subprocess.run(
        ["bash", "-n", str(INSTALLER)], capture_output=True, text=True, check=False
    )
    assert result.returncode == 0, result.stderr


@pytest.mark.skipif(shutil.which("shellcheck") is None, reason="shellcheck is not installed")
def test_shellcheck_is_clean() -> None:
    result = subprocess.run(
        ["shellcheck", "--severity=style", str(INSTALLER)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert result.returncode == 0, result.stdout


def test_staged_install_lays_out_the_files_and_a_rerun_changes_nothing(tmp_path: Path) -> None:
    boot = tmp_path / "boot" / "firmware" / "config.txt"
    boot.parent.mkdir(parents=True)
    # Ends inside a [pi4] section, with I2C only mentioned in a comment.
    boot.write_text("[pi4]\narm_boost=1\n#dtparam=i2c_arm=on\n")

    first = install(tmp_path)
    assert first.returncode == 0, first.stderr
    assert "lacks dtparam=i2c_arm=on" in first.stderr  # checked, not changed, without the flag
    assert boot.read_text() == "[pi4]\narm_boost=1\n#dtparam=i2c_arm=on\n"
    for staged, source in STAGED_FILES.items():
        assert (tmp_path / staged).read_bytes() == source.read_bytes(), staged
    tokens = tmp_path / "etc/icocal/tokens.toml"
    assert tokens.stat().st_mode & 0o777 == 0o600
    assert tomllib.loads(tokens.read_text()) == {"auth": {"tokens": []}}
    assert (tmp_path / "etc/modules-load.d/icocal.conf").read_text().splitlines()[-1] == "i2c-dev"

    enabled = install(tmp_path, "--enable-i2c")
    assert enabled.returncode == 0, enabled.stderr
    lines = boot.read_text().splitlines()
    assert lines[-3:] == ["[all]", "dtparam=i2c_arm=on", "dtparam=i2c_arm_baudrate=400000"]

    # The administrator edits the config; later runs keep it and change nothing else.
    config = tmp_path / "etc/icocal/icocal.toml"
    config.write_text(config.read_text().replace("port = 8155", "port = 9155"))
    before = snapshot(tmp_path)
    again = install(tmp_path, "--enable-i2c")
    assert again.returncode == 0, again.stderr
    assert snapshot(tmp_path) == before
    assert all(
        line.startswith(("install: unchanged", "install: kept"))
        for line in again.stdout.splitlines()
    ), again.stdout


def test_bad_options_are_refused_with_a_reason(tmp_path: Path) -> None:
    bad = subprocess.run(
        ["bash", str(INSTALLER), "--destdir", str(tmp_path), "--colour"],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert bad.returncode == 1
    assert "unknown option '--colour'" in bad.stderr
    venv = subprocess.run(
        ["bash", str(INSTALLER), "--destdir", str(tmp_path)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert venv.returncode == 1
    assert "--destdir needs --no-venv" in venv.stderr
