from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from icocal.settings import TOKENS_CREDENTIAL, SettingsError, load_settings

HASH_A = "a" * 64
HASH_B = "b" * 64


def write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_defaults_bind_loopback_and_put_the_registry_in_the_state_directory(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("STATE_DIRECTORY", f"{tmp_path}/state:/var/lib/other")
    settings = load_settings()
    assert settings.server.host == "127.0.0.1"
    assert settings.server.port == 8155
    assert settings.state_dir == tmp_path / "state"
    assert settings.store.url == f"sqlite:///{tmp_path}/state/registry.sqlite3"
    assert settings.simulation.devices == 0 and not settings.simulated
    assert settings.hardware.buses == ["/dev/i2c-1"]
    assert settings.sessions.faces_required == 20
    assert 1 <= settings.workers.count <= 2
    assert not settings.auth.enabled


def test_toml_file_then_environment_then_overrides(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    config = write(
        tmp_path / "icocal.toml",
        """
bench_id = "bench-7"
[server]
host = "127.0.0.2"
port = 9000
[store]
url = "postgresql://registry/icocal"
[hardware]
buses = ["/dev/i2c-1", "/dev/i2c-3"]
mux_addresses = [0x70, 0x71]
[simulation]
devices = 4
[simulation.operator]
face_order = "random"
transition_s = 0.5
""",
    )
    settings = load_settings(config)
    assert settings.bench_id == "bench-7"
    assert settings.server.port == 9000
    assert settings.store.url == "postgresql://registry/icocal"
    assert settings.hardware.mux_addresses == [0x70, 0x71]
    assert settings.simulation.operator.face_order == "random"
    assert settings.simulation.operator.transition_s == 0.5
    assert settings.simulation.operator.perturbations is True  # default kept inside the table

    monkeypatch.setenv("ICOCAL_SERVER__PORT", "9001")
    monkeypatch.setenv("ICOCAL_HARDWARE__BUSES", '["/dev/i2c-5"]')
    monkeypatch.setenv("ICOCAL_SIMULATION__OPERATOR__PERTURBATIONS", "false")
    settings = load_settings(config)
    assert settings.server.port == 9001
    assert settings.server.host == "127.0.0.2"  # the rest of [server] still from the file
    assert settings.hardware.buses == ["/dev/i2c-5"]
    assert settings.simulation.operator.perturbations is False

    settings = load_settings(config, server={"port": 9002}, simulation={"speed": 20.0})
    assert settings.server.port == 9002
    assert settings.server.host == "127.0.0.2"
    assert settings.simulation.devices == 4
    assert settings.simulation.speed == 20.0


def test_unknown_keys_in_the_file_are_all_named(tmp_path: Path) -> None:
    config = write(
        tmp_path / "c.toml",
        'colour = "red"\n[server]\nhots = "x"\n[simulation.operator]\nface_ordr = "random"\n',
    )
    with pytest.raises(SettingsError) as info:
        load_settings(config)
    message = str(info.value)
    assert "\n" not in message
    for key in ("'colour'", "'server.hots'", "'simulation.operator.face_ordr'"):
        assert f"unknown key {key}" in message


def test_unknown_nested_environment_key_is_named(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("ICOCAL_SESSIONS__HOLD_SECONDS", "3")
    with pytest.raises(SettingsError, match=r"unknown key 'sessions\.hold_seconds'"):
        load_settings()


def test_bad_values_give_one_line_naming_the_key(tmp_path: Path) -> None:
    config = write(tmp_path / "c.toml", "[server]\nport = 70000\n[hardware]\nmux_addresses = [5]\n")
    with pytest.raises(SettingsError) as info:
        load_settings(config)
    message = str(info.value)
    assert "\n" not in message
    assert "server.port" in message and "65535" in message
    assert "hardware.mux_addresses" in message and "0x05" in message


def test_session_defaults_take_the_bounds_a_session_request_takes(tmp_path: Path) -> None:
    # A configured default the API would refuse in a request is refused here too.
    config = write(tmp_path / "c.toml", "[sessions]\nhold_s = 5e-324\ntimeout_s = 0.5\n")
    with pytest.raises(SettingsError) as info:
        load_settings(config)
    message = str(info.value)
    assert "sessions.hold_s" in message and "0.2" in message
    assert "sessions.timeout_s" in message


def test_missing_or_broken_file_is_named(tmp_path: Path) -> None:
    with pytest.raises(SettingsError, match=r"nope\.toml"):
        load_settings(tmp_path / "nope.toml")
    broken = write(tmp_path / "broken.toml", "[server\nport = 1\n")
    with pytest.raises(SettingsError, match=r"broken\.toml is not valid TOML"):
        load_settings(broken)


def test_tokens_from_the_systemd_credential_override_the_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    config = write(
        tmp_path / "c.toml",
        f'[[auth.tokens]]\nname = "old"\nsha256 = "{HASH_A}"\nscopes = ["reader"]\n',
    )
    credentials = tmp_path / "creds"
    credentials.mkdir()
    write(
        credentials / TOKENS_CREDENTIAL,
        f'[[auth.tokens]]\nname = "line"\nsha256 = "{HASH_B.upper()}"\nscopes = ["reader"]\n'
        f'[[auth.tokens]]\nname = "ops"\nsha256 = "{HASH_A}"\nscopes = ["operator", "admin"]\n',
    )
    assert [t.name for t in load_settings(config).auth.tokens] == ["old"]
    monkeypatch.setenv("CREDENTIALS_DIRECTORY", str(credentials))
    tokens = load_settings(config).auth.tokens
    assert [(t.name, t.sha256, t.scopes) for t in tokens] == [
        ("line", HASH_B, ["reader"]),  # hashes are normalised to lower case
        ("ops", HASH_A, ["operator", "admin"]),
    ]


def test_tokens_from_the_environment_as_json(monkeypatch: pytest.MonkeyPatch) -> None:
    entry = f'{{"name": "env", "sha256": "{HASH_A}", "scopes": ["admin"]}}'
    monkeypatch.setenv("ICOCAL_AUTH__TOKENS", f"[{entry}]")
    assert [t.name for t in load_settings().auth.tokens] == ["env"]


def test_a_credential_holding_other_settings_is_refused(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    write(tmp_path / TOKENS_CREDENTIAL, "[server]\nport = 1\n")
    monkeypatch.setenv("CREDENTIALS_DIRECTORY", str(tmp_path))
    with pytest.raises(SettingsError, match=r"icocal-tokens: a token credential may only contain"):
        load_settings()


def test_an_empty_credential_means_no_tokens_and_keeps_the_file_tokens(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # The installer creates the credential before any token exists: comments only.
    write(tmp_path / TOKENS_CREDENTIAL, "# add [[auth.tokens]] entries here\n")
    monkeypatch.setenv("CREDENTIALS_DIRECTORY", str(tmp_path))
    assert load_settings().auth.tokens == []


@pytest.mark.parametrize(
    ("entry", "problem"),
    [
        ('name = "x"\nsha256 = "abc"\nscopes = ["reader"]', "64 hexadecimal digits"),
        (f'name = "x"\nsha256 = "{HASH_A}"\nscopes = []', "auth.tokens.0.scopes"),
        (f'name = "x"\nsha256 = "{HASH_A}"\nscopes = ["root"]', "auth.tokens.0.scopes.0"),
        (f'name = "a b"\nsha256 = "{HASH_A}"\nscopes = ["reader"]', "token name must be"),
    ],
)
def test_bad_token_entries_are_explained(tmp_path: Path, entry: str, problem: str) -> None:
    config = write(tmp_path / "c.toml", f"[[auth.tokens]]\n{entry}\n")
    with pytest.raises(SettingsError, match=problem):
        load_settings(config)


def test_duplicate_token_names_are_refused(tmp_path: Path) -> None:
    entry = f'[[auth.tokens]]\nname = "x"\nsha256 = "{HASH_A}"\nscopes = ["reader"]\n'
    with pytest.raises(SettingsError, match="duplicate token names: x"):
        load_settings(write(tmp_path / "c.toml", entry * 2))


def test_two_tokens_with_one_hash_are_refused(tmp_path: Path) -> None:
    # One presented token would match both entries, each with its own scopes.
    entries = (
        f'[[auth.tokens]]\nname = "line"\nsha256 = "{HASH_A}"\nscopes = ["reader"]\n'
        f'[[auth.tokens]]\nname = "boss"\nsha256 = "{HASH_A}"\nscopes = ["admin"]\n'
    )
    with pytest.raises(SettingsError, match="tokens boss, line have the same sha256"):
        load_settings(write(tmp_path / "c.toml", entries))


def test_settings_import_without_fastapi() -> None:
    code = "import sys, icocal.settings; sys.exit('fastapi' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0


def test_configured_mountings_and_face_numbering_are_read(tmp_path: Path) -> None:
    config = write(
        tmp_path / "c.toml",
        '[[hardware.mountings]]\nslot = "i2c-1/0x68"\nrotation = "aligned"\n'
        '[[hardware.mountings]]\nslot = "i2c-1/0x69"\n'
        "rotation = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]\n"
        f"[fixture]\nface_numbering = {list(range(20, 0, -1))}\n",
    )
    settings = load_settings(config)
    first, second = settings.hardware.mountings
    assert (first.slot, first.matrix().tolist()) == ("i2c-1/0x68", np.eye(3).tolist())
    assert second.matrix()[0].tolist() == [0.0, -1.0, 0.0]
    assert settings.fixture.face_numbering == list(range(20, 0, -1))


@pytest.mark.parametrize(
    ("rotation", "problem"),
    [
        ("[[1.0, 0.0, 0.0], [0.0, 1.1, 0.0], [0.0, 0.0, 1.0]]", "not orthonormal"),
        ("[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]]", "determinant -1"),
        ("[[1.0, 0.0], [0.0, 1.0]]", "3x3"),
    ],
)
def test_a_mounting_that_is_no_rotation_is_a_settings_error_naming_the_key(
    tmp_path: Path, rotation: str, problem: str
) -> None:
    config = write(
        tmp_path / "c.toml", f'[[hardware.mountings]]\nslot = "i2c-1/0x68"\nrotation = {rotation}\n'
    )
    with pytest.raises(SettingsError) as info:
        load_settings(config)
    message = str(info.value)
    assert "hardware.mountings.0.rotation" in message and problem in message


def test_the_simulated_mounting_defaults_to_random_and_reads_the_environment(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    assert load_settings().simulation.mounting == "random"
    monkeypatch.setenv("ICOCAL_SIMULATION__MOUNTING", "aligned")
    assert load_settings().simulation.mounting == "aligned"
    monkeypatch.setenv("ICOCAL_SIMULATION__MOUNTING", "glued")
    with pytest.raises(SettingsError, match=r"simulation\.mounting"):
        load_settings()
