"""The simulated board as today's kits meet it: kernel files for the script alone, Pi OS
bookworm and the Pi 5, rpi-lgpio's documented differences, a board that latches across killed
runs, a virtual clock that never freezes silently, and RPi.GPIO 0.7.1's signal and PWM quirks."""
import builtins
import io
import json
import math
import os
import pathlib
import re
import signal
import struct
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from pi_scripts.threadcheck import no_threads_left  # noqa: F401 (autouse: no thread outlives a test)
from qavoid import pi
from qavoid.pi import sim
from qavoid.pi.sim.board import Board

SCRIPTS = pathlib.Path(__file__).parent / "pi_scripts"
EXAMPLE = pathlib.Path(__file__).parent.parent / "examples" / "pi" / "stop_go.py"


def run_sim(*args, input=None, timeout=120):
    return subprocess.run([sys.executable, "-m", "qavoid.pi.sim", *map(str, args)], input=input,
                          capture_output=True, text=True, timeout=timeout, env=dict(os.environ))


# -- kernel files ------------------------------------------------------------------------------
def test_the_script_sees_the_boards_identity_and_never_the_hosts_files():
    board = Board(pi=4, system="bookworm")
    sim.install(board)
    try:
        with open("/proc/device-tree/system/linux,revision", "rb") as f:
            assert f.read() == struct.pack(">L", 0xC03114)
        with io.open("/proc/cpuinfo") as f:
            assert "Revision\t: c03114\n" in f.read()
        assert open("/proc/device-tree/model", "rb").read() == b"Raspberry Pi 4 Model B Rev 1.4\0"
        assert os.listdir("/sys/class/gpio") == ["export", "unexport", "gpiochip512"]
        assert not os.path.exists("/proc/device-tree/no-such-node")
        with pytest.raises(FileNotFoundError):     # RPi.GPIO's registers are simulated, not mapped
            open("/dev/gpiomem", "rb")
        with pytest.raises(PermissionError):
            open("/proc/cpuinfo", "w")
        assert open(__file__).readline().startswith('"""')      # other files are the real ones
    finally:
        sim.uninstall()
    assert builtins.open is io.open and builtins.open.__module__ in ("io", "_io")


def test_sysfs_export_direction_value_edge_drive_the_board():
    board = Board()
    sim.install(board)
    try:
        with open("/sys/class/gpio/export", "w") as f:
            f.write("17")
        with pytest.raises(OSError) as e:
            with open("/sys/class/gpio/export", "w") as f:
                f.write("17")
        assert e.value.errno == 16                            # EBUSY: already exported
        with open("/sys/class/gpio/gpio17/direction", "w") as f:
            f.write("high")
        assert board.pins[17].function == 0 and board.level(17) == 1
        with open("/sys/class/gpio/gpio17/value", "w") as f:
            f.write("0")
        assert board.level(17) == 0
        assert open("/sys/class/gpio/gpio17/value").read() == "0\n"
        with open("/sys/class/gpio/gpio17/edge", "w") as f:
            f.write("both")
        assert open("/sys/class/gpio/gpio17/edge").read() == "both\n"
        with open("/sys/class/gpio/unexport", "wb") as f:
            f.write(b"17")
        assert not os.path.isdir("/sys/class/gpio/gpio17")
    finally:
        sim.uninstall()


def test_on_kernel_6_6_the_bcm_number_is_not_a_sysfs_line_but_base_plus_it_is():
    board = Board(pi=3, system="bookworm")
    sim.install(board)
    try:
        with pytest.raises(OSError) as e:
            with open("/sys/class/gpio/export", "w") as f:
                f.write("17")
        assert e.value.errno == 22                            # EINVAL, as on Pi OS bookworm
        with open("/sys/class/gpio/export", "w") as f:
            f.write("529")
        assert os.path.isdir("/sys/class/gpio/gpio529")
    finally:
        sim.uninstall()


# -- Pi OS bookworm, the Pi 5, rpi-lgpio ----------------------------------------------------------
def test_rpi_gpio_edge_detection_fails_on_bookworm_but_polling_works():
    GPIO = sim.install(Board(system="bookworm"))
    GPIO.setmode(GPIO.BCM)
    GPIO.setup(17, GPIO.IN, pull_up_down=GPIO.PUD_UP)
    assert GPIO.input(17) == 1
    with pytest.raises(RuntimeError, match="^Failed to add edge detection$"):
        GPIO.add_event_detect(17, GPIO.FALLING)
    with pytest.raises(RuntimeError, match="^Error waiting for edge$"):
        GPIO.wait_for_edge(17, GPIO.FALLING, timeout=10)
    GPIO.cleanup()


def test_rpi_gpio_on_a_pi5_fails_at_the_first_setup_as_reported_by_users():
    GPIO = sim.install(Board(pi=5))
    GPIO.setmode(GPIO.BCM)
    with pytest.raises(RuntimeError, match="^Cannot determine SOC peripheral base address$"):
        GPIO.setup(17, GPIO.OUT)


def test_rpi_lgpio_differences_from_its_documentation():
    board = Board(pi=5)
    GPIO = sim.install(board, library="rpi-lgpio")
    assert GPIO.VERSION == "0.7.2" and GPIO.RPI_INFO["RAM"] == "4GB"
    GPIO.setmode(GPIO.BCM)
    GPIO.setup(26, GPIO.OUT, initial=None)                    # None accepted
    board.pins[2].function = 4                                # an alternate function (I2C)
    assert GPIO.gpio_function(2) == GPIO.IN                   # only IN or OUT
    p = GPIO.PWM(26, 1000)
    p.start(75)
    GPIO.setup(26, GPIO.IN)
    with pytest.raises(Exception, match="bad PWM micros") as e:
        p.stop()                                              # fails when next used
    assert type(e.value).__module__ == "lgpio" and type(e.value).__name__ == "error"
    GPIO.setup(26, GPIO.OUT)
    p.stop()
    GPIO.cleanup()


def bouncy_switch(board, bcm, changes_ms):
    """An input on ``bcm`` that toggles at the given times (ms), starting LOW."""
    sched = [(t / 1000.0, i % 2 == 0 and 1 or 0) for i, t in enumerate(changes_ms)]
    return sim.devices.SimInput(board, bcm, 0, sched)


@pytest.mark.parametrize("library, bounce_ms, expected_ms", [
    ("rpi.gpio", 3, [2.0]),             # first edge reported, the next within 3 ms dropped
    ("rpi-lgpio", 3, [7.2]),            # only the edge that stays 3 ms, reported 3 ms later
    ("rpi.gpio", 2, [2.0, 4.2]),        # the differences page's second chart
    ("rpi-lgpio", 2, [6.2]),
])
def test_debounce_follows_each_librarys_documented_charts(library, bounce_ms, expected_ms):
    board = Board(clock=sim.VirtualClock(tick_s=0.0))
    GPIO = sim.install(board, library=library)
    bouncy_switch(board, 5, [2, 2.5, 3, 3.5, 4.2])            # rising at 2, 3, 4.2; stable from 4.2
    GPIO.setmode(GPIO.BCM)
    GPIO.setup(5, GPIO.IN)
    seen = []
    GPIO.add_event_detect(5, GPIO.RISING, callback=lambda ch: seen.append(
        round((board.clock.peek() - board.t0) * 1000, 2)), bouncetime=bounce_ms)
    time.sleep(0.05)
    assert seen == expected_ms
    GPIO.cleanup()


def test_the_stop_go_example_runs_in_every_mode(tmp_path):
    for mode in (["--pi", 3], ["--pi", 4, "--os", "bookworm"], ["--pi", 4, "--os", "bookworm", "--gpio", "rpi-lgpio"],
                 ["--pi", 5, "--gpio", "rpi-lgpio"]):
        out = run_sim("--virtual-clock", "--reset-state", "--state", tmp_path / "s.json", *mode,
                      EXAMPLE, "--seconds", 8)
        assert out.returncode == 0, (mode, out.stderr)
        assert "STOP" in out.stdout and "GO" in out.stdout and "outputs left []" in out.stdout, mode


# -- a board that latches ---------------------------------------------------------------------
LATCH_SCRIPT = """
import sys, time, RPi.GPIO as GPIO
GPIO.setmode(GPIO.BCM)
GPIO.setwarnings(False)
GPIO.setup([17, 27, 22], GPIO.OUT, initial=GPIO.LOW)
p = GPIO.PWM(22, 50)
p.start(100)                         # a soft-PWM enable pin at 100 %: HIGH all the time
step = 0
while True:
    GPIO.output(17, step % 2)        # toggles: the kill lands at a random point
    GPIO.output(27, (step // 2) % 2)
    print(step, flush=True)
    step += 1
    time.sleep(0.001)
"""


@pytest.mark.parametrize("signame", ["SIGTERM", "SIGHUP", "SIGKILL"])
def test_a_killed_script_leaves_its_pins_as_they_were_for_the_next_run(tmp_path, signame, hangup_as_in_a_terminal):
    script = tmp_path / "latch.py"
    script.write_text(LATCH_SCRIPT)
    check = tmp_path / "check.py"
    check.write_text("import warnings, RPi.GPIO as GPIO\nGPIO.setmode(GPIO.BCM)\n"
                     "with warnings.catch_warnings(record=True) as w:\n"
                     "    warnings.simplefilter('always')\n    GPIO.setup(17, GPIO.IN)\n"
                     "print(len(w), [GPIO.gpio_function(c) for c in (17, 27, 22)])\n")
    rng = np.random.default_rng(5)
    state = tmp_path / "state.json"
    for trial in range(3):
        proc = subprocess.Popen([sys.executable, "-m", "qavoid.pi.sim", "--reset-state", "--state",
                                 str(state), str(script)], stdout=subprocess.PIPE, text=True,
                                env=dict(os.environ))
        n = int(rng.integers(3, 40))
        lines = [proc.stdout.readline() for _ in range(n)]
        proc.send_signal(getattr(signal, signame))
        # (not communicate(): it would skip what readline buffered); a child the signal did not
        # end is killed after 20 s, and the returncode check below names the signal
        bound = threading.Timer(20, proc.kill)
        bound.start()
        try:
            rest = proc.stdout.read()
        finally:
            bound.cancel()
            bound.join()
        proc.wait(timeout=20)
        assert proc.returncode == -getattr(signal, signame)   # killed: no cleanup ran
        last = int((lines + rest.split())[-1])               # the last step it printed
        board = Board()
        board.load_state(str(state))
        # the step after the last print may have written 17 already (it writes 17 first)
        assert board.pins[17].latch in (last % 2, (last + 1) % 2)
        assert board.pins[27].latch == (last // 2) % 2 or board.pins[17].latch == (last + 1) % 2
        assert board.pins[22].function == 0 and board.pins[22].latch == 1     # PWM 100 %: HIGH
        out = run_sim("--state", state, check)
        assert out.stdout.split()[0] == "1", out.stderr         # "already in use" for pin 17
        assert out.stdout.strip().endswith("[1, 0, 0]")         # 27 and 22 still outputs


def test_atexit_handlers_run_before_the_state_is_saved_and_the_report_printed(tmp_path):
    script = tmp_path / "atexit_cleanup.py"
    script.write_text("import atexit, RPi.GPIO as GPIO\nGPIO.setmode(GPIO.BCM)\n"
                      "GPIO.setup(17, GPIO.OUT, initial=GPIO.HIGH)\natexit.register(GPIO.cleanup)\n")
    state = tmp_path / "s.json"
    first = run_sim("--reset-state", "--state", state, "--report", script)
    assert first.returncode == 0, first.stderr
    assert json.loads(state.read_text())["pins"].get("17", [1])[0] == 1      # an input again
    again = run_sim("--state", state, script)
    assert "already in use" not in again.stderr


# -- the virtual clock never freezes silently ---------------------------------------------------
def test_a_busy_loop_that_calls_nothing_still_moves_virtual_time_and_says_why(tmp_path):
    script = tmp_path / "spin.py"
    script.write_text("import threading, time\nimport RPi.GPIO\nflag = []\n"
                      "threading.Timer(1.0, flag.append, (1,)).start()\nt0 = time.time()\n"
                      "while not flag:\n    pass\nprint(round(time.time() - t0, 1))\n")
    t0 = time.monotonic()
    out = run_sim("--virtual-clock", "--reset-state", script, timeout=60)
    assert out.returncode == 0 and out.stdout.strip() == "1.0"
    assert time.monotonic() - t0 < 20
    assert out.stderr.count("virtual time has stood still") == 1 and "spin.py:6" in out.stderr


def test_a_busy_rpi_gpio_line_follower_reaches_the_curve_on_the_virtual_clock():
    out = run_sim("--virtual-clock", "--reset-state", "--report", "--l298n", "in1=10,in2=9,in3=8,in4=7",
                  "--line", "pin=25,track=oval", SCRIPTS / "busy_line_rpigpio.py", 6, timeout=300)
    assert out.returncode == 0, out.stderr
    travelled = float(re.search(r"(-?[\d.]+) m along the line", out.stderr).group(1))
    off_cm = float(re.search(r"at most ([\d.]+) cm off", out.stderr).group(1))
    assert travelled > 0.6 and off_cm < 3.0


# -- RPi.GPIO 0.7.1's quirks ------------------------------------------------------------------
def test_wait_for_edge_keeps_waiting_through_a_signal_whose_handler_returns():
    board = Board(clock=sim.VirtualClock())
    GPIO = sim.install(board)
    sim.devices.SimInput(board, 5, 0, [(0.5, 1)])
    GPIO.setmode(GPIO.BCM)
    GPIO.setup(5, GPIO.IN)
    got = []
    old = signal.signal(signal.SIGUSR1, lambda s, f: got.append(board.clock.peek()))
    try:
        board.clock.every(0.2, lambda now: signal.raise_signal(signal.SIGUSR1) if not got else None)
        assert GPIO.wait_for_edge(5, GPIO.RISING, timeout=2000) == 5
        assert got and got[0] >= 0.5 - 1e-6           # the handler ran only after the wait
    finally:
        signal.signal(signal.SIGUSR1, old)
    GPIO.cleanup()


def test_wait_for_edge_restarts_its_timeout_after_a_signal_as_epoll_wait_does():
    board = Board(clock=sim.VirtualClock(tick_s=0.0))
    GPIO = sim.install(board)
    GPIO.setmode(GPIO.BCM)
    GPIO.setup(5, GPIO.IN)
    old = signal.signal(signal.SIGUSR1, lambda s, f: None)
    try:
        board.clock.every(0.3, lambda now: signal.raise_signal(signal.SIGUSR1) if now < 0.35 else None)
        t0 = board.clock.peek()
        assert GPIO.wait_for_edge(5, GPIO.RISING, timeout=500) is None
        assert board.clock.peek() - t0 == pytest.approx(0.8, abs=0.01)     # 0.3 s + a fresh 0.5 s
    finally:
        signal.signal(signal.SIGUSR1, old)
    GPIO.cleanup()


def test_ctrl_c_during_wait_for_edge_raises_once_the_edge_comes_as_in_0_7_1():
    board = Board(clock=sim.VirtualClock())
    GPIO = sim.install(board)
    sim.devices.SimInput(board, 5, 0, [(1.0, 1)])
    GPIO.setmode(GPIO.BCM)
    GPIO.setup(5, GPIO.IN)
    board.clock.every(0.25, lambda now: signal.raise_signal(signal.SIGINT) if now < 0.3 else None)
    with pytest.raises(KeyboardInterrupt):
        GPIO.wait_for_edge(5, GPIO.RISING)
    assert board.clock.peek() >= 1.0                  # not at 0.25 s: the wait went on to the edge
    GPIO.cleanup()


def test_a_failed_second_pwm_on_a_pin_stops_the_first():
    board = Board(clock=sim.VirtualClock())
    GPIO = sim.install(board)
    GPIO.setmode(GPIO.BCM)
    GPIO.setup(18, GPIO.OUT)
    first = GPIO.PWM(18, 50)
    first.start(100)
    assert board.level(18) == 1
    with pytest.raises(RuntimeError, match="A PWM object already exists for this GPIO channel"):
        GPIO.PWM(18, 49)
    assert board.level(18) == 0 and board.wave(18) is None      # its dealloc called pwm_stop
    again = GPIO.PWM(18, 49)                                    # allowed now, as in 0.7.1
    again.start(50)
    del first
    GPIO.cleanup()


# -- inputs from the command line ---------------------------------------------------------------
def test_button_and_input_options_drive_inputs_at_their_times(tmp_path):
    script = tmp_path / "inputs.py"
    script.write_text("import time, RPi.GPIO as GPIO\nGPIO.setmode(GPIO.BCM)\n"
                      "GPIO.setup(17, GPIO.IN, pull_up_down=GPIO.PUD_UP)\n"
                      "GPIO.setup(4, GPIO.IN, pull_up_down=GPIO.PUD_DOWN)\n"
                      "for t in (0.5, 1.05, 2.2, 3.2):\n    time.sleep(t - time.monotonic())\n"
                      "    print(GPIO.input(17), GPIO.input(4))\n"
                      "print(GPIO.wait_for_edge(17, GPIO.FALLING, timeout=5000), round(time.monotonic(), 2))\n")
    out = run_sim("--virtual-clock", "--reset-state", "--button", "17:1,4-4.5",
                  "--input", "4:0,t2=1,t3=z", script)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split("\n")[:5] == ["1 0", "0 0", "1 1", "1 0", "17 4.0"]
    bad = run_sim("--button", "17:soon", script)
    assert bad.returncode == 2 and "--button" in bad.stderr and "17:2,5-6.5" in bad.stderr


# -- faults and signals of the stop-go car ------------------------------------------------------
def test_a_nan_distance_is_a_fault_and_the_car_stops():
    board = Board(clock=sim.VirtualClock())
    GPIO = sim.install(board)
    d = {"m": 1.0}
    sim.SimHCSR04(board, 23, 24, distance=lambda t: d["m"])
    sensor = pi.HCSR04(GPIO, 23, 24)
    assert sensor.read().status == "ok"
    d["m"] = math.nan
    r = sensor.read()
    assert r.fault and r.status == "no_echo"
    gate = pi.SafetyGate()
    for _ in range(3):
        gate.update(pi.Reading(1.0, "ok", 0.0))
    assert gate.state == pi.GO
    assert gate.update(pi.Reading(math.nan, "ok", 0.0)) == pi.FAULT   # never "clear"
    GPIO.cleanup()


def test_a_late_second_signal_after_the_car_stopped_keeps_the_exit_status(tmp_path):
    proc = subprocess.Popen([sys.executable, "-m", "qavoid.pi.sim", "--reset-state", "--state",
                             str(tmp_path / "s.json"), str(EXAMPLE), "--seconds", "30"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=dict(os.environ))
    deadline = time.monotonic() + 30
    line = ""
    while "GO" not in line and time.monotonic() < deadline:
        line = proc.stdout.readline()
    proc.send_signal(signal.SIGTERM)
    while "shutdown:" not in line and time.monotonic() < deadline:
        line = proc.stdout.readline()
    proc.send_signal(signal.SIGTERM)              # after run() returned: the car is stopped
    rest = proc.stdout.read()                     # (communicate() would skip what readline buffered)
    err = proc.stderr.read()
    proc.wait(timeout=30)
    assert proc.returncode == 0, err
    assert "outputs left []" in rest


def test_rpi_gpio_own_test_suite_passes_in_full_on_both_clocks(tmp_path):
    """RPi.GPIO's test/test.py (from its source; not part of this repository): set
    QAVOID_RPIGPIO_TEST to its path. Loopback 16 -> 22 (BCM 23 -> 25) is wired on the command line."""
    path = os.environ.get("QAVOID_RPIGPIO_TEST")
    if not path or not os.path.exists(path):
        pytest.skip("set QAVOID_RPIGPIO_TEST to RPi.GPIO's test/test.py (not shipped here) to run it")
    for clock, attempts in (([], 3), (["--virtual-clock"], 1)):
        # in real time its testWaitForEdgeInLoop has a 120 ms budget, which a loaded machine can
        # miss by a millisecond (a plain threading.Timer is as late there): up to 3 tries; on the
        # virtual clock timing cannot fail, so one
        for attempt in range(attempts):
            out = run_sim(*clock, "--reset-state", "--state", tmp_path / "s.json", "--wire", "23=25",
                          path, "--non_interactive", input="y\ny\n", timeout=600)
            if out.returncode == 0:
                break
        assert out.returncode == 0, out.stderr[-3000:]
        assert re.search(r"Ran 36 tests .*\n\nOK \(skipped=3\)", out.stderr), out.stderr[-2000:]


def test_the_chapters_commands_for_today_s_pi_os_print_what_it_shows():
    pytest.importorskip("gpiozero", reason="gpiozero is in the dev extra (pip install -e .[dev])")
    root = pathlib.Path(__file__).parent.parent
    text = (root / "docs" / "06-raspberry-pi.md").read_text()
    block = re.search(r"### A Pi 4 or Pi 5 on today's Raspberry Pi OS.*?```console\n(.*?)```",
                      text, re.S).group(1)
    runs = re.findall(r"^\$ python -m qavoid\.pi\.sim (.*)\n((?:[^$].*\n)*)", block, re.M)
    assert len(runs) == 2
    for command, shown in runs:
        out = subprocess.run([sys.executable, "-W", "ignore::Warning", "-m", "qavoid.pi.sim",
                              "--reset-state", *command.split()], capture_output=True, text=True,
                             timeout=120, cwd=root, env=dict(os.environ))
        assert out.returncode == 0, (command, out.stderr)
        for line in shown.splitlines():
            assert line in out.stdout.splitlines(), (command, line, out.stdout)


def test_gpiozero_callbacks_on_bookworm_with_rpi_gpio_fail_as_on_the_real_board():
    pytest.importorskip("gpiozero", reason="gpiozero is in the dev extra (pip install -e .[dev])")
    out = run_sim("--pi", 4, "--os", "bookworm", "--virtual-clock", "--reset-state", "--button", "2:1",
                  SCRIPTS / "gpiozero_button.py")
    assert out.returncode == 1 and "RuntimeError: Failed to add edge detection" in out.stderr


def test_a_real_clock_read_long_after_an_echo_edge_warns_that_the_reading_is_unreliable():
    board = Board()                                   # real time
    GPIO = sim.make_gpio(board)
    sonar = sim.SimHCSR04(board, 23, 24, distance=1.0)
    GPIO.setmode(GPIO.BCM)
    GPIO.setup(23, GPIO.OUT, initial=GPIO.LOW)
    GPIO.setup(24, GPIO.IN)
    GPIO.output(23, GPIO.HIGH)
    time.sleep(20e-6)
    GPIO.output(23, GPIO.LOW)
    assert GPIO.input(24) == 0                        # ECHO rises 430 us after the trigger
    time.sleep(0.005)                                 # "descheduled" for 5 ms
    with pytest.warns(RuntimeWarning, match=r"HC-SR04 echo=24: the script read ECHO \d+\.\d ms after") as w:
        GPIO.input(24)
    assert str(w[0].filename) == __file__             # pointed at the caller, not the simulator
    assert len(sonar.late_reads) == 1 and sonar.late_reads[0][1] > 0.004
    GPIO.cleanup()


@pytest.mark.parametrize("args, message", [
    (["--pi", 5, "--os", "bullseye"], "bullseye does not run on a Pi 5 (the Pi 5 needs bookworm)"),
    (["--input", "4:2"], "argument --input: level '2' is not 0, 1 or z (not driven)"),
    (["--input", "4:0,2=1"], "bad item '2=1' in '4:0,2=1'; expected tSECONDS=LEVEL"),
    (["--button", "17:3,2"], "--button 17: presses must be (down, up)"),
    (["--gpio", "lgpio"], "argument --gpio: invalid choice: 'lgpio'"),
])
def test_bad_board_and_input_options_name_the_problem(tmp_path, args, message):
    script = tmp_path / "noop.py"
    script.write_text("")
    out = run_sim(*args, script)
    assert out.returncode in (1, 2) and message in out.stderr, out.stderr
