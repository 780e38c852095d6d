"""Unmodified tutorial-style RPi.GPIO scripts run through ``python -m qavoid.pi.sim``, in real time.

The distance is checked against the hand formula: the scripts print ``width * 17150`` (or
``* 34300 / 2``) cm and the simulated sensor makes ``width = 2 * d / 343 m/s``, so they must print
``d`` within 2 cm (58 us per cm: 2 cm is 116 us of polling latency). A loaded CI machine can
deschedule the process for milliseconds in the middle of a pulse (a Pi can too), so the
subprocesses ask for a high priority where allowed and the tests ask that several readings (not
all) are within 2 cm: a disturbed reading lands anywhere, so agreeing readings are not chance.
benchmarks/bench_pi.py measures the whole error distribution.
"""
import os
import pathlib
import re
import signal
import subprocess
import sys
import time
from pi_scripts.threadcheck import no_threads_left  # noqa: F401 (autouse: no thread outlives a test)

SCRIPTS = pathlib.Path(__file__).parent / "pi_scripts"
ENV = dict(os.environ, PYTHONUNBUFFERED="1")


def high_priority():
    """In the child: ask for real-time scheduling (root or CAP_SYS_NICE), as one would run a
    timing-critical script on a Pi with `sudo chrt -f 10 python3 ...`; else a lower nice value;
    else carry on. (A busy machine's scheduler otherwise preempts the polling loop every few ms.)"""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
    except (OSError, AttributeError):
        try:
            os.nice(-20)
        except OSError:
            return


# can children get real-time scheduling here? Then readings must be right almost every time.
REALTIME = subprocess.run([sys.executable, "-c", "import os; os.sched_setscheduler(0, os.SCHED_FIFO, "
                           "os.sched_param(10))"], capture_output=True).returncode == 0


def run_sim(*args, **kw):
    return subprocess.run([sys.executable, "-m", "qavoid.pi.sim", *args], capture_output=True,
                          text=True, timeout=30, env=ENV, preexec_fn=high_priority, **kw)


def test_one_shot_reading_prints_the_distance_within_2_cm_in_real_time():
    for d_cm in (12.0, 87.5):
        printed = []
        for attempt in range(6):
            out = run_sim("--hcsr04", f"trig=23,echo=24,distance_cm={d_cm}", str(SCRIPTS / "hcsr04_oneshot.py"))
            assert out.returncode == 0, out.stderr
            assert out.stdout.startswith("Distance Measurement In Progress\nWaiting For Sensor To Settle\n")
            printed.append(float(re.search(r"Distance: ([\d.]+) cm", out.stdout).group(1)))
            if sum(abs(p - d_cm) <= 2.0 for p in printed) >= 2:
                break
        # two runs within 2 cm: a preempted run lands anywhere, so two agreeing runs are not chance
        assert sum(abs(p - d_cm) <= 2.0 for p in printed) >= 2, printed
        if REALTIME:   # with real-time priority, right but for a run the hypervisor held up (a VM's steal)
            assert len(printed) <= 3, printed


def test_reading_loop_stops_on_ctrl_c_and_cleans_up():
    proc = subprocess.Popen([sys.executable, "-m", "qavoid.pi.sim", "--hcsr04",
                             "trig=18,echo=24,distance_cm=150", str(SCRIPTS / "hcsr04_loop.py")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV,
                            preexec_fn=high_priority)
    lines = []
    while len(lines) < 12:
        lines.append(proc.stdout.readline())
    proc.send_signal(signal.SIGINT)
    rest, err = proc.communicate(timeout=10)
    assert proc.returncode == 0, err
    readings = [float(m) for m in re.findall(r"Measured Distance = ([\d.]+) cm", "".join(lines))]
    assert len(readings) == 12
    assert sum(abs(r - 150.0) <= 2.0 for r in readings) >= (11 if REALTIME else 4), readings
    assert rest.strip().endswith("Measurement stopped by User")


def test_exit_code_and_uncaught_ctrl_c_behave_as_without_the_simulation(tmp_path):
    script = tmp_path / "exits.py"
    script.write_text("import sys, RPi.GPIO as GPIO\nprint(sys.argv[1:])\nsys.exit(int(sys.argv[1]))\n")
    out = run_sim(str(script), "3", "--flag")
    assert out.returncode == 3 and out.stdout == "['3', '--flag']\n"
    script.write_text("import time\nprint('ready', flush=True)\ntime.sleep(30)\n")
    proc = subprocess.Popen([sys.executable, "-m", "qavoid.pi.sim", str(script)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
    assert proc.stdout.readline() == "ready\n"
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=10)
    assert "KeyboardInterrupt" in err and proc.returncode != 0


def test_l298n_script_driven_from_stdin_sets_the_motor():
    # forward at high speed, then read the state back from the --report line
    out = run_sim("--l298n", "ena=25,in1=24,in2=23", "--report", str(SCRIPTS / "l298n_stdin.py"),
                  input="f\nh\nx\nr\n")
    # stdin ends without 'e': input() raises EOFError, exactly as in a terminal with Ctrl-D
    assert "EOFError" in out.stderr
    assert out.stdout.split("\n")[-7:-1] == ["forward", "high", "<<<  wrong data  >>>",
                                              "please enter the defined data to continue.....",
                                              "run", "forward"]
    assert re.search(r"motor en=25: forward speed=\+0\.\d\d", out.stderr)
    out = run_sim("--l298n", "ena=25,in1=24,in2=23", "--report", str(SCRIPTS / "l298n_stdin.py"),
                  input="b\nr\nm\ne\n")
    assert out.returncode == 0 and out.stdout.rstrip().endswith("GPIO Clean up")
    assert "motor en=25: coast" in out.stderr           # after cleanup the pins float: no drive


def test_virtual_clock_option_makes_a_script_fast_and_exact():
    t0 = time.perf_counter()
    out = run_sim("--virtual-clock", "--hcsr04", "trig=23,echo=24,distance_cm=33.3",
                  str(SCRIPTS / "hcsr04_oneshot.py"))
    assert out.returncode == 0, out.stderr
    assert abs(float(re.search(r"Distance: ([\d.]+) cm", out.stdout).group(1)) - 33.3) <= 0.2   # one poll costs two 5 us ticks: 0.17 cm
    assert time.perf_counter() - t0 < 5


def test_bad_device_spec_is_a_clear_usage_error():
    out = run_sim("--hcsr04", "trig=23,ehco=24", "x.py")
    assert out.returncode == 2 and "ehco" in out.stderr and "expected key=value" in out.stderr
