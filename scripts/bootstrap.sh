# Sourced by scripts/demo and scripts/test: make .venv and install icocal into it.
# Re-installs only when pyproject.toml (or the client's) changed since the last install.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="${ICOCAL_VENV:-$ROOT/.venv}"
PY="${PYTHON:-python3}"

if ! "$PY" -c 'import sys; sys.exit(sys.version_info < (3, 11))' 2>/dev/null; then
    echo "bootstrap: icocal needs Python 3.11 or newer; '$PY' is $("$PY" --version 2>&1)." >&2
    echo "bootstrap: set PYTHON=/path/to/python3.11 (or newer) and run again." >&2
    exit 2
fi
if [ ! -x "$VENV/bin/pip" ]; then
    # A half-made venv (e.g. python3-venv missing on Debian) would fail every later run.
    rm -rf "$VENV"
    echo "bootstrap: creating virtual environment in $VENV" >&2
    if ! "$PY" -m venv "$VENV"; then
        rm -rf "$VENV"
        echo "bootstrap: '$PY -m venv' failed; on Debian/Ubuntu install python3-venv." >&2
        exit 2
    fi
    "$VENV/bin/python" -m pip install --quiet --upgrade pip
fi

stamp="$VENV/.icocal-installed"
want="$(for f in "$ROOT/pyproject.toml" "$ROOT/clients/python/pyproject.toml"; do
    if [ -f "$f" ]; then cat "$f"; fi; done | sha256sum | cut -d' ' -f1)"
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
    echo "bootstrap: installing icocal and its dependencies" >&2
    extra=()
    if [ -f "$ROOT/clients/python/pyproject.toml" ]; then
        extra=(-e "$ROOT/clients/python")
    fi
    "$VENV/bin/python" -m pip install --quiet -e "$ROOT[dev]" "${extra[@]}"
    echo "$want" > "$stamp"
fi
# The MQTT tests start their own Mosquitto brokers (tests/mqtt/broker.py); a fresh
# Debian or Ubuntu machine (CI's) gets it from the distribution.
if ! command -v mosquitto >/dev/null 2>&1 && [ ! -x /usr/sbin/mosquitto ]; then
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
        echo "bootstrap: installing mosquitto (the broker the MQTT tests start)" >&2
        apt-get update -qq >/dev/null
        DEBIAN_FRONTEND=noninteractive apt-get install -y -qq mosquitto >/dev/null
    else
        echo "bootstrap: mosquitto is missing and the MQTT tests need it;" \
            "install it (sudo apt-get install mosquitto)" >&2
    fi
fi
export PATH="$VENV/bin:$PATH"

# The dashboard's browser tests (tests/dashboard) drive Debian's chromium through Playwright,
# which cannot download a browser of its own here. Only the test command needs it.
if [ "$(basename "$0")" = "test" ] && ! command -v chromium >/dev/null 2>&1; then
    if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null 2>&1; then
        echo "bootstrap: installing chromium for the dashboard's browser tests" >&2
        apt-get update -qq >/dev/null
        DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null
    else
        echo "bootstrap: no chromium; the dashboard's browser tests will skip" \
             "(as root: apt-get install chromium)" >&2
    fi
fi
