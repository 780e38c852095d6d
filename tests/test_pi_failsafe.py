"""The Pi's stop path under faults: every way out ends with the motors stopped and the pins cleaned up.

Every test checks the motor pins' final state on the simulated board (not what the code under
test says it did): each enable pin has no PWM left running and its latch LOW, each direction pin
LOW, every pin an input again and the numbering mode reset (``GPIO.cleanup()`` reached), and the
simulated L298N reads "coast" on both bridges.
"""
import os
import signal
import subprocess
import sys
import threading
import time
import pathlib

import numpy as np
import pytest

from qavoid import pi
from qavoid.pi import StopGo, sim
from qavoid.pi.failsafe import StopSignals
from qavoid.pi.hcsr04 import Reading
from pi_scripts.threadcheck import no_threads_left  # noqa: F401 (autouse: no thread outlives a test)

EXAMPLES = pathlib.Path(__file__).resolve().parent.parent / "examples" / "pi"
W = pi.Wiring()
ENABLE, DIRECTION = (W.ena, W.enb), (W.in1, W.in2, W.in3, W.in4)
IN_PROCESS = ("SIGINT", "SIGTERM", "SIGHUP", "SIGUSR1", "SIGUSR2")
# SIGQUIT and SIGABRT are tried on the example in a child process only: pytest's faulthandler owns
# SIGABRT here, and a mistake would dump core in the test runner itself
ALL_STOP = IN_PROCESS + ("SIGQUIT", "SIGABRT")


class ClearRoad:
    """A sensor that sees 1 m of clear road every ``period_s`` (60 ms, the HC-SR04's cycle)."""

    def __init__(self, clock, period_s=0.06):
        self.clock, self.period_s = clock, period_s

    def read(self):
        self.clock.sleep(self.period_s)
        return Reading(1.0, "ok", self.clock.now())


def car(sensor=None, clock=None, **options):
    """A StopGo on a simulated board (virtual clock unless ``clock`` is given): (board, G, bridge, sg)."""
    board = sim.Board(clock=sim.VirtualClock() if clock is None else clock)
    bridge = sim.SimL298N(board, W.ena, W.in1, W.in2, W.enb, W.in3, W.in4)
    G = sim.make_gpio(board)
    sensor = ClearRoad(board.clock) if sensor is None else sensor
    return board, G, bridge, StopGo(G, sensor, W.motors(G), **options)


def assert_stopped_and_clean(board, G, bridge):
    for en in ENABLE:
        assert board.pins[en].pwm is None or board.pins[en].pwm[2] == 0.0, f"EN {en} still has PWM"
        assert board.pins[en].latch == 0, f"EN {en} latched HIGH"
    for pin in DIRECTION:
        assert board.pins[pin].latch == 0, f"IN {pin} latched HIGH"
    outputs = [p.bcm for p in board.pins if p.function == G.OUT]
    assert outputs == [] and G.getmode() is None, f"cleanup not reached: outputs {outputs}"
    assert bridge.a.mode() == "coast" and bridge.b.mode() == "coast"


class PinChanges:
    """Counts the board's pin changes (writes, PWM changes, pin functions) once ``armed``.

    ``at`` = k calls ``action(k)`` at the k-th change, before the change is made.
    """

    def __init__(self, board, at=None, action=None):
        self.n, self.at, self.action, self.armed, self.log = 0, at, action, False, []
        for name in ("write", "set_pwm", "set_function"):
            setattr(board, name, self._wrap(name, getattr(board, name)))

    def _wrap(self, name, original):
        def change(bcm, *args):
            if self.armed:
                self.n += 1
                self.log.append((name, bcm) + args)
                if self.n == self.at:
                    self.action(self.n)
            return original(bcm, *args)
        return change


def arm_at_shutdown(sg, changes):
    shutdown = sg.shutdown

    def armed():
        changes.armed = True
        shutdown()
    sg.shutdown = armed


def interrupt(k):
    raise KeyboardInterrupt(f"Ctrl-C at pin change {k}")


# 3 writes to stop each bridge (EN duty 0, IN1, IN2), 4 to close it (the same 3, then PWM stopped),
# then cleanup() turns the 6 motor pins and the 2 sensor pins (set up by nobody here: 0) into inputs
CLEAN_SHUTDOWN_CHANGES = 2 * 3 + 2 * 4 + 6


def test_a_clean_shutdown_makes_the_hand_counted_pin_changes_and_leaves_all_safe():
    board, G, bridge, sg = car()
    changes = PinChanges(board)
    arm_at_shutdown(sg, changes)
    summary = sg.run(steps=10)
    assert summary.reason == "steps" and sg.history[-1][2] == pi.GO
    assert changes.n == CLEAN_SHUTDOWN_CHANGES, changes.log
    assert changes.log[:6] == [("set_pwm", 18, 50.0, 0.0), ("write", 17, 0), ("write", 27, 0),
                               ("set_pwm", 13, 50.0, 0.0), ("write", 22, 0), ("write", 25, 0)]
    assert sg.shutdown_log == ["motors stopped", "pwm stopped", "gpio cleanup"]
    assert_stopped_and_clean(board, G, bridge)


@pytest.mark.parametrize("k", range(1, CLEAN_SHUTDOWN_CHANGES + 1))
def test_ctrl_c_at_any_pin_change_inside_shutdown_leaves_no_bridge_driving_and_cleans_up(k):
    board, G, bridge, sg = car()
    changes = PinChanges(board, at=k, action=interrupt)
    arm_at_shutdown(sg, changes)
    with pytest.raises(KeyboardInterrupt, match=f"pin change {k}$"):
        sg.run(steps=10)                # driving at 60 % when the budget ends
    assert_stopped_and_clean(board, G, bridge)


def test_a_second_signal_at_any_pin_change_inside_shutdown_is_recorded_not_raised():
    for k in range(1, CLEAN_SHUTDOWN_CHANGES + 1):
        board, G, bridge, sg = car()
        changes = PinChanges(board, at=k, action=lambda n: signal.raise_signal(signal.SIGINT))
        arm_at_shutdown(sg, changes)
        with StopSignals(lambda s, f: pytest.fail("a signal escaped the run")):
            summary = sg.run(steps=10)
        assert summary.reason == "steps" and summary.signals == ("SIGINT",), k
        assert sg.shutdown_log == ["motors stopped", "pwm stopped", "gpio cleanup"]
        assert_stopped_and_clean(board, G, bridge)


def test_a_signal_sent_from_another_thread_during_shutdown_cannot_interrupt_it():
    # the main thread masks the stop signals during shutdown, so the kernel hands a process-wide
    # signal to this other thread; CPython then runs the handler in the main thread anyway,
    # half-way through the shutdown: it must only record it
    board, G, bridge, sg = car()
    go, sent = threading.Event(), threading.Event()

    def killer():                       # started before the run: it does not block signals
        if go.wait(10):
            os.kill(os.getpid(), signal.SIGTERM)
            sent.set()

    def kill_from_the_other_thread(n):
        go.set()
        assert sent.wait(5)
        time.sleep(0.005)               # the handler is now due in the main thread
    changes = PinChanges(board, at=2, action=kill_from_the_other_thread)
    arm_at_shutdown(sg, changes)
    thread = threading.Thread(target=killer)
    thread.start()
    with StopSignals(lambda s, f: pytest.fail("a signal escaped the run")):
        summary = sg.run(steps=10)
        thread.join()
    assert summary.reason == "steps" and summary.signals == ("SIGTERM",)
    assert sg.shutdown_log == ["motors stopped", "pwm stopped", "gpio cleanup"]
    assert_stopped_and_clean(board, G, bridge)


def test_shutdown_is_idempotent_and_reentrant():
    board, G, bridge, sg = car()
    changes = PinChanges(board, at=1, action=lambda n: sg.shutdown())     # shutdown inside shutdown
    arm_at_shutdown(sg, changes)
    sg.run(steps=10)
    # the inner call stopped the motors (3 + 3 writes) and returned; the outer one ran in full
    assert changes.n == CLEAN_SHUTDOWN_CHANGES + 6
    assert sg.shutdown_log == ["motors stopped", "pwm stopped", "gpio cleanup"]
    sg.shutdown()
    assert changes.n == CLEAN_SHUTDOWN_CHANGES + 6                       # a later call does nothing
    assert_stopped_and_clean(board, G, bridge)


def test_an_exception_in_bridge_a_stop_still_stops_bridge_b():
    board, G, bridge, sg = car()
    motors = sg.motors
    motors.drive(0.6, 0.6)
    assert bridge.a.mode() == bridge.b.mode() == "forward"

    def broken():
        raise OSError("bridge A driver gone")
    motors.a.stop = broken
    with pytest.raises(OSError, match="bridge A"):
        motors.stop()
    assert bridge.b.mode() == "coast" and board.pins[W.enb].pwm[2] == 0.0


def test_a_stop_between_the_two_bridges_drives_holds_off_the_second_one():
    board, G, bridge, sg = car()
    motors = sg.motors
    drive_a = motors.a.drive

    def drive_a_then_the_watchdog_stops(speed, since=None):
        drive_a(speed, since=since)
        motors.stop()                   # as the watchdog's thread would, right between the two
    motors.a.drive = drive_a_then_the_watchdog_stops
    motors.drive(0.6, 0.6)
    assert bridge.a.mode() == bridge.b.mode() == "coast"
    assert board.pins[W.enb].pwm[2] == 0.0 and board.pins[W.in3].latch == 0


def test_dead_pins_on_bridge_a_still_stop_bridge_b_and_reach_cleanup():
    board, G, bridge, sg = car()
    writes = {name: getattr(board, name) for name in ("write", "set_pwm")}
    dead = {W.ena, W.in1, W.in2}

    def failing(name):
        def change(bcm, *args):
            if sg._stopping and bcm in dead:
                raise OSError(f"pin {bcm} does not answer")
            return writes[name](bcm, *args)
        return change
    for name in writes:
        setattr(board, name, failing(name))
    with pytest.raises(OSError, match="does not answer"):
        sg.run(steps=10)
    assert bridge.b.mode() == "coast" and board.pins[W.enb].pwm is None
    assert board.pins[W.in3].latch == board.pins[W.in4].latch == 0
    assert [p.bcm for p in board.pins if p.function == G.OUT] == [] and G.getmode() is None
    assert sg.shutdown_log[0].startswith("motors stopped FAILED OSError")
    assert sg.shutdown_log[-1] == "gpio cleanup"


class HangingDuty:
    """Wraps bridge A's PWM: its ``hang_at``-th non-zero duty write blocks for ``hang_s`` first,
    as a GPIO call stuck on a bus would, inside ``drive`` and holding the bridge's lock."""

    def __init__(self, pwm, clock, hang_at, hang_s):
        self.pwm, self.clock, self.hang_at, self.hang_s = pwm, clock, hang_at, hang_s
        self.n, self.returned_at = 0, None

    def __getattr__(self, name):
        return getattr(self.pwm, name)

    def ChangeDutyCycle(self, duty):
        if duty > 0:
            self.n += 1
            if self.n == self.hang_at:
                time.sleep(self.hang_s)
                self.pwm.ChangeDutyCycle(duty)          # the stuck write lands late, after the stop
                self.returned_at = self.clock.now()
                return
        self.pwm.ChangeDutyCycle(duty)


def test_a_gpio_write_hung_inside_drive_does_not_delay_the_watchdog_stop():
    board, G, bridge, sg = car(clock=sim.RealClock(), watchdog_s=0.1)     # 60 ms cycles, real time
    hang = HangingDuty(sg.motors.a.pwm, board.clock, hang_at=3, hang_s=0.8)
    sg.motors.a.pwm = hang
    sg.run(steps=12)
    assert len(sg.watchdog.trips) == 1 and hang.returned_at is not None
    k = next(i for i, (t, _, _) in enumerate(sg.history) if t > hang.returned_at - 0.06) - 1
    last_beat = sg.history[k - 1][0]             # the step before the hung one beat last
    t_off = next(t for t, m, _ in bridge.a.trace if t > last_beat and m == "coast")
    # timeout 100 ms + one 20 ms check period + thread wake-up slack on a busy machine; the old
    # lock-waiting stop came only when the 800 ms hang ended
    assert 0.1 < t_off - last_beat < 0.35, t_off - last_beat
    # the late duty write (60 % on IN1 = IN2 = LOW: a brake) was undone at once, and the car did
    # not drive again before three fresh clear readings
    t_go = next(t for t, _, s in sg.history[k + 1:] if s == pi.GO)
    assert [m for t, m, _ in bridge.a.trace if t_off < t < t_go] == ["brake", "coast", "brake"]
    assert_stopped_and_clean(board, G, bridge)


def run_until_signalled(signals_and_gaps, lead_s=0.0):
    """Drive, then send ``signals_and_gaps`` [(name, gap_s before it), ...] to this process.

    In real time, as on the car: a 5 ms sensor cycle (so that the car drives within 15 ms) and the
    watchdog on its own thread (50 ms timeout, checked every 10 ms), which the shutdown joins.
    The signals come from another thread with ``os.kill`` (a process-wide signal, as ``kill``
    or systemd send it), after the car drives and ``lead_s`` more seconds. Returns
    (summary, board, G, bridge, late) where ``late`` lists the signals that arrived after
    ``run`` had returned (to the guard around it, as they would to the program's own handlers).
    """
    clock = sim.RealClock()
    board, G, bridge, sg = car(ClearRoad(clock, period_s=0.005), clock, watchdog_s=0.05)

    def send():
        deadline = time.monotonic() + 10
        while bridge.a.mode() != "forward":
            if time.monotonic() > deadline:
                return
            time.sleep(0.001)
        time.sleep(lead_s)
        for name, gap in signals_and_gaps:
            time.sleep(gap)
            os.kill(os.getpid(), getattr(signal, name))
    late = []
    sender = threading.Thread(target=send)
    with StopSignals(lambda s, f: late.append(signal.Signals(s).name)):
        sender.start()
        summary = sg.run(seconds=20.0)            # only a signal ends it
        sender.join()
    return summary, board, G, bridge, late


@pytest.mark.parametrize("name", ["SIGINT", "SIGTERM"])
@pytest.mark.parametrize("gap_ms", [0.0, 1.0, 3.0])
def test_a_double_ctrl_c_or_sigterm_stops_the_car_and_cleans_up(name, gap_ms):
    summary, board, G, bridge, late = run_until_signalled([(name, 0.0), (name, gap_ms / 1000)])
    assert summary.reason == ("interrupted" if name == "SIGINT" else "sigterm")
    # two signals of one kind sent back to back may merge into one in the kernel
    assert 1 <= len(summary.signals + tuple(late)) <= 2
    assert_stopped_and_clean(board, G, bridge)


@pytest.mark.parametrize("name", IN_PROCESS)
def test_each_stop_signal_stops_the_car_in_process(name, hangup_as_in_a_terminal):
    summary, board, G, bridge, late = run_until_signalled([(name, 0.0)])
    assert summary.reason == ("interrupted" if name == "SIGINT" else name.lower())
    assert summary.signals == (name,) and late == []
    assert_stopped_and_clean(board, G, bridge)


def test_fifty_double_signals_at_random_moments_never_leave_a_motor_driving():
    rng = np.random.default_rng(11)
    bad = []
    for run in range(50):
        first, second = rng.choice(IN_PROCESS, size=2)
        lead, gap = rng.uniform(0.0, 0.01), rng.uniform(0.0, 0.005)
        summary, board, G, bridge, late = run_until_signalled([(first, 0.0), (second, gap)], lead)
        try:
            assert_stopped_and_clean(board, G, bridge)
            # (two pending signals are handled lowest number first, so either may come first)
            assert 1 <= len(summary.signals) and set(summary.signals + tuple(late)) <= {first, second}
        except AssertionError as exc:
            bad.append((run, first, second, gap, str(exc)))
    assert bad == []


def test_an_ignored_sighup_is_left_ignored_so_a_nohup_car_keeps_driving():
    old = signal.signal(signal.SIGHUP, signal.SIG_IGN)
    try:
        board, G, bridge, sg = car()
        board.clock.every(0.5, lambda now: signal.raise_signal(signal.SIGHUP))
        summary = sg.run(seconds=2.0)
        assert summary.reason == "seconds" and summary.signals == ()
        assert signal.getsignal(signal.SIGHUP) == signal.SIG_IGN
    finally:
        signal.signal(signal.SIGHUP, old)
    assert_stopped_and_clean(board, G, bridge)


def test_run_restores_the_previous_signal_handlers():
    before = {s: signal.getsignal(s) for s in pi.failsafe.STOP_SIGNALS}
    board, G, bridge, sg = car()
    sg.run(steps=5)
    assert {s: signal.getsignal(s) for s in pi.failsafe.STOP_SIGNALS} == before


def test_every_stop_signal_stops_the_example_under_the_simulator(tmp_path, hangup_as_in_a_terminal):
    """examples/pi/stop_go.py as a child process under ``python -m qavoid.pi.sim --report``.

    The simulator's report gives the motors' final mode; the example prints the board's pins."""
    args = [sys.executable, "-m", "qavoid.pi.sim", "--report",
            "--hcsr04", f"trig={W.trig},echo={W.echo},distance_cm=100",
            "--l298n", f"ena={W.ena},in1={W.in1},in2={W.in2},enb={W.enb},in3={W.in3},in4={W.in4}",
            str(EXAMPLES / "stop_go.py"), "--seconds", "30"]     # ends by itself if the test breaks
    env = dict(os.environ, PYTHONUNBUFFERED="1", PYTHONFAULTHANDLER="")
    # one board-state file per child, for a simulator that keeps the pins' state between runs
    procs = {name: subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                    env=dict(env, QAVOID_PI_STATE=str(tmp_path / f"{name}.json")))
             for name in ALL_STOP}
    try:
        for name, proc in procs.items():       # started together: one interpreter start-up's wait
            line = ""
            while "] GO " not in line:             # the log line of the switch to GO
                line = proc.stdout.readline()
                assert line, proc.stderr.read()
            time.sleep(0.03)                       # a little way into driving at 60 %
            proc.send_signal(getattr(signal, name))
        for name, proc in procs.items():
            out, err = proc.communicate(timeout=20)
            want = 0 if name in ("SIGINT", "SIGTERM") else 128 + getattr(signal, name)
            assert proc.returncode == want, (name, proc.returncode, err)
            reason = "interrupted" if name == "SIGINT" else name.lower()
            assert f"stopped ({reason})" in out, (name, out)
            assert "shutdown: motors stopped -> pwm stopped -> gpio cleanup" in out
            assert f"motor en={W.ena}: coast" in err and f"motor en={W.enb}: coast" in err, (name, err)
            assert "pins: outputs left [], numbering mode None" in out, (name, out)
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
