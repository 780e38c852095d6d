"""The simulated RPi.GPIO against the facts of RPi.GPIO 0.7.1's C source: constants, checks, messages."""
import inspect
import sys
import time
import warnings

import pytest

from qavoid.pi import sim
from qavoid.pi.sim import rpigpio
from pi_scripts.threadcheck import no_threads_left  # noqa: F401 (autouse: no thread outlives a test)

MODE_MSG = "Please set pin numbering mode using GPIO.setmode(GPIO.BOARD) or GPIO.setmode(GPIO.BCM)"
INVALID = "The channel sent is invalid on a Raspberry Pi"
IN_USE = ("This channel is already in use, continuing anyway.  "
          "Use GPIO.setwarnings(False) to disable warnings.")
NOTHING = ("No channels have been set up yet - nothing to clean up!  "
           "Try cleaning up at the end of your program instead!")


@pytest.fixture
def board():
    return sim.Board(clock=sim.VirtualClock())


@pytest.fixture
def GPIO(board):
    return sim.make_gpio(board)


def test_constants_have_the_values_of_rpi_gpio_0_7_1(GPIO):
    expected = dict(HIGH=1, LOW=0, OUT=0, IN=1, BOARD=10, BCM=11, UNKNOWN=-1, PUD_OFF=20,
                    PUD_DOWN=21, PUD_UP=22, RISING=31, FALLING=32, BOTH=33, SERIAL=40, SPI=41,
                    I2C=42, HARD_PWM=43)
    assert {k: getattr(GPIO, k) for k in expected} == expected
    assert GPIO.VERSION == "0.7.1"
    assert GPIO.RPI_INFO == {'P1_REVISION': 3, 'REVISION': 'a02082', 'TYPE': 'Pi 3 Model B',
                             'MANUFACTURER': 'Sony UK', 'PROCESSOR': 'BCM2837', 'RAM': '1G'}
    assert GPIO.RPI_REVISION == 3
    assert not hasattr(GPIO, "PUD_DISABLE")
    assert GPIO.PWM.__module__ + "." + GPIO.PWM.__qualname__ == "RPi.GPIO.PWM"


def test_keyword_names_match_the_c_kwlists(GPIO):
    params = lambda f: list(inspect.signature(f).parameters)
    assert params(GPIO.setup) == ["channel", "direction", "pull_up_down", "initial"]
    assert params(GPIO.add_event_detect) == ["gpio", "edge", "callback", "bouncetime"]
    assert params(GPIO.add_event_callback) == ["gpio", "callback"]
    assert params(GPIO.wait_for_edge) == ["channel", "edge", "bouncetime", "timeout"]
    assert params(GPIO.cleanup) == ["channel"]
    GPIO.setmode(GPIO.BCM)
    GPIO.setup(channel=17, direction=GPIO.IN, pull_up_down=GPIO.PUD_UP)
    GPIO.add_event_detect(gpio=17, edge=GPIO.RISING, bouncetime=-666)   # gpiozero passes -666
    with pytest.raises(TypeError):
        GPIO.setmode(mode=GPIO.BCM)      # METH_VARARGS without kwlist


def test_mode_errors_and_their_order(GPIO):
    assert GPIO.getmode() is None
    with pytest.raises(ValueError, match="^An invalid mode was passed to setmode\\(\\)$"):
        GPIO.setmode(666)
    GPIO.setmode(GPIO.BCM)
    assert GPIO.getmode() == GPIO.BCM
    GPIO.setmode(GPIO.BCM)       # the same mode again is fine
    with pytest.raises(ValueError) as e:
        GPIO.setmode(666)        # the "different mode" check runs first
    assert str(e.value) == "A different mode has already been set!"
    with pytest.raises(ValueError, match="^A different mode has already been set!$"):
        GPIO.setmode(GPIO.BOARD)


def test_no_mode_set_gives_the_exact_message(GPIO):
    for call in (lambda: GPIO.setup(18, GPIO.OUT), lambda: GPIO.input(18),
                 lambda: GPIO.output(18, 1), lambda: GPIO.PWM(18, 50)):
        with pytest.raises(RuntimeError) as e:
            call()
        assert str(e.value) == MODE_MSG


def test_setup_checks_run_in_the_c_order(GPIO):
    # direction is checked before the mode, so no mode + bad direction -> the direction error
    with pytest.raises(ValueError, match="^An invalid direction was passed to setup\\(\\)$"):
        GPIO.setup(18, 5)
    with pytest.raises(ValueError, match="^Channel must be an integer or list/tuple of integers$"):
        GPIO.setup("18", GPIO.OUT)
    with pytest.raises(ValueError, match="^pull_up_down parameter is not valid for outputs$"):
        GPIO.setup(18, GPIO.OUT, pull_up_down=GPIO.PUD_UP)
    with pytest.raises(ValueError, match="^initial parameter is not valid for inputs$"):
        GPIO.setup(18, GPIO.IN, initial=GPIO.HIGH)
    with pytest.raises(ValueError, match="^Invalid value for pull_up_down - should be either PUD_OFF, PUD_UP or PUD_DOWN$"):
        GPIO.setup(18, GPIO.IN, pull_up_down=99)
    with pytest.raises(TypeError):
        GPIO.setup(18, GPIO.OUT, initial=None)     # "i" format: int expected
    with pytest.raises(RuntimeError, match="^Please set pin numbering mode"):
        GPIO.setup(18, GPIO.OUT)


def test_bcm_accepts_0_to_53_and_nothing_else(GPIO):
    GPIO.setmode(GPIO.BCM)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for ch in range(54):
            GPIO.setup(ch, GPIO.IN)
    for bad in (-1, 54, 100):
        with pytest.raises(ValueError) as e:
            GPIO.setup(bad, GPIO.IN)
        assert str(e.value) == INVALID


def test_board_mode_maps_the_40_pin_header(GPIO, board):
    reference = {3: 2, 5: 3, 7: 4, 8: 14, 10: 15, 11: 17, 12: 18, 13: 27, 15: 22, 16: 23, 18: 24,
                 19: 10, 21: 9, 22: 25, 23: 11, 24: 8, 26: 7, 29: 5, 31: 6, 32: 12, 33: 13, 35: 19,
                 36: 16, 37: 26, 38: 20, 40: 21}
    GPIO.setmode(GPIO.BOARD)
    for pin in range(-1, 43):
        if pin in reference:
            GPIO.setup(pin, GPIO.OUT, initial=GPIO.HIGH)
            assert board.pins[reference[pin]].function == GPIO.OUT
            assert board.level(reference[pin]) == 1
        else:   # power, ground, ID_SD/ID_SC (27, 28) and off the header
            with pytest.raises(ValueError, match=f"^{INVALID}$"):
                GPIO.setup(pin, GPIO.OUT)


def test_setup_with_a_list_sets_up_channels_before_a_bad_one(GPIO, board):
    GPIO.setmode(GPIO.BOARD)
    LED_PIN, GND_PIN = 12, 6
    with pytest.raises(ValueError, match=f"^{INVALID}$"):
        GPIO.setup([LED_PIN, GND_PIN], GPIO.OUT)
    assert GPIO.gpio_function(LED_PIN) == GPIO.OUT
    with pytest.raises(ValueError, match="^Channel must be an integer$"):
        GPIO.setup([11, "x"], GPIO.OUT)


def test_output_errors_and_messages(GPIO, board):
    GPIO.setmode(GPIO.BCM)
    GPIO.setup(17, GPIO.IN)
    GPIO.setup([22, 23], GPIO.OUT)
    with pytest.raises(RuntimeError) as e:
        GPIO.output(17, 1)
    assert str(e.value) == "The GPIO channel has not been set up as an OUTPUT"
    with pytest.raises(RuntimeError, match="^The GPIO channel has not been set up as an OUTPUT$"):
        GPIO.output(5, 1)                       # never set up
    with pytest.raises(ValueError, match="^Value must be an integer/boolean or a list/tuple of integers/booleans$"):
        GPIO.output(22, 1.0)
    with pytest.raises(ValueError, match="^Channel must be an integer or list/tuple of integers$"):
        GPIO.output(22.0, 1)
    with pytest.raises(RuntimeError, match="^Number of channels != number of values$"):
        GPIO.output([22, 23], [1])
    with pytest.raises(RuntimeError, match="^Number of channels != number of values$"):
        GPIO.output(22, [1])
    with pytest.raises(ValueError, match="^Value must be an integer or boolean$"):
        GPIO.output([22, 23], [1, 0.5])
    with pytest.raises(ValueError, match=f"^{INVALID}$"):
        GPIO.output(60, 1)
    GPIO.output([22, 23], 1)                     # one value for every channel
    assert (board.level(22), board.level(23)) == (1, 1)
    GPIO.output((22, 23), (True, 0))
    assert (board.level(22), board.level(23)) == (1, 0)
    GPIO.output(23, 7)                           # any non-zero int is HIGH
    assert GPIO.input(23) == 1 and type(GPIO.input(23)) is int   # reads back an output latch


def test_input_needs_setup_and_reads_pulls_and_wires(GPIO, board):
    GPIO.setmode(GPIO.BCM)
    with pytest.raises(RuntimeError, match="^You must setup\\(\\) the GPIO channel first$"):
        GPIO.input(4)
    GPIO.setup(4, GPIO.IN, pull_up_down=GPIO.PUD_UP)
    GPIO.setup(5, GPIO.IN, pull_up_down=GPIO.PUD_DOWN)
    assert all(GPIO.input(4) == 1 for _ in range(1000))
    assert all(GPIO.input(5) == 0 for _ in range(1000))
    board.connect(5, 6)          # a wire from output 6 to input 5 overrides the pull
    GPIO.setup(6, GPIO.OUT, initial=GPIO.HIGH)
    assert GPIO.input(5) == 1
    GPIO.output(6, GPIO.LOW)
    assert GPIO.input(5) == 0


def test_setup_warns_for_a_channel_left_in_use_by_another_process(board):
    first = sim.make_gpio(board)
    first.setmode(first.BCM)
    first.setup(18, first.OUT)        # exits without cleanup: the pin stays an output
    second = sim.make_gpio(board)
    second.setmode(second.BCM)
    with pytest.warns(RuntimeWarning) as rec:
        second.setup(18, second.OUT)
    assert [str(w.message) for w in rec] == [IN_USE]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        second.setup(18, second.OUT)  # set up by this process now: no warning
        second.setwarnings(False)
        third = sim.make_gpio(board)
        third.setwarnings(False)
        third.setmode(third.BCM)
        third.setup(18, third.OUT)


def test_pull_on_i2c_pins_warns_about_the_physical_resistor(GPIO):
    GPIO.setmode(GPIO.BCM)
    with pytest.warns(RuntimeWarning, match="^A physical pull up resistor is fitted on this channel!$"):
        GPIO.setup(2, GPIO.IN, pull_up_down=GPIO.PUD_UP)


def test_cleanup_resets_mode_pins_and_warns_the_second_time(GPIO, board):
    GPIO.setmode(GPIO.BCM)
    GPIO.setup(18, GPIO.OUT, initial=GPIO.HIGH)
    GPIO.setup(17, GPIO.IN, pull_up_down=GPIO.PUD_UP)
    GPIO.cleanup(18)                     # one channel: mode kept
    assert GPIO.getmode() == GPIO.BCM
    assert board.pins[18].function == GPIO.IN
    with pytest.raises(RuntimeError, match="^You must setup"):
        GPIO.input(18)
    GPIO.cleanup()
    assert GPIO.getmode() is None        # cleanup() unsets the numbering mode
    assert board.pins[17].function == GPIO.IN and board.pins[17].pull == 0   # PUD_OFF
    with pytest.warns(RuntimeWarning) as rec:
        GPIO.cleanup()
    assert [str(w.message) for w in rec] == [NOTHING]
    GPIO.setwarnings(False)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        GPIO.cleanup()
    with pytest.raises(ValueError, match="^Channel must be an integer or list/tuple of integers$"):
        GPIO.cleanup("all")


def test_gpio_function_reports_the_pin_function_without_setup(GPIO, board):
    GPIO.setmode(GPIO.BCM)
    assert GPIO.gpio_function(18) == GPIO.IN
    board.pins[2].function = GPIO.I2C
    assert GPIO.gpio_function(2) == GPIO.I2C
    with pytest.warns(RuntimeWarning, match="already in use"):
        GPIO.setup(2, GPIO.IN)


def test_integer_arguments_reject_floats_and_strings(GPIO):
    GPIO.setmode(GPIO.BCM)
    GPIO.setup(17, GPIO.IN)
    with pytest.raises(TypeError):
        GPIO.input(17.0)
    with pytest.raises(TypeError):
        GPIO.wait_for_edge(17, GPIO.RISING, timeout="beer")
    with pytest.raises(TypeError):
        GPIO.wait_for_edge(17, GPIO.RISING, timeout=1.5)
    with pytest.raises(TypeError):
        GPIO.add_event_detect(17, GPIO.RISING, bouncetime=None)


def test_install_makes_import_rpi_gpio_the_simulation_and_uninstall_restores(board):
    real_sleep, real_time = time.sleep, time.time
    try:
        G = sim.install(board)
        import RPi.GPIO as imported
        from RPi import GPIO as from_imported
        assert imported is G and from_imported is G and sim.installed() is G
        assert time.sleep is not real_sleep         # virtual clock: time is patched
        t0 = time.time()
        time.sleep(5.0)
        assert 5.0 <= time.time() - t0 < 5.001
    finally:
        sim.uninstall()
    assert "RPi.GPIO" not in sys.modules and "RPi" not in sys.modules
    assert time.sleep is real_sleep and time.time is real_time
    G = sim.install()                               # real clock: time is left alone
    try:
        assert time.sleep is real_sleep and time.perf_counter is not None
        assert sys.modules["RPi.GPIO"] is G
    finally:
        sim.uninstall()
