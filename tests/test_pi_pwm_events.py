"""Software PWM and edge detection of the simulated RPi.GPIO, checked against soft_pwm.c / event_gpio.c semantics."""
import threading
import time

import pytest

from qavoid.pi import sim
from pi_scripts.threadcheck import no_threads_left  # noqa: F401 (autouse: no thread outlives a test)


@pytest.fixture
def board():
    return sim.Board(clock=sim.VirtualClock(tick_s=0.0))


@pytest.fixture
def GPIO(board):
    G = sim.make_gpio(board)
    G.setmode(G.BCM)
    return G


def sample_duty(board, bcm, t0, period_s, n=1000):
    """Fraction of HIGH samples over one period, from the board's levels (an independent count)."""
    times = [t0 + period_s * (k + 0.5) / n for k in range(n)]
    return sum(board.levels_at(bcm, times)) / n


def test_pwm_wave_has_the_requested_frequency_and_duty(GPIO, board):
    GPIO.setup(18, GPIO.OUT)
    p = GPIO.PWM(18, 50)
    p.start(30)
    t0 = board.clock.peek()
    assert sample_duty(board, 18, t0, 0.02) == pytest.approx(0.30, abs=0.002)
    # the next rising edge comes one period (20 ms) after the start
    assert board.next_change(18, t0 + 0.0061) == pytest.approx(t0 + 0.020)
    p.ChangeDutyCycle(0)
    assert sample_duty(board, 18, t0, 0.02) == 0.0        # 0 keeps the pin LOW
    p.ChangeDutyCycle(100)
    assert sample_duty(board, 18, t0, 0.02) == 1.0        # 100 keeps it HIGH
    p.ChangeFrequency(1000)
    p.ChangeDutyCycle(50)
    assert sample_duty(board, 18, t0, 0.001) == pytest.approx(0.5, abs=0.002)
    assert board.pwm_trace[-1][2:] == (1000, 50)


def test_pwm_errors_and_one_object_per_channel(GPIO):
    GPIO.setup(17, GPIO.IN)
    with pytest.raises(RuntimeError, match="^You must setup\\(\\) the GPIO channel as an output first$"):
        GPIO.PWM(17, 50)
    GPIO.setup(18, GPIO.OUT)
    with pytest.raises(ValueError, match="^frequency must be greater than 0.0$"):
        GPIO.PWM(18, 0)
    p = GPIO.PWM(18, 50)
    with pytest.raises(RuntimeError, match="^A PWM object already exists for this GPIO channel$"):
        GPIO.PWM(18, 49)
    for bad in (-1, 100.5):
        with pytest.raises(ValueError, match="^dutycycle must have a value from 0.0 to 100.0$"):
            p.start(bad)
        with pytest.raises(ValueError, match="^dutycycle must have a value from 0.0 to 100.0$"):
            p.ChangeDutyCycle(bad)
    with pytest.raises(ValueError, match="^frequency must be greater than 0.0$"):
        p.ChangeFrequency(-5)
    with pytest.raises(TypeError):
        p.start("50")
    p.stop()
    q = GPIO.PWM(18, 20)            # allowed again after stop()
    q.start(10)


def test_pwm_stop_drives_low_and_restart_comes_back_at_1000_hz(GPIO, board):
    GPIO.setup(18, GPIO.OUT)
    p = GPIO.PWM(18, 50)
    p.start(100)
    p.start(40)                     # a second start only changes the duty
    assert board.pwm_trace[-1][2:] == (50, 40)
    p.stop()
    assert board.level(18) == 0 and board.pwm_trace[-1][2:] == (None, None)
    p.start(40)                     # the soft_pwm.c quirk: a fresh record at the default 1000 Hz
    assert board.pwm_trace[-1][2:] == (1000.0, 40)


def test_pwm_object_that_goes_out_of_scope_stops(GPIO, board):
    GPIO.setup(18, GPIO.OUT)
    p = GPIO.PWM(18, 50)
    p.start(100)
    assert board.level(18) == 1
    del p
    assert board.level(18) == 0
    GPIO.PWM(18, 50)                # the record is gone with it


def test_cleanup_does_not_stop_pwm_but_the_pin_is_an_input(GPIO, board):
    GPIO.setup(18, GPIO.OUT)
    p = GPIO.PWM(18, 50)
    p.start(100)
    GPIO.cleanup(18)
    assert board.pins[18].function == GPIO.IN and board.level(18) == board.floating_level
    p.stop()                        # later stop is silent and harmless


def wire_input(GPIO, board, inp=17, out=27, **setup):
    board.connect(inp, out)
    GPIO.setup(out, GPIO.OUT, initial=GPIO.LOW)
    GPIO.setup(inp, GPIO.IN, **setup)


def test_event_detected_latches_once_per_edge(GPIO, board):
    wire_input(GPIO, board)
    assert GPIO.event_detected(17) is False        # no detection added: False
    GPIO.add_event_detect(17, GPIO.RISING)
    assert GPIO.event_detected(17) is False        # no spurious event at registration
    GPIO.output(27, 1)
    assert GPIO.event_detected(17) is True
    assert GPIO.event_detected(17) is False
    GPIO.output(27, 0)                             # a falling edge is not reported for RISING
    assert GPIO.event_detected(17) is False
    with pytest.raises(RuntimeError, match="^Conflicting edge detection already enabled for this GPIO channel$"):
        GPIO.add_event_detect(17, GPIO.FALLING)
    GPIO.remove_event_detect(17)
    GPIO.remove_event_detect(17)                   # no error the second time
    GPIO.output(27, 1)
    assert GPIO.event_detected(17) is False


def test_event_detect_errors(GPIO, board):
    GPIO.setup(18, GPIO.OUT)
    GPIO.setup(17, GPIO.IN)
    with pytest.raises(RuntimeError, match="^You must setup\\(\\) the GPIO channel as an input first$"):
        GPIO.add_event_detect(18, GPIO.RISING)
    with pytest.raises(ValueError, match="^The edge must be set to RISING, FALLING or BOTH$"):
        GPIO.add_event_detect(17, GPIO.HIGH)
    with pytest.raises(ValueError, match="^Bouncetime must be greater than 0$"):
        GPIO.add_event_detect(17, GPIO.RISING, bouncetime=0)
    with pytest.raises(TypeError, match="^Parameter must be callable$"):
        GPIO.add_event_detect(17, GPIO.RISING, callback=None)
    with pytest.raises(RuntimeError, match="^Add event detection using add_event_detect first before adding a callback$"):
        GPIO.add_event_callback(17, print)
    with pytest.raises(TypeError, match="^Parameter must be callable$"):
        GPIO.add_event_callback(17, 5)
    with pytest.raises(ValueError, match="^Timeout must be greater than 0$"):
        GPIO.wait_for_edge(17, GPIO.RISING, timeout=0)
    GPIO.add_event_detect(17, GPIO.RISING, callback=print)
    with pytest.raises(RuntimeError, match="^Conflicting edge detection events already exist for this GPIO channel$"):
        GPIO.wait_for_edge(17, GPIO.RISING, timeout=10)


def wait_until(predicate, timeout_s=2.0):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end and not predicate():
        time.sleep(0.001)
    return predicate()


def test_callbacks_run_in_order_get_the_board_channel_and_errors_are_swallowed(board, capsys):
    G = sim.make_gpio(board)
    G.setmode(G.BOARD)
    board.connect(17, 27)                          # BOARD 11 = BCM 17, BOARD 13 = BCM 27
    G.setup(13, G.OUT, initial=G.LOW)
    G.setup(11, G.IN)
    seen = []
    G.add_event_detect(11, G.BOTH, callback=lambda ch: seen.append(("first", ch)))
    G.add_event_callback(11, lambda ch: 1 / 0)
    G.add_event_callback(11, lambda ch: seen.append(("third", ch)))
    G.output(13, 1)
    G.output(13, 0)
    assert wait_until(lambda: len(seen) == 4)
    assert seen == [("first", 11), ("third", 11)] * 2
    assert capsys.readouterr().err.count("ZeroDivisionError") == 2


def test_bouncetime_drops_edges_within_the_window_of_the_last_reported_one(GPIO, board):
    wire_input(GPIO, board)
    clock = board.clock
    GPIO.add_event_detect(17, GPIO.RISING, bouncetime=200)
    reported = 0
    for dt in (0.0, 0.05, 0.10, 0.25, 0.30):       # rising edges at these times after t0
        clock.sleep_until(10.0 + dt)
        GPIO.output(27, 1)
        reported += GPIO.event_detected(17)
        clock.sleep(0.001)
        GPIO.output(27, 0)
    assert reported == 2                           # at 0.00 and 0.25 (0.30 is within 200 ms of 0.25)


def test_edges_of_a_device_are_found_at_their_timestamps(board):
    G = sim.make_gpio(board)
    G.setmode(G.BCM)
    sonar = sim.SimHCSR04(board, trig=23, echo=24, distance=0.5)
    G.setup(23, G.OUT, initial=G.LOW)
    G.setup(24, G.IN)
    times = []
    G.add_event_detect(24, G.BOTH, callback=lambda ch: times.append(board.clock.peek()))
    G.output(23, 1)
    board.clock.sleep(20e-6)
    G.output(23, 0)
    board.clock.sleep(0.01)                        # virtual time passes; the edges are found on the way
    assert wait_until(lambda: len(times) == 2)
    rec = G._sim.events.records[24]
    assert rec.lastcall - sonar.pings[0][0] == pytest.approx(430e-6 + 2 * 0.5 / 343, abs=1e-8)


def test_wait_for_edge_times_out_with_none_after_timeout_ms(GPIO, board):
    wire_input(GPIO, board)
    t0 = board.clock.peek()
    assert GPIO.wait_for_edge(17, GPIO.RISING, timeout=250) is None
    assert board.clock.peek() - t0 == pytest.approx(0.250, abs=1e-6)


def test_wait_for_edge_returns_the_channel_when_another_thread_makes_the_edge():
    b = sim.Board()                                # real time
    G = sim.make_gpio(b)
    G.setmode(G.BCM)
    b.connect(17, 27)
    G.setup(27, G.OUT, initial=G.LOW)
    G.setup(17, G.IN)
    threading.Timer(0.05, G.output, (27, 1)).start()
    t0 = time.perf_counter()
    assert G.wait_for_edge(17, G.RISING, timeout=2000) == 17
    assert 0.04 < time.perf_counter() - t0 < 1.0
    assert G.wait_for_edge(17, G.FALLING, timeout=30) is None


def test_wait_for_edge_works_beside_add_event_detect_without_callbacks(GPIO, board):
    wire_input(GPIO, board)
    GPIO.add_event_detect(17, GPIO.RISING)
    board.clock.every(0.1, lambda now: GPIO.output(27, 1 - board.pins[27].latch))
    assert GPIO.wait_for_edge(17, GPIO.RISING, timeout=500) == 17
    assert GPIO.event_detected(17) is True


def test_pwm_and_event_checks_run_in_the_c_order(board):
    G = sim.make_gpio(board)
    with pytest.raises(TypeError, match="^Parameter must be callable$"):
        G.add_event_detect(17, G.RISING, callback=5)          # before the mode check
    with pytest.raises(RuntimeError, match="^Please set pin numbering mode"):
        G.add_event_detect(17, G.RISING)
    G.setmode(G.BCM)
    G.setup(17, G.IN)
    with pytest.raises(RuntimeError, match="as an output first"):
        G.PWM(17, 0)                                           # output check before the frequency
    G.setup(18, G.OUT)
    kept = G.PWM(18, 50)                                       # (an unreferenced PWM stops at once)
    with pytest.raises(RuntimeError, match="^A PWM object already exists"):
        G.PWM(18, 0)                                           # exists check before the frequency
    kept.stop()
    with pytest.raises(ValueError, match="^The edge must be set"):
        G.add_event_detect(17, 99, bouncetime=0)               # edge before bouncetime


def test_the_callback_thread_ends_when_detection_is_removed(GPIO, board):
    wire_input(GPIO, board)
    seen = []
    GPIO.add_event_detect(17, GPIO.RISING, callback=seen.append)
    thread = GPIO._sim.events._thread
    GPIO.output(27, 1)
    assert wait_until(lambda: seen == [17])
    GPIO.remove_event_detect(17)
    thread.join(2.0)
    assert not thread.is_alive()
    GPIO.add_event_detect(17, GPIO.FALLING, callback=seen.append)   # and a new one starts
    GPIO.output(27, 0)
    assert wait_until(lambda: seen == [17, 17])
