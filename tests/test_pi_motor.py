"""The L298N motor model: PWM on any bridge pin settles at the duty, through the motor's time constant."""
import math

import pytest

from qavoid.pi import sim
from pi_scripts.threadcheck import no_threads_left  # noqa: F401 (autouse: no thread outlives a test)


@pytest.fixture
def board():
    return sim.Board(clock=sim.VirtualClock(tick_s=0.0))


def gpio(board, *pins):
    G = sim.make_gpio(board)
    G.setmode(G.BCM)
    G.setup(list(pins), G.OUT, initial=G.LOW)
    return G


def samples(board, motor, start_s, period_s, n):
    out = []
    for k in range(n):
        board.clock.sleep_until(start_s + k * period_s)
        out.append(motor.speed())
    return out


def test_30_percent_pwm_on_a_direction_pin_of_a_two_pin_board_settles_at_0_3(board):
    bridge = sim.SimL298N(board, in1=10, in2=9)          # no enable pin: tied high
    G = gpio(board, 10, 9)
    pwm = G.PWM(10, 50)
    pwm.start(30)
    got = samples(board, bridge.a, 1.0, 0.013, 40)       # after 20 time constants, every 13 ms
    assert all(abs(v - 0.3) <= 0.05 for v in got)
    assert sum(got) / len(got) == pytest.approx(0.3, abs=0.02)
    assert bridge.a.settled_speed() == pytest.approx(0.3, abs=1e-6)
    assert bridge.a.mode() == "forward"
    pwm.ChangeDutyCycle(0)
    board.clock.sleep(1.0)
    assert bridge.a.mode() == "brake" and abs(bridge.a.speed()) < 1e-6


def test_pwm_on_the_other_direction_pin_reverses_and_on_the_enable_pin_scales_too(board):
    two_pin = sim.SimL298N(board, in1=10, in2=9)
    with_en = sim.SimL298N(board, ena=18, in1=5, in2=6)
    G = gpio(board, 10, 9, 18, 5, 6)
    backwards, enable = G.PWM(9, 20), G.PWM(18, 1000)    # kept: a PWM object stops when freed
    backwards.start(60)                                   # CamJam's 20 Hz, on "backwards"
    G.output(5, 1)
    enable.start(45)
    board.clock.sleep(1.0)
    assert two_pin.a.settled_speed() == pytest.approx(-0.6, abs=1e-6)
    assert with_en.a.settled_speed() == pytest.approx(0.45, abs=1e-6)
    assert with_en.a.speed() == pytest.approx(0.45, abs=0.01)   # 1 kHz: almost no ripple
    assert two_pin.a.mode() == "reverse" and with_en.a.mode() == "forward"


def test_speed_jumped_in_closed_form_matches_a_fine_euler_integration(board):
    bridge = sim.SimL298N(board, in1=10, in2=9, tau_s=0.03)
    G = gpio(board, 10, 9)
    pwm = G.PWM(10, 37)
    pwm.start(70)
    t0 = board.clock.peek()
    w, dt, t = 0.0, 2e-6, t0                 # brute force: dw/dt = (u - w) / tau on the raw levels
    while t < t0 + 0.25:
        u = board.level(10, t + dt / 2) - board.level(9, t + dt / 2)
        w += (u - w) / 0.03 * dt
        t += dt
    assert bridge.a.speed(t0 + 0.25) == pytest.approx(w, abs=2e-3)


def test_a_step_on_a_static_pin_is_the_exact_first_order_response(board):
    bridge = sim.SimL298N(board, in1=10, in2=9, tau_s=0.05)
    G = gpio(board, 10, 9)
    G.output(9, 1)                          # reverse, full
    t0 = board.clock.peek()
    for dt in (0.01, 0.05, 0.2):
        assert bridge.a.speed(t0 + dt) == pytest.approx(-(1 - math.exp(-dt / 0.05)), abs=1e-9)


def test_bridge_arguments_are_checked():
    b = sim.Board(clock=sim.VirtualClock())
    with pytest.raises(ValueError, match="in1 and in2"):
        sim.SimL298N(b, ena=18, in1=5)
    with pytest.raises(ValueError, match="in3 and in4"):
        sim.SimL298N(b, in1=5, in2=6, in3=7)
    with pytest.raises(ValueError, match="tau_s"):
        sim.SimL298N(b, in1=5, in2=6, tau_s=0)
