"""gpiozero scripts, unmodified, under ``python -m qavoid.pi.sim``: LED, Button, DistanceSensor,
Robot and PWMOutputDevice in the style of gpiozero's documentation, and the board-identity files
gpiozero reads. Expected values are worked out by hand from the scripts' own timings."""
import os
import pathlib
import re
import signal
import subprocess
import sys
import time

import pytest

from pi_scripts.threadcheck import no_threads_left  # noqa: F401 (autouse: no thread outlives a test)

pytest.importorskip("gpiozero", reason="gpiozero is in the dev extra (pip install -e .[dev])")

SCRIPTS = pathlib.Path(__file__).parent / "pi_scripts"
WIRING = ["--virtual-clock", "--reset-state", "--report"]
# gpiozero's two local pin factories: RPi.GPIO (the simulated RPi.GPIO 0.7.1), and lgpio (the
# simulated lgpio that comes with rpi-lgpio, gpiozero's first choice when it imports)
FACTORIES = pytest.mark.parametrize("library", ["rpi.gpio", "rpi-lgpio"])


def run_sim(*args, input=None, timeout=120):
    env = dict(os.environ)
    env.pop("GPIOZERO_PIN_FACTORY", None)           # no help from the environment
    return subprocess.run([sys.executable, "-W", "ignore::Warning", "-m", "qavoid.pi.sim",
                           *map(str, args)], input=input, capture_output=True, text=True,
                          timeout=timeout, env=env)


@FACTORIES
def test_gpiozero_led_blinks_with_no_environment_variable_and_no_patch(library):
    out = run_sim(*WIRING, "--gpio", library, SCRIPTS / "gpiozero_led.py")
    assert out.returncode == 0, out.stderr
    # on 0.5 s, then three blinks of 0.1 s on / 0.2 s off: 1.4 s
    assert out.stdout.strip() == "lit=False after 1.40 s"
    writes = re.search(r"gpio 17: (\d+) writes, (\d+) HIGH, last LOW", out.stderr)
    assert writes and int(writes.group(2)) == 4          # on() and three blinks


@FACTORIES
def test_gpiozero_button_sees_a_press_from_the_command_line(library):
    out = run_sim(*WIRING, "--gpio", library, "--button", "2:1.5-2.5", SCRIPTS / "gpiozero_button.py")
    assert out.returncode == 0, out.stderr
    assert "pressed at 1.50 s" in out.stdout
    # when_pressed ran once; when_released switched the LED off again; released at the end
    assert "presses [1.5] held now False led False" in out.stdout


@FACTORIES
def test_gpiozero_distance_sensor_reads_the_simulated_distance(library):
    out = run_sim(*WIRING, "--gpio", library, "--hcsr04", "trig=23,echo=24,distance_cm=42", SCRIPTS / "gpiozero_distance.py")
    assert out.returncode == 0, out.stderr
    readings = [float(x) for x in re.findall(r"distance ([\d.]+) cm", out.stdout)]
    assert len(readings) == 3 and all(abs(r - 42.0) <= 0.5 for r in readings), readings


@FACTORIES
def test_gpiozero_robot_drives_the_kit_robot_at_half_speed(library):
    out = run_sim(*WIRING, "--gpio", library, "--l298n", "in1=10,in2=9,in3=8,in4=7", "--line", "pin=25,track=oval",
                  SCRIPTS / "gpiozero_robot.py", 2)
    assert out.returncode == 0, out.stderr
    assert "left_motor=0.5, right_motor=0.5" in out.stdout
    travelled = float(re.search(r"([\d.]+) m along the line", out.stderr).group(1))
    # 0.3 m/s full speed x 0.5 x 2 s = 0.30 m, less the 50 ms motor time constant's lag (~7 mm)
    assert 0.28 <= travelled <= 0.30, travelled


@FACTORIES
def test_gpiozero_pwm_output_device_sets_the_duty_cycles_in_order(library):
    out = run_sim(*WIRING, "--gpio", library, SCRIPTS / "gpiozero_pwm.py")
    assert out.returncode == 0, out.stderr
    assert "value 0.75 frequency 100" in out.stdout
    assert "pwm 18: 100 Hz 0% -> 100 Hz 25% -> 100 Hz 75% -> 100 Hz 0% -> stopped" in out.stderr


@pytest.mark.parametrize("pi, model, library, factory", [
    (3, "3B", "rpi.gpio", "RPiGPIOFactory"), (4, "4B", "rpi.gpio", "RPiGPIOFactory"),
    (3, "3B", "rpi-lgpio", "LGPIOFactory"), (4, "4B", "rpi-lgpio", "LGPIOFactory"),
    (5, "5B", "rpi-lgpio", "LGPIOFactory")])       # (RPi.GPIO on a Pi 5: the next test)
def test_gpiozero_learns_the_simulated_model_from_the_kernel_files(tmp_path, pi, model, library, factory):
    script = tmp_path / "which.py"
    script.write_text("from gpiozero import Device, LED\nLED(17)\n"
                      "print(Device.pin_factory.board_info.model, type(Device.pin_factory).__name__)\n")
    out = run_sim("--reset-state", "--pi", pi, "--gpio", library, script)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == [model, factory]


def test_gpiozero_on_a_pi5_with_rpi_gpio_fails_as_on_the_real_board(tmp_path):
    script = tmp_path / "led.py"
    script.write_text("from gpiozero import LED\nLED(17)\n")
    out = run_sim("--reset-state", "--pi", 5, script)
    assert out.returncode == 1
    assert "RuntimeError: Cannot determine SOC peripheral base address" in out.stderr


def test_gpiozero_busy_loop_line_follower_drives_along_the_line_as_virtual_time_follows_real_time():
    """CamJam's GPIO Zero pattern: callbacks set a flag that a busy loop polls, calling nothing
    the clock sees; the simulator warns once and lets virtual time follow real time, so the car
    drives along the line. How far it gets in 6 s of real time depends on the CPU the busy loop
    and the simulator's threads get: 0.75 m on an idle machine, a third of that on a busy one."""
    out = run_sim("--virtual-clock", "--reset-state", "--report", "--l298n", "in1=10,in2=9,in3=8,in4=7",
                  "--line", "pin=25,track=oval", SCRIPTS / "busy_line_gpiozero.py", 6)
    assert out.returncode == 0, out.stderr
    assert out.stderr.count("virtual time has stood still") == 1
    assert "busy_line_gpiozero.py:" in out.stderr and "time.sleep(0.01)" in out.stderr
    travelled = float(re.search(r"(-?[\d.]+) m along the line", out.stderr).group(1))
    assert travelled > 0.1        # moving: virtual time went on while the loop polled


@FACTORIES
def test_gpiozero_recipe_ending_in_pause_runs_on_the_virtual_clock_until_ctrl_c(library):
    """The documentation's Button/LED recipe, ``pause()`` and all: virtual time goes on while
    it waits, the two presses light the LED twice, and Ctrl-C ends it as it ends plain Python."""
    env = dict(os.environ)
    env.pop("GPIOZERO_PIN_FACTORY", None)
    proc = subprocess.Popen([sys.executable, "-W", "ignore::Warning", "-m", "qavoid.pi.sim",
                             "--virtual-clock", "--reset-state", "--report", "--gpio", library,
                             "--button", "2:1-2,3", str(SCRIPTS / "gpiozero_pause.py")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    time.sleep(3.0)                  # the presses take no real time; then it waits in pause()
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == -signal.SIGINT, err       # KeyboardInterrupt, as without the simulator
    assert "KeyboardInterrupt" in err
    assert re.search(r"gpio 17: \d+ writes, 2 HIGH, last LOW", err), err
