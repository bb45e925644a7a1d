# syntax=docker/dockerfile:1
#
# icocal daemon image. Nothing here depends on the CPU architecture (every dependency
# ships manylinux wheels for x86_64 and aarch64), so one command builds both:
#
#   docker buildx build --platform linux/arm64,linux/amd64 -t icocal .
#
# Run it on a Raspberry Pi with the bus passed in and the HOST's numeric i2c group id
# (group names inside the image do not match the host's, so pass the number):
#
#   docker run -d --name icocal \
#     --device /dev/i2c-1 --group-add "$(getent group i2c | cut -d: -f3)" \
#     -v icocal-state:/var/lib/icocal \
#     -v /etc/icocal/icocal.toml:/etc/icocal/icocal.toml:ro \
#     -v /etc/icocal/tokens.toml:/run/secrets/icocal-tokens:ro \
#     -p 8155:8155 icocal
#
# The API listens on all interfaces inside the container, and icocal refuses to do
# that without an API token, so mount a token file (see docs/deploy.md). Never use
# --privileged: --device grants exactly the one character device.

ARG PYTHON_VERSION=3.11
ARG VENV=/opt/icocal/venv

# ---- builder: build the wheel and install it, with its dependencies, into a venv ----
FROM python:${PYTHON_VERSION}-slim AS builder
ARG VENV
ENV PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PYTHONDONTWRITEBYTECODE=1
WORKDIR /src
# Only what the package build reads, so edits to tests or docs keep the cache.
COPY pyproject.toml README.md ./
COPY service ./service
# The same steps as a plain `pip install .`, split so the venv holds no build tree:
# build icocal's wheel alone, then install it and its dependencies from the index.
# tests/deploy/test_install.py runs exactly these lines in a fresh venv.
RUN --mount=type=cache,target=/root/.cache/pip \
    python -m venv "$VENV" \
    && "$VENV/bin/pip" wheel --no-deps --wheel-dir dist . \
    && "$VENV/bin/pip" install dist/icocal-*.whl

# ---- final: the interpreter, the venv, an unprivileged user ----
FROM python:${PYTHON_VERSION}-slim
ARG VENV
# A fixed uid/gid so the state volume keeps its owner across rebuilds.
RUN groupadd --system --gid 10001 icocal \
    && useradd --system --uid 10001 --gid icocal --no-create-home \
       --home-dir /var/lib/icocal --shell /usr/sbin/nologin icocal \
    && install -d -o icocal -g icocal -m 0750 /var/lib/icocal \
    && install -d -m 0755 /etc/icocal
COPY --from=builder ${VENV} ${VENV}
# The example configuration holds the defaults; mount your own over it.
COPY deploy/config/icocal.toml /etc/icocal/icocal.toml
# Environment variables rank above the TOML file (icocal.settings), so these hold
# even if a mounted config says otherwise; the healthcheck reads the same port.
#   CREDENTIALS_DIRECTORY: where icocal looks for the `icocal-tokens` credential; a
#   Docker or compose secret of that name lands in /run/secrets.
ENV PATH="$VENV/bin:$PATH" \
    PYTHONUNBUFFERED=1 \
    ICOCAL_STATE_DIR=/var/lib/icocal \
    ICOCAL_SERVER__HOST=0.0.0.0 \
    ICOCAL_SERVER__PORT=8155 \
    CREDENTIALS_DIRECTORY=/run/secrets
VOLUME ["/var/lib/icocal"]
EXPOSE ${ICOCAL_SERVER__PORT}
USER icocal:icocal
WORKDIR /var/lib/icocal
# python:slim has no curl; urlopen raises (exit 1) on a refused connection or on the
# 503 that /v1/health answers while the daemon starts or stops.
HEALTHCHECK --interval=30s --timeout=5s --start-period=60s --retries=3 \
    CMD ["python", "-c", "import os, urllib.request; urllib.request.urlopen('http://127.0.0.1:' + os.environ['ICOCAL_SERVER__PORT'] + '/v1/health', timeout=4)"]
# icocal handles SIGTERM (docker stop) and shuts the workers and buses down in order.
STOPSIGNAL SIGTERM
ENTRYPOINT ["icocal"]
CMD ["serve", "--config", "/etc/icocal/icocal.toml"]
