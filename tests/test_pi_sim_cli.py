"""``python -m qavoid.pi.sim`` as a kit's scripts use it: two-pin motors, a distance schedule, a line
to follow, the World as the obstacle course, pin state that outlives a run, virtual-clock refusals."""
import os
import pathlib
import re
import subprocess
import sys

import pytest

from qavoid.pi.sim.floor import Floor
from pi_scripts.threadcheck import no_threads_left  # noqa: F401 (autouse: no thread outlives a test)

SCRIPTS = pathlib.Path(__file__).parent / "pi_scripts"


def run_sim(*args, input=None):
    return subprocess.run([sys.executable, "-m", "qavoid.pi.sim", *map(str, args)], input=input,
                          capture_output=True, text=True, timeout=120, env=dict(os.environ))


def test_line_follower_script_follows_the_oval_through_its_first_curve():
    out = run_sim("--virtual-clock", "--l298n", "in1=10,in2=9,in3=8,in4=7",
                  "--line", "pin=25,track=oval", "--report", SCRIPTS / "line_follower.py", 20)
    assert out.returncode == 0, out.stderr
    m = re.search(r"line pin=25 track=oval: ([\d.]+) m along the line .* at most ([\d.]+) cm off",
                  out.stderr)
    travelled, off_cm = float(m.group(1)), float(m.group(2))
    assert travelled > 2.0            # the start is 0.5 m before the first half circle (1.26 m long)
    assert off_cm < 3.0               # never lost the 19 mm tape


def test_a_car_that_does_not_steer_leaves_the_line_at_the_curve():
    floor = Floor("oval")
    for _ in range(1000):             # 5 s straight ahead at full speed: 1.5 m
        floor.step_control(1.0, 0.0)
    assert floor.max_off_m > 0.2 and not floor.on_line()


def test_distance_schedule_from_the_command_line_steps_at_its_times():
    out = run_sim("--virtual-clock", "--hcsr04", "trig=17,echo=18,distance_cm=80,t2=10,t3=80",
                  SCRIPTS / "hcsr04_timed.py", 4)
    assert out.returncode == 0, out.stderr
    rows = [tuple(map(float, line.split())) for line in out.stdout.split("\n") if line]
    assert len(rows) == 16
    for t, d in rows:
        expected = 10.0 if 2.0 <= t < 3.0 else 80.0
        assert d == pytest.approx(expected, abs=0.3)   # 34300 cm/s in the script, 343 m/s in the model


def test_two_pin_board_report_shows_the_settled_speeds():
    script = ("import RPi.GPIO as GPIO, time\nGPIO.setmode(GPIO.BCM)\n"
              "GPIO.setup([10, 9, 8, 7], GPIO.OUT)\n"
              "a, b = GPIO.PWM(10, 20), GPIO.PWM(7, 20)\na.start(30)\nb.start(60)\ntime.sleep(2)\n")
    path = pathlib.Path(os.environ["QAVOID_PI_STATE"]).with_name("two_pin.py")
    path.write_text(script)
    out = run_sim("--virtual-clock", "--l298n", "in1=10,in2=9,in3=8,in4=7", "--report", path)
    assert "motor en=high: forward speed=" in out.stderr and "settled=+0.30 (in1=10 in2=9)" in out.stderr
    assert "motor en=high: reverse" in out.stderr and "settled=-0.60 (in1=8 in2=7)" in out.stderr


def test_world_option_drives_a_world_car_with_the_motors():
    script = ("import RPi.GPIO as GPIO, time\nGPIO.setmode(GPIO.BCM)\n"
              "GPIO.setup([10, 9, 8, 7], GPIO.OUT, initial=0)\nGPIO.output([10, 8], 1)\ntime.sleep(3)\n")
    path = pathlib.Path(os.environ["QAVOID_PI_STATE"]).with_name("ahead.py")
    path.write_text(script)
    out = run_sim("--virtual-clock", "--l298n", "in1=10,in2=9,in3=8,in4=7", "--world", "train",
                  "--hcsr04", "trig=17,echo=18", "--report", path)
    assert out.returncode == 0, out.stderr
    steps = int(re.search(r"world car: (\d+) steps", out.stderr).group(1))
    assert 29 <= steps <= 30                     # 3 s of 0.1 s World steps
    out = run_sim("--l298n", "in1=10,in2=9", "--world", "train", path)
    assert out.returncode != 0 and "needs exactly two motors" in out.stderr


def test_a_channel_left_configured_by_the_previous_run_warns_already_in_use(tmp_path):
    state = tmp_path / "board.json"
    first = run_sim("--state", state, SCRIPTS / "leave_pins_set.py")
    assert first.returncode == 0 and "already in use" not in first.stderr
    again = run_sim("--state", state, SCRIPTS / "leave_pins_set.py")
    assert "RuntimeWarning: This channel is already in use, continuing anyway.  " \
           "Use GPIO.setwarnings(False) to disable warnings." in again.stderr
    fresh = run_sim("--state", state, "--reset-state", SCRIPTS / "leave_pins_set.py")
    assert "already in use" not in fresh.stderr


def test_virtual_clock_refuses_a_script_whose_waits_it_cannot_virtualise(tmp_path):
    path = tmp_path / "uses_asyncio.py"
    path.write_text("import asyncio\nimport signal\nsignal.alarm(1)\n")
    out = run_sim("--virtual-clock", path)
    assert out.returncode != 0
    assert "uses_asyncio.py:1: imports asyncio" in out.stderr and "signal.alarm" in out.stderr
    assert run_sim(path).returncode == 0          # in real time it runs


def test_the_commands_shown_in_chapter_06_print_what_it_shows():
    root = pathlib.Path(__file__).resolve().parent.parent
    text = (root / "docs" / "06-raspberry-pi.md").read_text()
    block = re.search(r"### Your kit's scripts, unmodified.*?```console\n(.*?)```", text, re.S).group(1)
    runs = re.findall(r"^\$ python -m qavoid\.pi\.sim (.*)\n((?:(?!\$ ).*\n)*)", block, re.M)
    assert len(runs) == 3
    for args, shown in runs:
        out = subprocess.run([sys.executable, "-m", "qavoid.pi.sim", *args.split()], cwd=root,
                             capture_output=True, text=True, timeout=120)
        assert out.returncode == 0, out.stderr
        for line in shown.splitlines():
            assert line in out.stderr.splitlines(), (args, line, out.stderr)
