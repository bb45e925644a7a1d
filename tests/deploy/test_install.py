"""Run the Dockerfile's build steps in a fresh venv here, then run the result as the image would.

No container engine runs on these machines, so the builder stage's COPY and RUN lines are
replayed on the host: the build context is copied as the COPY lines say, each RUN line runs
under /bin/sh with the stage's ARG and ENV values (the venv path pointed into tmp_path).
pip's own cache is reused, so this takes well under a minute once the cache is warm.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest

from icocal.api.tokens import generate_token, hash_token, toml_snippet
from icocal.settings import TOKENS_CREDENTIAL
from tests.deploy import dockerfile
from tests.deploy.paths import DOCKERFILE, ROOT

pytestmark = pytest.mark.slow

PARSED = dockerfile.parse(DOCKERFILE)
STEP_TIMEOUT_S = 240


def host_environment(tmp_path: Path) -> dict[str, str]:
    """This process's environment without the dev venv, with `python` = the base interpreter."""
    env = {
        k: v
        for k, v in os.environ.items()
        if k not in {"VIRTUAL_ENV", "PYTHONPATH", "PYTHONHOME"} and not k.startswith("ICOCAL_")
    }
    shim = tmp_path / "shim"
    shim.mkdir(exist_ok=True)
    # A wrapper (not a symlink), so the venv records the real interpreter as its home.
    (shim / "python").write_text(
        f'#!/bin/sh\nexec "{getattr(sys, "_base_executable", sys.executable)}" "$@"\n'
    )
    (shim / "python").chmod(0o755)
    env["PATH"] = f"{shim}{os.pathsep}{env.get('PATH', '')}"
    return env


def replay_builder(tmp_path: Path) -> Path:
    """Lay out the build context and run the builder stage; returns the venv it made."""
    builder = PARSED.stage("builder")
    workdir = tmp_path / "src"  # stands for the stage's WORKDIR
    keywords = [i.keyword for i in builder.instructions]
    assert keywords.index("WORKDIR") < keywords.index("COPY")
    venv = tmp_path / "venv"
    variables = {**PARSED.global_args, "VENV": str(venv)}
    env = host_environment(tmp_path) | builder.env() | {"VENV": str(venv)}
    for instruction in builder.instructions:
        if instruction.keyword == "COPY":
            assert not instruction.flags, "the builder copies from the build context only"
            *sources, target = instruction.args.split()
            destination = workdir / target
            for source in sources:
                origin = ROOT / source
                if origin.is_dir():
                    shutil.copytree(
                        origin, destination, ignore=shutil.ignore_patterns("__pycache__")
                    )
                else:
                    destination.mkdir(parents=True, exist_ok=True)
                    shutil.copy2(origin, destination / origin.name)
        elif instruction.keyword == "RUN":
            # --mount=type=cache only speeds up a container build; pip's cache is used here.
            assert set(instruction.flags) <= {"mount"}
            assert "${" not in dockerfile.expand(instruction.args, variables | env)
            result = subprocess.run(
                ["/bin/sh", "-c", instruction.args],
                cwd=workdir,
                env=env,
                capture_output=True,
                text=True,
                timeout=STEP_TIMEOUT_S,
                check=False,
            )
            assert result.returncode == 0, f"RUN failed:\n{result.stdout}\n{result.stderr}"
    return venv


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def healthcheck(argv: list[str], env: dict[str, str]) -> int:
    return subprocess.run(argv, env=env, capture_output=True, timeout=20, check=False).returncode


def test_the_image_build_steps_install_a_working_daemon(tmp_path: Path) -> None:
    venv = replay_builder(tmp_path)
    icocal = venv / "bin" / "icocal"

    # A wheel install, not a link back into the source tree.
    where = subprocess.run(
        [venv / "bin" / "python", "-c", "import icocal; print(icocal.__file__)"],
        capture_output=True, text=True, check=True, cwd=tmp_path,
    )  # fmt: skip
    assert Path(where.stdout.strip()).is_relative_to(venv)

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    version = subprocess.run([icocal, "--version"], capture_output=True, text=True, check=True)
    assert version.stdout.split() == ["icocal", project["version"]]

    scan = subprocess.run(
        [icocal, "scan", "--simulate", "2", "--json"], capture_output=True, text=True, check=True
    )
    devices = json.loads(scan.stdout)
    assert [d["id"] for d in devices] == ["i2c-1/0x68", "i2c-1/0x69"]  # AD0 low and high
    assert {d["status"] for d in devices} == {"ok"}
    assert {d["chip"] for d in devices} == {"MPU-9255"}

    run_like_the_final_stage(tmp_path, venv)


def run_like_the_final_stage(tmp_path: Path, venv: Path) -> None:
    """ENTRYPOINT + CMD with the image's ENV, the shipped config and a token secret."""
    final = PARSED.final
    variables = {**PARSED.global_args, "VENV": str(venv), "PATH": os.environ["PATH"]}
    image_env = {k: dockerfile.expand(v, variables) for k, v in final.env().items()}
    secrets = tmp_path / "secrets"
    secrets.mkdir()
    token = generate_token()
    (secrets / TOKENS_CREDENTIAL).write_text(toml_snippet("probe", hash_token(token), ["reader"]))
    port = free_port()
    env = host_environment(tmp_path) | image_env
    env |= {
        "CREDENTIALS_DIRECTORY": str(secrets),  # image: /run/secrets
        "ICOCAL_STATE_DIR": str(tmp_path / "state"),  # image: the volume
        "ICOCAL_SERVER__PORT": str(port),
        "ICOCAL_SIMULATION__DEVICES": "2",  # no I2C hardware on this machine
    }
    assert env["PATH"].startswith(f"{venv}/bin"), "the image puts the venv first on PATH"

    # COPY targets stand for the files the image ships at those paths.
    shipped = {}
    for copy in final.all("COPY"):
        if not copy.flags:
            source, target = copy.args.split()
            shipped[target] = str(ROOT / source)
    entrypoint = final.one("ENTRYPOINT").exec_form() or []
    cmd = final.one("CMD").exec_form() or []
    argv = [shipped.get(word, word) for word in [*entrypoint, *cmd]]
    check_argv = json.loads(final.one("HEALTHCHECK").args.removeprefix("CMD").strip())

    assert healthcheck(check_argv, env) != 0, "the healthcheck passed with no daemon running"
    daemon = subprocess.Popen(
        argv, env=env, cwd=tmp_path, stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 60
        while healthcheck(check_argv, env) != 0:
            assert daemon.poll() is None, f"the daemon exited:\n{daemon.communicate()[0]}"
            assert time.monotonic() < deadline, "the healthcheck never passed"
            time.sleep(0.5)
        daemon.terminate()  # STOPSIGNAL SIGTERM, as `docker stop` sends
        output, _ = daemon.communicate(timeout=30)
        # uvicorn re-raises the signal after its graceful shutdown; systemd and Docker
        # count death by SIGTERM as a clean stop.
        assert daemon.returncode in (0, -signal.SIGTERM), output
        assert "Application shutdown complete" in output
    finally:
        if daemon.poll() is None:
            daemon.kill()
            daemon.wait()
