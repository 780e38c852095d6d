#!/usr/bin/env bash
# Install qavoid and the stop-go service on Raspberry Pi OS (Bookworm or Bullseye).
#
#   cd ~/qavoid && bash examples/pi/install.sh          # install, enable and start the service
#   bash examples/pi/install.sh --no-service            # only the venv (run the examples by hand)
#   bash examples/pi/install.sh --print-unit            # show the unit it would install, change nothing
#   DRY_RUN=1 bash examples/pi/install.sh               # print every command instead of running it
#
# What it does:
#   1. apt: python3-venv and RPi.GPIO from Raspberry Pi OS (python3-rpi.gpio; set
#      GPIO_PKG=python3-rpi-lgpio for the drop-in that works with edge detection on kernel >= 6.6);
#   2. a venv in $APP_DIR/.venv *with --system-site-packages*, so it sees the apt RPi.GPIO;
#   3. pip: numpy and qavoid only (qavoid with --no-deps: the car needs neither pygame nor
#      matplotlib);
#   4. the systemd unit examples/pi/qavoid-stopgo.service with this user and path, enabled.
set -euo pipefail

APP_DIR="${APP_DIR:-$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)}"
RUN_USER="${RUN_USER:-${SUDO_USER:-$(id -un)}}"
GPIO_PKG="${GPIO_PKG:-python3-rpi.gpio}"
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
    --no-service|"") ;;
    *) echo "usage: $0 [--no-service | --print-unit]" >&2; exit 2 ;;
esac

if [ ! -f "$APP_DIR/pyproject.toml" ]; then
    echo "error: $APP_DIR does not look like the qavoid source (no pyproject.toml); set APP_DIR" >&2
    exit 1
fi

echo "== 1/4 system packages ($GPIO_PKG)"
run sudo apt-get update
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
