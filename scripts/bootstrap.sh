# Sourced by scripts/demo and scripts/test: make .venv and install icocal into it.
# Re-installs only when pyproject.toml (or the client's) changed since the last install.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="${ICOCAL_VENV:-$ROOT/.venv}"
PY="${PYTHON:-python3}"

if [ ! -x "$VENV/bin/python" ]; then
    echo "bootstrap: creating virtual environment in $VENV" >&2
    "$PY" -m venv "$VENV"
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
export PATH="$VENV/bin:$PATH"
