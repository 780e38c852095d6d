"""StopGo, the watchdog, the fail-safe shutdown, the policy runner and the backend choice, in simulation."""
import math
import os
import pathlib
import signal
import subprocess
import sys
import time

import pytest

from qavoid import pi
from qavoid.pi import GO, STOP, FAULT, SafetyGate, StopGo, Reading, sim
from pi_scripts.threadcheck import no_threads_left  # noqa: F401 (autouse: no thread outlives a test)

EXAMPLES = pathlib.Path(__file__).resolve().parent.parent / "examples" / "pi"
CYCLE = 0.06


def virtual_car(world=None, **sonar):
    board = sim.Board(clock=sim.VirtualClock())
    sonar_model, bridge, car = pi.attach_sim_car(board, world=world, **sonar)
    G = sim.make_gpio(board)
    w = pi.Wiring()
    return board, G, sonar_model, bridge, car, w.sensor(G), w.motors(G)


def r(cm):
    return Reading(None if cm is None else cm / 100, "no_echo" if cm is None else "ok", 0.0)


def test_gate_hysteresis_by_hand():
    gate = SafetyGate(stop_m=0.20, go_m=0.25, clear_needed=3)
    seq = [30, 30, 30, 22, 19, 23, 26, 26, 24, 26, 26, 26, None, 30, 30, 30]
    want = [STOP, STOP, GO, GO, STOP, STOP, STOP, STOP, STOP, STOP, STOP, GO, FAULT, FAULT, FAULT, GO]
    assert [gate.update(r(cm)) for cm in seq] == want
    assert gate.update(Reading(math.inf, "far", 0.0)) == GO          # the 38 ms pulse is "clear"
    assert gate.update(Reading(0.01, "too_close", 0.0)) == STOP
    with pytest.raises(ValueError, match="stop_m"):
        SafetyGate(stop_m=0.3, go_m=0.2)


def first_time(trace, mode):
    return next(t for t, m, _ in trace if m == mode)


def test_stop_go_stops_at_the_first_reading_under_20_cm_and_never_touches_the_box():
    board, G, sonar, bridge, car, sensor, motors = virtual_car()
    sg = StopGo(G, sensor, motors, cruise=0.6)
    sg.run(seconds=5.0)
    states = [s for _, _, s in sg.history]
    readings = [rd.distance_m for _, rd, _ in sg.history]
    k = next(i for i, d in enumerate(readings) if d < 0.20)
    assert states[k] == STOP and states[k - 1] == GO and all(s == STOP for s in states[k:])
    t_brake = first_time(bridge.a.trace, "brake")
    assert 0 <= t_brake - sg.history[k][0] < 1e-3             # braked right after that reading
    # hand bound on the rest gap: 20 cm minus one cycle of travel minus the brake lag (v * tau)
    v = (0.6 - 0.15) / 0.85 * car.world.max_speed_mps
    gap = car.world.front_distance_m()
    assert 0.20 - v * (CYCLE + 0.005 + bridge.a.brake_tau_s) - 0.002 < gap < 0.20
    assert car.crashes == [] and abs(bridge.a.speed()) < 1e-3


def test_stop_go_resumes_after_three_clear_readings_when_the_box_goes():
    board, G, sonar, bridge, car, sensor, motors = virtual_car()
    sg = StopGo(G, sensor, motors)
    board.clock.every(0.01, lambda now: car.world.obstacles_m.clear() if now >= 4.0 else None)
    sg.run(seconds=6.0)
    go_times = [t for (t, _, s), (_, _, prev) in zip(sg.history[1:], sg.history) if s == GO and prev != GO]
    assert len(go_times) == 2                      # the start, and after the box went
    assert 4.0 + 2 * CYCLE < go_times[1] < 4.0 + 4 * CYCLE + 0.05
    assert car.world.x > 1.0                       # drove on past where the box was


@pytest.mark.parametrize("fault", ["no_echo", "stuck_high"])
def test_motors_stop_within_100_ms_of_a_sensor_fault(fault):
    board, G, sonar, bridge, car, sensor, motors = virtual_car(world=sim.Corridor(obstacles_m=[]))
    sg = StopGo(G, sensor, motors)
    t_fault = 1.234
    board.clock.every(0.001, lambda now: setattr(sonar, "fault", fault) if now >= t_fault else None)
    sg.run(seconds=2.0)
    t_stop = first_time(bridge.a.trace, "brake")
    assert sg.history[-1][2] == FAULT
    assert 0 < t_stop - t_fault < 0.100, t_stop - t_fault


class StallingSensor:
    """Wraps a sensor; the ``stall_at``-th read hangs for ``stall_s`` (a stuck driver or bus)."""

    def __init__(self, sensor, stall_at, stall_s):
        self.sensor, self.stall_at, self.stall_s, self.n = sensor, stall_at, stall_s, 0

    def read(self):
        self.n += 1
        if self.n == self.stall_at:
            self.sensor.clock.sleep(self.stall_s)
        return self.sensor.read()


def test_watchdog_stops_the_motors_when_the_loop_stalls_in_virtual_time():
    board, G, sonar, bridge, car, sensor, motors = virtual_car(world=sim.Corridor(obstacles_m=[]))
    sg = StopGo(G, StallingSensor(sensor, stall_at=20, stall_s=1.0), motors, watchdog_s=0.25)
    sg.run(steps=30)
    assert len(sg.watchdog.trips) == 1
    last_beat = sg.history[18][0]                  # the 19th step completed, then the 20th read stalled
    t_off = next(t for t, m, _ in bridge.a.trace if t > last_beat and m == "coast")
    assert 0.25 < t_off - last_beat <= 0.25 + 0.05 + 0.01
    # after the stall it needs fresh clear readings before it drives again
    assert [s for _, _, s in sg.history[19:23]] == [STOP, STOP, GO, GO]


# On a loaded machine the real clock's readings come late and the driver warns of it (as it
# should); this test checks the watchdog, whatever the readings' accuracy
@pytest.mark.filterwarnings("ignore:HC-SR04 echo=:RuntimeWarning")
def test_watchdog_in_real_time_with_a_thread():
    board = sim.Board()
    sonar, bridge, car = pi.attach_sim_car(board, world=sim.Corridor(obstacles_m=[]))
    G = sim.make_gpio(board)
    w = pi.Wiring()
    sg = StopGo(G, StallingSensor(w.sensor(G), stall_at=6, stall_s=0.6), w.motors(G), watchdog_s=0.2)
    sg.run(steps=8)
    assert len(sg.watchdog.trips) == 1
    t_go = first_time(bridge.a.trace, "forward")
    t_off = next(t for t, m, _ in bridge.a.trace if t > t_go and m == "coast")
    last_beat = sg.history[4][0]
    assert 0.2 < t_off - last_beat < 0.45


def test_an_exception_stops_motors_then_pwm_then_cleans_up_and_is_reraised():
    board, G, sonar, bridge, car, sensor, motors = virtual_car(world=sim.Corridor(obstacles_m=[]))

    class Broken(StallingSensor):
        def read(self):
            self.n += 1
            if self.n == 10:
                raise OSError("I2C bus gone")
            return self.sensor.read()

    sg = StopGo(G, Broken(sensor, 0, 0), motors)
    with pytest.raises(OSError, match="I2C bus gone"):
        sg.run(seconds=10)
    assert sg.shutdown_log == ["motors stopped", "pwm stopped", "gpio cleanup"]
    ena = [(t, f, d) for t, bcm, f, d in board.pwm_trace if bcm == 18]
    assert ena[-2][2] == 0.0 and ena[-1][2] is None         # duty 0, then PWM stopped
    in_low = max(t for t, bcm, lvl in board.trace if bcm in (17, 27))
    assert in_low <= ena[-1][0]
    assert G.getmode() is None and board.pins[18].function == G.IN


def test_ctrl_c_in_the_loop_is_a_clean_stop():
    board, G, sonar, bridge, car, sensor, motors = virtual_car()

    class CtrlC(StallingSensor):
        def read(self):
            self.n += 1
            if self.n == 5:
                raise KeyboardInterrupt
            return self.sensor.read()

    summary = StopGo(G, CtrlC(sensor, 0, 0), motors).run()
    assert summary.reason == "interrupted" and summary.steps == 4
    assert bridge.a.mode() == "coast" and bridge.b.mode() == "coast"


def test_sigterm_stops_the_example_with_motors_off():
    proc = subprocess.Popen([sys.executable, str(EXAMPLES / "stop_go.py"), "--sim", "--seconds", "30"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, PYTHONUNBUFFERED="1"))
    lines = []
    while not any("GO " in line for line in lines):
        line = proc.stdout.readline()
        assert line, proc.stderr.read()
        lines.append(line)
    t_sent = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=10)
    assert proc.returncode == 0, err
    assert time.monotonic() - t_sent < 2.0
    assert "stopped (sigterm)" in out
    assert "shutdown: motors stopped -> pwm stopped -> gpio cleanup" in out
    assert "motors: ENA duty 0% IN1=0 IN2=0; ENB duty 0% IN3=0 IN4=0" in out


class AlwaysForward:
    """A deterministic stand-in policy: the worst one, it always wants to drive forward."""
    obs_dim = 1

    def __init__(self):
        self.seen = []

    def act(self, obs, explore=True):
        assert explore is False and obs.dtype.name == "float32" and 0 <= obs[0] <= 1
        self.seen.append(float(obs[0]))
        return pi.policy.FORWARD


def test_policy_runner_cannot_drive_into_a_box():
    board, G, sonar, bridge, car, sensor, motors = virtual_car()
    agent = AlwaysForward()
    runner = pi.PolicyRunner(G, agent, [sensor], motors, sensor_angles_deg=[0.0])
    runner.run(seconds=5.0)
    assert car.crashes == [] and 0.15 < car.world.front_distance_m() < 0.20
    assert agent.seen[0] == pytest.approx(1.0 / 30.0, abs=1e-3)        # 1 m / 30 m
    applied = [h[3] for h in runner.history]
    assert applied[-1] is None and pi.policy.FORWARD in applied


def test_policy_runner_with_a_saved_mlpq_drives_its_greedy_actions(tmp_path):
    mlpq = pytest.importorskip("qavoid.mlpq")
    import numpy as np
    path = tmp_path / "tiny.npz"
    mlpq.MLPQ(1, 4, hidden=(8,), seed=3).save(path)
    agent = pi.load_agent(path)
    board, G, sonar, bridge, car, sensor, motors = virtual_car(world=sim.Corridor(obstacles_m=[2.0]))
    runner = pi.PolicyRunner(G, agent, [sensor], motors)
    runner.run(seconds=3.0)
    for t, obs, action, applied, state in runner.history:
        assert action == int(np.argmax(agent.q_values(obs)))            # greedy, explore=False
        expected = action if (state == GO or action == pi.policy.REVERSE) else None
        assert applied == expected
    assert car.crashes == []


def test_wheel_speeds_map_the_four_actions():
    assert pi.wheel_speeds(0, 0.5) == (0.5, 0.5)
    assert pi.wheel_speeds(1, 0.5) == (-0.5, -0.5)
    assert pi.wheel_speeds(2, 0.5, inner=0.2) == (0.1, 0.5)
    assert pi.wheel_speeds(3, 0.5, inner=0.2) == (0.5, 0.1)
    with pytest.raises(ValueError, match="action must be"):
        pi.wheel_speeds(4)


def test_hardware_in_the_loop_with_the_real_world():
    qworld = pytest.importorskip("qavoid.world")     # skipped only if the World cannot be imported
    world = qworld.World(layout="train", sensors=7, seed=0)
    # from a spawn point, slide the car forward along its heading until what it sees ahead is
    # 5-8 m away (50-80 cm for the sonar at distance_scale=10)
    for seed in range(20):
        world.reset(seed=seed)
        x, y, h = world.pose
        ahead = world.front_distance_m() - 6.5
        pose = (x + ahead * math.cos(h), y + ahead * math.sin(h), h)
        world.reset(options={"pose": pose})
        if 5.0 < world.front_distance_m() < 8.0:
            break
    else:
        pytest.fail("no spawn point of the train layout has a clear 6.5 m run-up to an obstacle")
    board, G, sonar, bridge, car, sensor, motors = virtual_car(world=world, distance_scale=10.0)
    sg = StopGo(G, sensor, motors, cruise=0.6)
    sg.run(seconds=4.0)
    moved = math.hypot(world.pose[0] - pose[0], world.pose[1] - pose[1])
    assert car.steps > 0 and moved > 1.0                     # the motors moved the World car
    for (t, rd, state), ping in zip(sg.history, sonar.pings):  # the World gave the sonar its range
        assert rd.distance_m == pytest.approx(ping[1], abs=0.003)
    assert car.crashes == [] and sg.history[-1][2] == STOP
    assert 0.0 < world.front_distance_m() / 10.0 < 0.20


def test_backend_choice(monkeypatch):
    monkeypatch.delenv("QAVOID_GPIO", raising=False)
    try:
        g = pi.gpio()                        # no RPi.GPIO on this machine: the simulation
        assert g._sim is not None and pi.gpio() is g and pi.gpio("sim") is g
        with pytest.raises(RuntimeError, match="QAVOID_GPIO=real"):
            pi.gpio("real")
        monkeypatch.setenv("QAVOID_GPIO", "real")
        with pytest.raises(RuntimeError, match="--system-site-packages"):
            pi.gpio()
        monkeypatch.setenv("QAVOID_GPIO", "banana")
        with pytest.raises(ValueError, match="'banana'"):
            pi.gpio()
    finally:
        sim.uninstall()


def test_qavoid_pi_imports_only_stdlib_and_numpy():
    # every top-level module loaded, less the standard library's, numpy and qavoid: none may be
    # left (pygame, matplotlib, RPi, gymnasium ... would be); "_"-names are import-system helpers
    code = ("import sys, qavoid.pi, qavoid.pi.sim, qavoid.pi.sim.__main__; "
            "mods = {m.split('.')[0] for m in sys.modules}; "
            "print(' '.join(sorted(mods - set(sys.stdlib_module_names) - {'numpy', 'qavoid', '__main__'})))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert [m for m in out.stdout.split() if not m.startswith("_")] == []
    root = pathlib.Path(pi.__file__).resolve().parent.parent.parent
    assert not (root / "RPi").exists()
