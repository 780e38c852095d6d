#!/usr/bin/env bash
# Install qavoid and the stop-go service on Raspberry Pi OS (Bookworm or Bullseye).
#
#   cd ~/qavoid && bash examples/pi/install.sh          # install, enable and start the service
#   bash examples/pi/install.sh --no-service            # only the venv (run the examples by hand)
#   bash examples/pi/install.sh --print-unit            # show the unit it would install, change nothing
#   bash examples/pi/install.sh --print-gpio-package    # which RPi.GPIO package it would install
#   DRY_RUN=1 bash examples/pi/install.sh               # print every command instead of running it
#
# What it does:
#   1. apt: python3-venv and the package that provides `import RPi.GPIO` here: python3-rpi.gpio
#      (RPi.GPIO 0.7.1) on a Pi 1-4 with a kernel before 6.6; python3-rpi-lgpio (rpi-lgpio, the
#      drop-in over lgpio) on a Pi 5 (RPi.GPIO fails there: "Cannot determine SOC peripheral base
#      address") or a kernel >= 6.6 (RPi.GPIO's edge detection fails there: "Failed to add edge
#      detection"); the two cannot be installed together, so the other one is removed. Set
#      GPIO_PKG to choose yourself; PI_MODEL and KERNEL override what is read from the board
#      (/proc/device-tree/model, uname -r), for a dry run elsewhere;
#   2. a venv in $APP_DIR/.venv *with --system-site-packages*, so it sees the apt RPi.GPIO;
#   3. pip: numpy and qavoid only (qavoid with --no-deps: the car needs neither pygame nor
#      matplotlib);
#   4. the systemd unit examples/pi/qavoid-stopgo.service with this user and path, enabled.
set -euo pipefail

APP_DIR="${APP_DIR:-$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)}"
RUN_USER="${RUN_USER:-${SUDO_USER:-$(id -un)}}"
PI_MODEL="${PI_MODEL:-$(tr -d '\0' < /proc/device-tree/model 2>/dev/null || echo unknown)}"
KERNEL="${KERNEL:-$(uname -r)}"

gpio_package() {
    # rpi-lgpio on a Pi 5 or on kernel 6.6 and later; RPi.GPIO 0.7.1 otherwise
    local major minor
    major="${KERNEL%%.*}"; minor="${KERNEL#*.}"; minor="${minor%%[!0-9]*}"
    case "$PI_MODEL" in
        *"Raspberry Pi 5"*) echo python3-rpi-lgpio; return ;;
    esac
    if [ "${major:-0}" -gt 6 ] || { [ "${major:-0}" -eq 6 ] && [ "${minor:-0}" -ge 6 ]; }; then
        echo python3-rpi-lgpio
    else
        echo python3-rpi.gpio
    fi
}
GPIO_PKG="${GPIO_PKG:-$(gpio_package)}"
case "$GPIO_PKG" in
    python3-rpi-lgpio) OTHER_PKG=python3-rpi.gpio ;;
    *) OTHER_PKG=python3-rpi-lgpio ;;
esac
VENV="$APP_DIR/.venv"
SERVICE="qavoid-stopgo"
UNIT_SRC="$APP_DIR/examples/pi/$SERVICE.service"
UNIT_DST="/etc/systemd/system/$SERVICE.service"

run() {
    if [ -n "${DRY_RUN:-}" ]; then
        printf '+ %s\n' "$*"
    else
        "$@"
    fi
}

unit_text() {
    # the unit in the repository is written for user "pi" in /home/pi/qavoid
    sed -e "s#/home/pi/qavoid#${APP_DIR}#g" -e "s#^User=pi\$#User=${RUN_USER}#" "$UNIT_SRC"
}

case "${1:-}" in
    --print-unit) unit_text; exit 0 ;;
    --print-gpio-package) echo "$GPIO_PKG"; exit 0 ;;
    --no-service|"") ;;
    *) echo "usage: $0 [--no-service | --print-unit | --print-gpio-package]" >&2; exit 2 ;;
esac

if [ ! -f "$APP_DIR/pyproject.toml" ]; then
    echo "error: $APP_DIR does not look like the qavoid source (no pyproject.toml); set APP_DIR" >&2
    exit 1
fi

echo "== 1/4 system packages ($GPIO_PKG on $PI_MODEL, kernel $KERNEL)"
run sudo apt-get update
run sudo apt-get remove -y "$OTHER_PKG" || true     # both provide RPi.GPIO: only one may be there
run sudo apt-get install -y python3-venv python3-pip "$GPIO_PKG"
run sudo usermod -aG gpio "$RUN_USER"

echo "== 2/4 venv with system site packages: $VENV"
run python3 -m venv --system-site-packages "$VENV"

echo "== 3/4 numpy and qavoid"
run "$VENV/bin/python" -m pip install --upgrade numpy
run "$VENV/bin/python" -m pip install --no-deps "$APP_DIR"
run "$VENV/bin/python" -c "import RPi.GPIO, qavoid.pi; print('GPIO backend:', qavoid.pi.gpio('real').VERSION)"

if [ "${1:-}" = "--no-service" ]; then
    echo "done. Try: $VENV/bin/python $APP_DIR/examples/pi/stop_go.py --seconds 10"
    exit 0
fi

echo "== 4/4 systemd service $SERVICE"
if [ -n "${DRY_RUN:-}" ]; then
    printf '+ write %s:\n' "$UNIT_DST"
    unit_text | sed 's/^/    /'
else
    unit_text | sudo tee "$UNIT_DST" > /dev/null
fi
run sudo systemctl daemon-reload
run sudo systemctl enable --now "$SERVICE"
echo "done. Follow the log with: journalctl -u $SERVICE -f    stop it with: sudo systemctl stop $SERVICE"
