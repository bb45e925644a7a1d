#!/usr/bin/env bash
# Install or upgrade icocal as a systemd service on Raspberry Pi OS (bookworm or later).
#
#   sudo deploy/install.sh [--enable-i2c] [--start] [--no-apt]
#
# Safe to run again: it upgrades the venv from this source tree, refreshes the unit
# and udev rule, and never overwrites /etc/icocal/icocal.toml or tokens.toml.
#
#   --enable-i2c   add dtparam=i2c_arm=on and a 400 kHz clock to the boot config
#                  if missing (takes effect after a reboot); otherwise only checked
#   --start        start the service now (an already running one is restarted anyway)
#   --no-apt       do not apt-get install python3-venv and i2c-tools
#   --destdir DIR  lay the files out under DIR instead of /, for packaging and tests;
#                  skips apt, accounts, modprobe, udevadm and systemctl
#   --no-venv      do not build or upgrade the venv under /opt/icocal
set -euo pipefail

SRC="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
PREFIX=/opt/icocal
UNIT=icocal.service
# Raspberry Pi OS bookworm ships Python 3.11; icocal needs at least that.
MIN_PYTHON=3.11
# I2C fast mode, the highest clock the MPU-9255 accepts (MPU-9255 product spec, I2C interface).
I2C_BAUDRATE=400000

destdir=""
enable_i2c=0
start=0
use_apt=1
build_venv=1

say() { printf 'install: %s\n' "$*"; }
warn() { printf 'install: WARNING: %s\n' "$*" >&2; }
die() {
    printf 'install: error: %s\n' "$*" >&2
    exit 1
}

while [ $# -gt 0 ]; do
    case "$1" in
    --enable-i2c) enable_i2c=1 ;;
    --start) start=1 ;;
    --no-apt) use_apt=0 ;;
    --no-venv) build_venv=0 ;;
    --destdir)
        [ $# -ge 2 ] || die "--destdir needs a directory"
        destdir="${2%/}"
        shift
        ;;
    -h | --help)
        sed -n '2,16p' "$0" | sed 's/^# \{0,1\}//'
        exit 0
        ;;
    *) die "unknown option '$1' (see --help)" ;;
    esac
    shift
done

# Only a real install touches the running system; a staged one just lays out files.
system=1
if [ -n "$destdir" ]; then
    system=0
    mkdir -p "$destdir"
elif [ "$(id -u)" -ne 0 ]; then
    die "run as root (sudo $0), or use --destdir DIR to stage the files"
fi

# install_file SOURCE TARGET MODE: copy only when the content differs, and say so.
install_file() {
    local source="$1" target="$destdir$2" mode="$3"
    if [ -f "$target" ] && cmp -s "$source" "$target"; then
        say "unchanged $2"
        return 0
    fi
    local verb="installed"
    [ -e "$target" ] && verb="updated"
    install -D -m "$mode" "$source" "$target"
    say "$verb $2"
}

# install_once SOURCE TARGET MODE: a file the administrator owns after the first run.
install_once() {
    local source="$1" target="$destdir$2" mode="$3"
    if [ -e "$target" ]; then
        say "kept    $2 (yours; the shipped version is $2.example)"
        install_file "$source" "$2.example" 0644
        return 0
    fi
    install -D -m "$mode" "$source" "$target"
    say "created $2"
}

# ---- packages ------------------------------------------------------------------------
if [ "$system" -eq 1 ] && [ "$use_apt" -eq 1 ]; then
    say "apt-get install python3-venv i2c-tools"
    # A fresh image's package lists may be empty or stale; offline, the install below
    # still works if the packages are cached or already there.
    apt-get update -qq || warn "apt-get update failed; trying the install with the lists at hand"
    apt-get install -y --no-install-recommends python3-venv i2c-tools >/dev/null
fi

# ---- accounts: the i2c group owns /dev/i2c-*, the icocal user runs the daemon ---------
if [ "$system" -eq 1 ]; then
    getent group i2c >/dev/null || { groupadd --system i2c && say "created group i2c"; }
    getent group icocal >/dev/null || { groupadd --system icocal && say "created group icocal"; }
    if id -u icocal >/dev/null 2>&1; then
        usermod --append --groups i2c icocal
        say "unchanged user icocal"
    else
        useradd --system --gid icocal --groups i2c --home-dir /var/lib/icocal \
            --no-create-home --shell /usr/sbin/nologin icocal
        say "created user icocal"
    fi
fi

# ---- the venv: same steps as the Dockerfile (wheel of this tree, then install it) ------
if [ "$build_venv" -eq 1 ]; then
    [ -z "$destdir" ] || die "--destdir needs --no-venv (a venv cannot be moved once built)"
    python3 -c "import sys; sys.exit(sys.version_info < tuple(map(int, '$MIN_PYTHON'.split('.'))))" ||
        die "python3 is $(python3 -V 2>&1); icocal needs Python $MIN_PYTHON or newer"
    venv="$PREFIX/venv"
    if [ ! -x "$venv/bin/python" ]; then
        python3 -m venv "$venv"
        say "created venv $venv"
    fi
    wheels="$(mktemp -d)"
    trap 'rm -rf "$wheels"' EXIT
    "$venv/bin/pip" --quiet wheel --no-deps --wheel-dir "$wheels" "$SRC"
    # The first install pulls in missing dependencies; the second replaces icocal even
    # when the version number did not change (an upgrade from a newer checkout).
    "$venv/bin/pip" --quiet install "$wheels"/icocal-*.whl
    "$venv/bin/pip" --quiet install --force-reinstall --no-deps "$wheels"/icocal-*.whl
    say "installed $("$venv/bin/icocal" --version) in $venv"
fi

# ---- files -----------------------------------------------------------------------------
install_file "$SRC/deploy/systemd/$UNIT" "/etc/systemd/system/$UNIT" 0644
install_file "$SRC/deploy/udev/60-icocal-i2c.rules" /etc/udev/rules.d/60-icocal-i2c.rules 0644
modules="$(mktemp)"
printf '# Written by icocal deploy/install.sh: /dev/i2c-* nodes at boot.\ni2c-dev\n' >"$modules"
install_file "$modules" /etc/modules-load.d/icocal.conf 0644
rm -f "$modules"
install_once "$SRC/deploy/config/icocal.toml" /etc/icocal/icocal.toml 0644
# An empty token list, readable by root only; systemd passes it in as a credential.
tokens="$(mktemp)"
cat >"$tokens" <<'EOF'
# API token hashes for icocal, passed to the service as the systemd credential
# icocal-tokens. Add the lines `icocal token new` prints, replacing the empty list.
[auth]
tokens = []
EOF
if [ -e "$destdir/etc/icocal/tokens.toml" ]; then
    say "kept    /etc/icocal/tokens.toml"
else
    install -D -m 0600 "$tokens" "$destdir/etc/icocal/tokens.toml"
    say "created /etc/icocal/tokens.toml (no tokens yet)"
fi
rm -f "$tokens"

# ---- boot configuration: the ARM I2C controller at 400 kHz -----------------------------
boot_config=""
for candidate in /boot/firmware/config.txt /boot/config.txt; do # bookworm, then older
    if [ -f "$destdir$candidate" ]; then
        boot_config="$candidate"
        break
    fi
done
# has_dtparam PARAM=VALUE: an uncommented dtparam line sets it (alone or in a list).
has_dtparam() {
    grep -Eq "^[[:space:]]*dtparam=([^#]*,)?$1([[:space:]]*,|[[:space:]]*$|[[:space:]]*#)" \
        "$destdir$boot_config"
}
if [ -z "$boot_config" ]; then
    warn "no /boot/firmware/config.txt or /boot/config.txt: not a Raspberry Pi? Enable I2C yourself"
else
    missing=()
    has_dtparam "i2c_arm=on" || missing+=("dtparam=i2c_arm=on")
    has_dtparam "i2c_arm_baudrate=$I2C_BAUDRATE" || missing+=("dtparam=i2c_arm_baudrate=$I2C_BAUDRATE")
    if [ "${#missing[@]}" -eq 0 ]; then
        say "unchanged $boot_config (I2C on at $I2C_BAUDRATE Hz)"
    elif [ "$enable_i2c" -eq 1 ]; then
        # [all] ends any conditional section ([pi4], [cm4], ...) the file ends with.
        printf '\n# Added by icocal deploy/install.sh\n[all]\n' >>"$destdir$boot_config"
        printf '%s\n' "${missing[@]}" >>"$destdir$boot_config"
        say "updated $boot_config: ${missing[*]} (reboot to apply)"
    else
        warn "$boot_config lacks ${missing[*]}; rerun with --enable-i2c or add it by hand, then reboot"
    fi
fi

# ---- activate ----------------------------------------------------------------------------
if [ "$system" -eq 1 ]; then
    modprobe i2c-dev || warn "could not load i2c-dev"
    if command -v udevadm >/dev/null; then
        udevadm control --reload-rules
        udevadm trigger --subsystem-match=i2c-dev --action=change
    fi
    # Earlier installs kept a compiled fit engine here; nothing reads it any more.
    rm -rf /var/cache/icocal/numba
    systemctl daemon-reload
    systemctl enable --quiet "$UNIT"
    systemctl try-restart "$UNIT" # an upgrade restarts a running daemon
    if [ "$start" -eq 1 ]; then
        systemctl start "$UNIT"
        say "started $UNIT (journalctl -u icocal -f to follow it)"
    else
        say "enabled $UNIT; edit /etc/icocal/icocal.toml, then: sudo systemctl start icocal"
    fi
    ls /dev/i2c-* >/dev/null 2>&1 || warn "no /dev/i2c-* yet: enable I2C and reboot"
fi
