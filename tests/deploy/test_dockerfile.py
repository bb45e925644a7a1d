"""The Dockerfile agrees with the settings, the API and the deploy layout (no engine needed)."""

from __future__ import annotations

import re
import tomllib

from icocal.api.versioning import API_PREFIX
from icocal.settings import ServerSettings
from tests.deploy import dockerfile
from tests.deploy.paths import DOCKERFILE, ROOT, UNIT, env_variable_paths

PARSED = dockerfile.parse(DOCKERFILE)
FINAL = PARSED.final


def final_variables() -> dict[str, str]:
    """ARG defaults and ENV values visible to the final stage's instructions."""
    variables = dict(PARSED.global_args)
    for key, value in FINAL.env().items():
        variables[key] = dockerfile.expand(value, {**variables, "PATH": "/usr/bin"})
    return variables


def test_builder_and_final_stages_use_the_same_slim_python() -> None:
    # The venv is copied from one stage to the other, so its interpreter path must match.
    assert len(PARSED.stages) == 2
    builder, final = PARSED.stages
    assert builder.name == "builder"
    assert builder.base == final.base
    assert re.fullmatch(r"python:\$\{PYTHON_VERSION\}-slim", final.base)
    requires = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["requires-python"]
    minimum = tuple(int(p) for p in requires.removeprefix(">=").split("."))
    version = tuple(int(p) for p in PARSED.global_args["PYTHON_VERSION"].split("."))
    assert version >= minimum, f"PYTHON_VERSION {version} is below requires-python {requires}"
    copies = [c for c in FINAL.all("COPY") if c.flags.get("from") == "builder"]
    assert [c.args.split() for c in copies] == [["${VENV}", "${VENV}"]]


def test_runs_as_the_unprivileged_user_it_creates() -> None:
    user = FINAL.one("USER").args.split(":")[0]
    assert user not in {"root", "0"}
    created = " ".join(r.args for r in FINAL.all("RUN"))
    assert re.search(rf"useradd\b[^&]*\b{user}\b", created), "USER is not created by a RUN"
    # USER comes after every RUN, so nothing at run time has root's rights.
    keywords = [i.keyword for i in FINAL.instructions]
    assert keywords.index("USER") > max(i for i, k in enumerate(keywords) if k == "RUN")


def test_exposed_port_is_the_settings_default() -> None:
    variables = final_variables()
    default_port = ServerSettings.model_fields["port"].default
    assert variables["ICOCAL_SERVER__PORT"] == str(default_port)
    exposed = [dockerfile.expand(e.args, variables) for e in FINAL.all("EXPOSE")]
    assert exposed == [str(default_port)]


def test_healthcheck_asks_the_health_endpoint_on_the_served_port_with_python() -> None:
    check = FINAL.one("HEALTHCHECK")
    assert check.flags.keys() >= {"interval", "timeout", "start-period", "retries"}
    command = dockerfile.Instruction("CMD", {}, check.args.removeprefix("CMD").strip())
    argv = command.exec_form()
    assert argv is not None, "HEALTHCHECK must use the exec form (no shell in the way)"
    assert argv[0] == "python", "python:slim has no curl or wget"
    code = argv[-1]
    assert f"/{API_PREFIX.strip('/')}/health'" in code
    # The port comes from the same variable the daemon reads, so they cannot drift.
    assert "os.environ['ICOCAL_SERVER__PORT']" in code
    compile(code, "<healthcheck>", "exec")


def test_state_volume_is_the_state_dir_and_the_systemd_one() -> None:
    variables = final_variables()
    volumes = [v for i in FINAL.all("VOLUME") for v in (i.exec_form() or i.args.split())]
    assert volumes == [variables["ICOCAL_STATE_DIR"]]
    state_directory = re.search(r"^StateDirectory=(\S+)$", UNIT.read_text(), re.MULTILINE)
    assert state_directory is not None
    assert variables["ICOCAL_STATE_DIR"] == f"/var/lib/{state_directory.group(1)}"


def test_every_icocal_variable_names_a_setting() -> None:
    known = env_variable_paths()
    for key in FINAL.env():
        if key.startswith("ICOCAL_"):
            assert key in known, f"ENV {key} sets no icocal setting"


def test_serves_the_shipped_config_file() -> None:
    entrypoint = FINAL.one("ENTRYPOINT").exec_form()
    cmd = FINAL.one("CMD").exec_form()
    assert entrypoint == ["icocal"]
    assert cmd is not None and cmd[:2] == ["serve", "--config"]
    copied = {c.args.split()[-1]: c.args.split()[0] for c in FINAL.all("COPY") if not c.flags}
    assert copied[cmd[2]] == "deploy/config/icocal.toml"
    assert cmd[2] == "/etc/icocal/icocal.toml"


def test_no_architecture_specific_steps() -> None:
    steps = " ".join(i.args for stage in PARSED.stages for i in stage.instructions)
    for word in ("amd64", "arm64", "aarch64", "x86_64", "armhf", "TARGETARCH", "--platform"):
        assert word not in steps, f"{word} in a build step: the image must build for any arch"
    assert all("platform" not in i.flags for s in PARSED.stages for i in s.instructions)
