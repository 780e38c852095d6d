"""Deployment pieces: the examples' fast mode, the systemd unit, the install script, sd_notify."""
import os
import pathlib
import re
import shutil
import socket
import subprocess
import sys

import pytest

from qavoid import pi
from qavoid.pi import sim
from qavoid.pi.systemd import Notifier
from pi_scripts.threadcheck import no_threads_left  # noqa: F401 (autouse: no thread outlives a test)

EXAMPLES = pathlib.Path(__file__).resolve().parent.parent / "examples" / "pi"
INSTALL = EXAMPLES / "install.sh"


def run(cmd, **kw):
    return subprocess.run(cmd, capture_output=True, text=True, timeout=60, **kw)


def test_stop_go_example_fast_mode_goes_stops_and_goes_again():
    out = run([sys.executable, str(EXAMPLES / "stop_go.py"), "--fast"])
    assert out.returncode == 0, out.stderr
    states = re.findall(r"\] (GO|STOP|FAULT) ", out.stdout)
    assert states == ["GO", "STOP", "GO"], out.stdout
    assert "shutdown: motors stopped -> pwm stopped -> gpio cleanup" in out.stdout


def test_run_policy_example_fast_mode_with_a_saved_model(tmp_path):
    from qavoid.mlpq import MLPQ
    model = tmp_path / "m.npz"
    MLPQ(1, 4, hidden=(8,), seed=1).save(model)
    out = run([sys.executable, str(EXAMPLES / "run_policy.py"), "--fast", "--model", str(model)])
    assert out.returncode == 0, out.stderr
    assert re.search(r"\d+ steps \(seconds\); actions driven: FORWARD \d+", out.stdout)
    assert "shutdown: motors stopped -> pwm stopped -> gpio cleanup" in out.stdout


def fake_app_dir(tmp_path):
    """A directory shaped like the checkout on the Pi: the source, and a venv python that exists."""
    app = tmp_path / "app"
    (app / ".venv" / "bin").mkdir(parents=True)
    (app / ".venv" / "bin" / "python").symlink_to(sys.executable)
    (app / "examples").symlink_to(EXAMPLES.parent)
    (app / "pyproject.toml").write_text("[project]\nname = 'qavoid'\n")
    return app


def unit_for(app):
    env = dict(os.environ, APP_DIR=str(app), RUN_USER="root")
    out = run(["bash", str(INSTALL), "--print-unit"], env=env)
    assert out.returncode == 0, out.stderr
    return out.stdout


def test_unit_has_the_restart_and_stop_settings():
    text = (EXAMPLES / "qavoid-stopgo.service").read_text()
    for line in ("Restart=on-failure", "KillSignal=SIGTERM", "Type=notify", "WatchdogSec=2",
                 "WantedBy=multi-user.target"):
        assert re.search(rf"^{re.escape(line)}$", text, re.M), line


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed")
def test_systemd_analyze_verify_accepts_the_installed_unit_and_rejects_a_broken_one(tmp_path):
    app = fake_app_dir(tmp_path)
    good = tmp_path / "qavoid-stopgo.service"
    good.write_text(unit_for(app))
    out = run(["systemd-analyze", "verify", str(good)])
    assert out.returncode == 0, out.stderr
    bad = tmp_path / "broken-stopgo.service"
    bad.write_text(good.read_text().replace(str(app / ".venv"), str(tmp_path / "no-venv")))
    out = run(["systemd-analyze", "verify", str(bad)])
    assert out.returncode != 0 and "not executable" in out.stderr


def test_install_script_makes_a_system_site_venv_and_installs_only_numpy_and_qavoid(tmp_path):
    assert run(["bash", "-n", str(INSTALL)]).returncode == 0
    app = fake_app_dir(tmp_path)
    env = dict(os.environ, APP_DIR=str(app), RUN_USER="pi", DRY_RUN="1")
    out = run(["bash", str(INSTALL)], env=env)
    assert out.returncode == 0, out.stderr
    cmds = [line[2:] for line in out.stdout.splitlines() if line.startswith("+ ")]
    assert f"python3 -m venv --system-site-packages {app}/.venv" in cmds
    pip = [c for c in cmds if " -m pip install" in c]
    assert pip == [f"{app}/.venv/bin/python -m pip install --upgrade numpy",
                   f"{app}/.venv/bin/python -m pip install --no-deps {app}"]
    assert "sudo systemctl enable --now qavoid-stopgo" in cmds
    assert f"ExecStart={app}/.venv/bin/python {app}/examples/pi/stop_go.py" in out.stdout
    assert "    User=pi" in out.stdout
    bad = run(["bash", str(INSTALL), "--bogus"], env=env)
    assert bad.returncode == 2 and "usage" in bad.stderr


def test_sd_notify_messages_reach_the_socket(tmp_path):
    path = str(tmp_path / "notify.sock")
    server = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    server.bind(path)
    server.settimeout(2)
    try:
        board = sim.Board(clock=sim.VirtualClock())
        pi.attach_sim_car(board)
        G = sim.make_gpio(board)
        w = pi.Wiring()
        sg = pi.StopGo(G, w.sensor(G), w.motors(G))
        sg.notifier = Notifier(env={"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "200000"}, clock=board.clock)
        sg.run(seconds=1.0)
        msgs = []
        server.setblocking(False)
        while True:
            try:
                msgs.append(server.recv(64).decode())
            except BlockingIOError:
                break
    finally:
        server.close()
    assert msgs[0] == "READY=1" and msgs[-1] == "STOPPING=1"
    n_watchdog = msgs.count("WATCHDOG=1")
    assert 9 <= n_watchdog <= 11          # one per 100 ms (half of WATCHDOG_USEC) over 1 s
    assert Notifier(env={}).send("READY=1") is False     # outside systemd: nothing happens
