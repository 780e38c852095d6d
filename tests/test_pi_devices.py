"""Device models (HC-SR04, L298N + motor, car) and the drivers that talk to them, on a virtual clock."""
import math

import pytest

from qavoid.pi import HCSR04, L298N, SensorError, sim
from pi_scripts.threadcheck import no_threads_left  # noqa: F401 (autouse: no thread outlives a test)


@pytest.fixture
def board():
    return sim.Board(clock=sim.VirtualClock(tick_s=1e-6))


def ping(G, board, trig=23, high_s=10e-6):
    G.output(trig, 1)
    board.clock.sleep(high_s)
    G.output(trig, 0)
    return board.clock.peek()


def setup_pins(board):
    G = sim.make_gpio(board)
    G.setmode(G.BCM)
    G.setup(23, G.OUT, initial=G.LOW)
    G.setup(24, G.IN)
    return G


@pytest.mark.parametrize("d_m", [0.02, 0.2, 1.0, 3.99])
def test_echo_rises_430us_after_the_trigger_and_lasts_58us_per_cm(board, d_m):
    sonar = sim.SimHCSR04(board, 23, 24, distance=d_m)
    G = setup_pins(board)
    t_fall = ping(G, board)
    rise = board.next_change(24, t_fall)
    fall = board.next_change(24, rise)
    assert rise - t_fall == pytest.approx(430e-6, abs=2e-6)
    assert fall - rise == pytest.approx(d_m * 100 * 58.309e-6, rel=1e-4)   # 2 / 343 m/s = 58.3 us/cm
    assert sonar.pings[0][1] == d_m


def test_nothing_in_range_gives_a_38_ms_pulse(board):
    sim.SimHCSR04(board, 23, 24, distance=math.inf)
    G = setup_pins(board)
    t_fall = ping(G, board)
    rise = board.next_change(24, t_fall)
    assert board.next_change(24, rise) - rise == pytest.approx(0.038)


def test_trigger_shorter_than_10us_or_during_a_ping_is_ignored(board):
    sonar = sim.SimHCSR04(board, 23, 24, distance=1.0)
    G = setup_pins(board)
    ping(G, board, high_s=5e-6)
    assert sonar.pings == []
    ping(G, board)
    ping(G, board)                 # still in flight: ignored, like the real module
    assert len(sonar.pings) == 1


def test_driver_reads_the_distance_exactly_on_a_virtual_clock(board):
    sonar = sim.SimHCSR04(board, 23, 24, distance=lambda t: 0.5 + 0.1 * t)
    G = sim.make_gpio(board)
    s = HCSR04(G, 23, 24)
    for _ in range(5):
        r = s.read()
        expected = sonar.pings[-1][1]
        assert r.status == "ok" and abs(r.distance_m - expected) < 0.001
    t = [p[0] for p in sonar.pings]
    assert min(b - a for a, b in zip(t, t[1:])) >= 0.06     # never faster than the 60 ms cycle
    assert s.distance_m(samples=3) == pytest.approx(sonar.pings[-2][1], abs=0.001)  # median


def test_driver_reports_faults_and_never_waits_forever(board):
    sonar = sim.SimHCSR04(board, 23, 24, distance=1.0, fault="no_echo")
    G = sim.make_gpio(board)
    s = HCSR04(G, 23, 24)
    t0 = board.clock.peek()
    r = s.read()
    assert r.status == "no_echo" and r.distance_m is None and r.fault
    assert board.clock.peek() - t0 < 0.075
    sonar.fault = "stuck_high"
    assert s.read().status == "stuck_high"
    assert s.distance_m(samples=3) is None
    with pytest.raises(SensorError, match="stuck_high"):
        s.distance_m(samples=3, strict=True)
    sonar.fault = None
    sonar.distance = 10.0
    assert s.read().status == "far" and s.read().distance_m == math.inf
    sonar.distance = 0.01
    assert s.read().status == "too_close"


def test_noise_is_reproducible_from_the_seed():
    def readings(seed):
        b = sim.Board(clock=sim.VirtualClock())
        sim.SimHCSR04(b, 23, 24, distance=1.0, noise_m=0.02, seed=seed)
        s = HCSR04(sim.make_gpio(b), 23, 24)
        return [round(s.read().distance_m, 6) for _ in range(5)]

    a, b, c = readings(1), readings(1), readings(2)
    assert a == b and a != c
    assert all(abs(x - 1.0) < 0.1 for x in a) and len(set(a)) == 5


def bridge(board, **motor):
    model = sim.SimL298N(board, ena=18, in1=5, in2=6, enb=13, in3=19, in4=26, **motor)
    G = sim.make_gpio(board)
    G.setmode(G.BCM)
    return model, G, L298N(G, 18, 5, 6, 13, 19, 26)


def test_truth_table_forward_reverse_brake_coast(board):
    model, G, drv = bridge(board)
    assert model.a.mode() == "coast" and board.pwm_trace[0][2:] == (50.0, 0.0)   # 50 Hz, duty 0
    drv.a.drive(0.5)
    assert model.a.mode() == "forward" and (board.level(5), board.level(6)) == (1, 0)
    drv.a.drive(-0.5)
    assert model.a.mode() == "reverse" and (board.level(5), board.level(6)) == (0, 1)
    drv.a.brake()
    assert model.a.mode() == "brake" and board.duty(18) == 1.0
    drv.a.stop()
    assert model.a.mode() == "coast" and (board.duty(18), board.level(5), board.level(6)) == (0.0, 0, 0)
    assert model.b.mode() == "coast"


def test_outputs_come_up_low_before_the_pwm_starts(board):
    model, G, drv = bridge(board)
    first_pwm = board.pwm_trace[0][0]
    writes = {bcm: (t, lvl) for t, bcm, lvl in reversed(board.trace)}   # first write per pin
    for bcm in (18, 5, 6, 13, 19, 26):
        assert writes[bcm][1] == 0 and writes[bcm][0] <= first_pwm


def test_motor_speed_follows_a_first_order_lag_mapped_through_the_deadband(board):
    model, G, drv = bridge(board, deadband=0.2, tau_s=0.1)
    drv.a.drive(1.0)                     # EN at 100 %, IN1 high: drive u = 1 from rest
    t0 = board.clock.peek()
    for dt in (0.05, 0.1, 0.3):
        board.clock.sleep_until(t0 + dt)
        w = 1 - math.exp(-dt / 0.1)      # the shaft: a first-order step response
        assert model.a.speed(t0 + dt) == pytest.approx(max(w - 0.2, 0) / 0.8, abs=1e-4)


def test_car_steps_the_world_with_the_motor_speeds(board):
    class FakeWorld:            # stands in for qavoid.World: records step_control calls
        dt = 0.1

        def __init__(self):
            self.calls, self.x = [], 2.0

        def step_control(self, speed_sign, turn):
            self.calls.append((speed_sign, turn))
            self.x -= speed_sign * 0.1
            return None, 5.0, False, False, {"collision": None}

        def front_distance_m(self):
            return self.x

        def reset(self):
            self.x = 2.0

    model, G, drv = bridge(board, tau_s=1e-6, deadband=0.0)
    world = FakeWorld()
    car = sim.SimCar(world, model.a, model.b)
    drv.a.drive(1.0)                     # left full ahead (EN at 100 %), right braked:
    drv.b.brake()                        # no PWM ripple, so the speeds are exactly 1 and 0
    board.clock.sleep(0.35)
    assert car.front_distance_m() == pytest.approx(2.0 - 3 * 0.5 * 0.1, abs=1e-6)
    assert world.calls[-1] == pytest.approx((0.5, -0.5), abs=1e-6)


def test_virtual_clock_runs_periodic_jobs_at_their_exact_times():
    clock = sim.VirtualClock(tick_s=0.0)
    seen = []
    job = clock.every(0.25, seen.append)
    clock.sleep(1.0)
    job.cancel()
    clock.sleep(1.0)
    assert seen == pytest.approx([0.25, 0.5, 0.75, 1.0])


def test_a_stuck_echo_is_polled_at_the_ping_cycle_not_in_a_hot_loop(board):
    sim.SimHCSR04(board, 23, 24, distance=1.0, fault="stuck_high")
    s = HCSR04(sim.make_gpio(board), 23, 24)
    t0 = board.clock.peek()
    readings = [s.read() for _ in range(10)]
    assert all(r.status == "stuck_high" for r in readings)
    assert board.clock.peek() - t0 >= 9 * 0.06


def test_a_stop_from_a_virtual_timer_inside_a_drive_call_does_not_deadlock(board):
    import threading
    model, G, drv = bridge(board)
    job = board.clock.every(board.clock.tick_s / 2, lambda now: drv.a.stop())   # due inside the next write
    t = threading.Thread(target=drv.a.drive, args=(0.5,), daemon=True)
    t.start()
    t.join(5.0)
    job.cancel()           # else it fires again whenever this board's clock is read, even from a PWM's __del__
    assert not t.is_alive()
