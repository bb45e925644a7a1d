"""deploy/compose/compose.yaml: benches that each reach the one registry, under their own id."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import pytest
import yaml
from sqlalchemy.engine import make_url

from icocal.settings import TOKENS_CREDENTIAL, load_settings
from tests.deploy.paths import COMPOSE, EXAMPLE_CONFIG, env_variable_paths
from tests.support.env import isolate_icocal_environment

# ${NAME}, ${NAME:-default}, ${NAME:?error}: the forms compose.yaml uses.
_INTERPOLATION = re.compile(r"\$\{([A-Z_][A-Z0-9_]*)(?::?([-?])([^}]*))?\}")


def interpolate(value: str, variables: dict[str, str]) -> str:
    def substitute(match: re.Match[str]) -> str:
        name, kind, text = match.groups()
        if name in variables:
            return variables[name]
        assert kind == "-", f"${{{name}}} is required ({text}) but env.example does not set it"
        return text

    return _INTERPOLATION.sub(substitute, value)


def env_example() -> dict[str, str]:
    lines = (COMPOSE.parent / "env.example").read_text().splitlines()
    return dict(line.split("=", 1) for line in lines if line and not line.startswith("#"))


def load_compose() -> dict[str, Any]:
    data = yaml.safe_load(COMPOSE.read_text())  # also resolves the <<: merge keys
    assert isinstance(data, dict)
    return data


COMPOSE_DATA = load_compose()
SERVICES: dict[str, dict[str, Any]] = COMPOSE_DATA["services"]
REGISTRIES = {n: s for n, s in SERVICES.items() if str(s.get("image", "")).startswith("postgres")}
BENCHES = {n: s for n, s in SERVICES.items() if s.get("image") == "icocal:latest"}


def test_one_registry_and_several_benches() -> None:
    assert len(REGISTRIES) == 1
    assert len(BENCHES) >= 2
    assert set(SERVICES) == set(REGISTRIES) | set(BENCHES)


@pytest.mark.parametrize("name", sorted(BENCHES))
def test_bench_points_at_the_registry_and_loads_as_settings(
    name: str, monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    (registry_name, registry), bench = next(iter(REGISTRIES.items())), BENCHES[name]
    variables = env_example()
    environment = {k: interpolate(str(v), variables) for k, v in bench["environment"].items()}
    known = env_variable_paths()
    assert not [k for k in environment if k not in known], "variables that set no setting"

    isolate_icocal_environment(monkeypatch)
    monkeypatch.setenv("HOME", str(tmp_path))
    for key, value in environment.items():
        monkeypatch.setenv(key, value)
    settings = load_settings(EXAMPLE_CONFIG)  # the config the image ships

    url = make_url(settings.store.url)
    db_env = registry["environment"]
    assert url.drivername == "postgresql+psycopg"
    assert (url.host, url.port) == (registry_name, 5432)
    assert url.database == db_env["POSTGRES_DB"]
    assert url.username == db_env["POSTGRES_USER"]
    assert url.password == interpolate(db_env["POSTGRES_PASSWORD"], variables)
    assert bench["depends_on"][registry_name]["condition"] == "service_healthy"
    assert "healthcheck" in registry

    # The bus the bench polls is the device passed into its container.
    passed = {d.split(":")[1] for d in bench["devices"]}
    assert set(settings.hardware.buses) == passed
    assert bench["volumes"][0].endswith(":/var/lib/icocal")
    targets = [s["target"] for s in bench["secrets"]]
    assert targets == [TOKENS_CREDENTIAL]
    assert interpolate(bench["group_add"][0], variables).isdigit()


def test_benches_have_distinct_ids_ports_and_state() -> None:
    ids = [b["environment"]["ICOCAL_BENCH_ID"] for b in BENCHES.values()]
    assert len(set(ids)) == len(ids)
    ports = [p.split(":")[0] for b in BENCHES.values() for p in b["ports"]]
    assert len(set(ports)) == len(ports)
    volumes = [b["volumes"][0].split(":")[0] for b in BENCHES.values()]
    assert len(set(volumes)) == len(volumes)
    assert set(volumes) <= set(COMPOSE_DATA["volumes"])


def test_secrets_are_declared_and_the_example_token_file_is_valid(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    used = {s["source"] for b in BENCHES.values() for s in b["secrets"]}
    declared = COMPOSE_DATA["secrets"]
    assert used <= set(declared)
    for source in used:
        example = (COMPOSE.parent / declared[source]["file"]).with_suffix(".example")
        credentials = tmp_path / "credentials"
        credentials.mkdir()
        (credentials / TOKENS_CREDENTIAL).write_text(example.read_text())
        isolate_icocal_environment(monkeypatch)
        monkeypatch.setenv("CREDENTIALS_DIRECTORY", str(credentials))
        assert load_settings().auth.enabled
