"""A simulated ``lgpio`` module (the Python binding of the lg library) on a simulated Board.

It is what rpi-lgpio sits on, and what gpiozero's default pin factory on Raspberry Pi OS
bookworm (``LGPIOFactory``) calls; :func:`qavoid.pi.sim.install` puts it in ``sys.modules`` as
``lgpio`` with ``library="rpi-lgpio"`` (wherever rpi-lgpio is installed, lgpio is too). It
covers the calls gpiozero's lgpio pin factory makes: ``gpiochip_open``/``close``,
``gpio_claim_input``/``output``/``alert``, ``gpio_free``, ``gpio_read``/``write``,
``gpio_get_mode``, ``gpio_set_debounce_micros``, ``tx_pwm`` (software PWM, 0 Hz stops it) and
``callback`` (alerts, delivered on one thread as ``func(chip, gpio, level, tick_ns)``). lg's
debounce reports an edge once the line has been stable for the debounce time. Errors are
``lgpio.error``; a call on a line not claimed through this handle fails with "GPIO not
allocated", as lgpio's does. No SPI, I2C, serial or notification pipes.
"""
import types

from . import board as _board
from .events import BOTH, FALLING, NO_BOUNCE, RISING, EdgeEngine

SET_ACTIVE_LOW, SET_OPEN_DRAIN, SET_OPEN_SOURCE = 4, 8, 16
SET_PULL_UP, SET_PULL_DOWN, SET_PULL_NONE = 32, 64, 128
RISING_EDGE, FALLING_EDGE, BOTH_EDGES = 1, 2, 3
_IS_OUT, _IS_PULL_UP, _IS_PULL_DOWN, _IS_BIAS_DISABLE = 1 << 1, 1 << 5, 1 << 6, 1 << 7
_IS_LG_INPUT, _IS_LG_OUTPUT, _IS_LG_ALERT = 1 << 8, 1 << 9, 1 << 10
_EDGES = {RISING_EDGE: RISING, FALLING_EDGE: FALLING, BOTH_EDGES: BOTH}


class LgpioError(Exception):
    """``lgpio.error`` (its ``str`` is lgpio's message); rpi-lgpio lets it through to its callers."""


LgpioError.__module__, LgpioError.__name__, LgpioError.__qualname__ = "lgpio", "error", "error"


class _Callback:
    """What ``lgpio.callback`` returns: ``cancel()`` stops the alerts."""

    def __init__(self, lg, gpio):
        self._lg, self.gpio = lg, gpio

    def cancel(self):
        self._lg._cancel(self.gpio)


class SimLgpio:
    """The state behind one simulated ``lgpio`` module (one process)."""

    def __init__(self, board):
        self.board = board
        self.chips = {}          # handle -> chip number
        self.claims = {}         # bcm -> {"handle", "kind": input|output|alert, "flags", "edge"}
        self.bounce_us = {}
        self.events = EdgeEngine(board, lambda bcm: bcm, debounce="stable", sysfs=False,
                                 calls="lgpio")
        self._next_handle = 0

    # -- chips and claims ------------------------------------------------------------------------
    def gpiochip_open(self, gpiochip):
        valid = {0, 4} if self.board.pi == 5 else {0}
        if gpiochip not in valid:
            raise LgpioError("can not open gpiochip")
        handle, self._next_handle = self._next_handle, self._next_handle + 1
        self.chips[handle] = gpiochip
        return handle

    def gpiochip_close(self, handle):
        self._chip(handle)
        for bcm in [b for b, c in self.claims.items() if c["handle"] == handle]:
            self.gpio_free(handle, bcm)
        del self.chips[handle]
        if not self.chips:
            self.events.close()
        return 0

    def _chip(self, handle):
        if handle not in self.chips:
            raise LgpioError("unknown handle")

    def _line(self, handle, gpio):
        self._chip(handle)
        if not (isinstance(gpio, int) and 0 <= gpio < _board.N_GPIO):
            raise LgpioError("GPIO not 0-53")
        claim = self.claims.get(gpio)
        if claim is not None and claim["handle"] != handle:
            raise LgpioError("GPIO busy")
        return claim

    @staticmethod
    def _pull(flags):
        if flags & SET_PULL_UP:
            return _board.PULL_UP
        if flags & SET_PULL_DOWN:
            return _board.PULL_DOWN
        return _board.PULL_OFF

    def gpio_claim_input(self, handle, gpio, lFlags=0):
        self._line(handle, gpio)
        self._stop_pwm(gpio)
        self.board.set_function(gpio, _board.IN, self._pull(lFlags))
        self.claims[gpio] = {"handle": handle, "kind": "input", "flags": lFlags}
        return 0

    def gpio_claim_output(self, handle, gpio, level=0, lFlags=0):
        self._line(handle, gpio)
        self.board.write(gpio, level)
        self.board.set_function(gpio, _board.OUT, _board.PULL_OFF)
        self.claims[gpio] = {"handle": handle, "kind": "output", "flags": lFlags}
        return 0

    def gpio_claim_alert(self, handle, gpio, eFlags, lFlags=0, notify_handle=None):
        self._line(handle, gpio)
        if eFlags not in _EDGES:
            raise LgpioError("bad event request")
        self.gpio_claim_input(handle, gpio, lFlags)
        self.claims[gpio].update(kind="alert", edge=eFlags)
        return 0

    def gpio_free(self, handle, gpio):
        if self._line(handle, gpio) is None:
            raise LgpioError("GPIO not allocated")
        self._cancel(gpio)
        self._stop_pwm(gpio)
        del self.claims[gpio]       # the line keeps its state: lgpio only lets go of it
        return 0

    def gpio_get_mode(self, handle, gpio):
        claim = self._line(handle, gpio)
        pin = self.board.pins[gpio]
        mode = _IS_OUT if pin.function == _board.OUT else 0
        mode |= {_board.PULL_UP: _IS_PULL_UP, _board.PULL_DOWN: _IS_PULL_DOWN,
                 _board.PULL_OFF: _IS_BIAS_DISABLE}[pin.pull] if pin.function != _board.OUT else 0
        if claim is not None:
            mode |= {"input": _IS_LG_INPUT, "output": _IS_LG_OUTPUT, "alert": _IS_LG_ALERT}[claim["kind"]]
        return mode

    # -- levels ----------------------------------------------------------------------------------
    def gpio_read(self, handle, gpio):
        if self._line(handle, gpio) is None:
            raise LgpioError("GPIO not allocated")
        with self.board.lock:
            t = self.board.clock.now()
            self.events.poll(t)
            return self.board.level(gpio, t)

    def gpio_write(self, handle, gpio, level):
        claim = self._line(handle, gpio)
        if claim is None:
            raise LgpioError("GPIO not allocated")
        if claim["kind"] != "output":
            raise LgpioError("GPIO not set as an output")
        self._stop_pwm(gpio)
        self.board.write(gpio, level)
        return 0

    def tx_pwm(self, handle, gpio, pwm_frequency, pwm_duty_cycle, pulse_offset=0, pulse_cycles=0):
        claim = self._line(handle, gpio)
        if claim is None:
            raise LgpioError("GPIO not allocated")
        if pwm_frequency == 0:
            self._stop_pwm(gpio)
            return 0
        if claim["kind"] != "output" or not 0.1 <= pwm_frequency <= 10000 \
                or not 0 <= pwm_duty_cycle <= 100:
            raise LgpioError("bad PWM micros")
        self.board.set_pwm(gpio, float(pwm_frequency), float(pwm_duty_cycle))
        return 0

    def _stop_pwm(self, gpio):
        if self.board.pins[gpio].pwm is not None:
            self.board.set_pwm(gpio, None, None)

    # -- alerts --------------------------------------------------------------------------------
    def gpio_set_debounce_micros(self, handle, gpio, debounce_micros):
        self._line(handle, gpio)
        if debounce_micros < 0:
            raise LgpioError("bad debounce microseconds")
        self.bounce_us[gpio] = int(debounce_micros)
        return 0

    def callback(self, handle, gpio, edge=RISING_EDGE, func=None):
        claim = self._line(handle, gpio)
        if claim is None or claim["kind"] != "alert":
            raise LgpioError("GPIO not allocated for alerts")
        chip = self.chips[handle]
        us = self.bounce_us.get(gpio, 0)

        def deliver(bcm, level, t):
            func(chip, bcm, level, int(round(t * 1e9)))

        self.events.remove(gpio)
        self.events.add(gpio, _EDGES[edge], us / 1000.0 if us else NO_BOUNCE, deliver)
        return _Callback(self, gpio)

    def _cancel(self, gpio):
        self.events.remove(gpio)


_FUNCTIONS = ("gpiochip_open", "gpiochip_close", "gpio_claim_input", "gpio_claim_output",
              "gpio_claim_alert", "gpio_free", "gpio_get_mode", "gpio_read", "gpio_write", "tx_pwm",
              "gpio_set_debounce_micros", "callback")


def make_lgpio(board):
    """A fresh simulated ``lgpio`` module object on ``board``."""
    state = SimLgpio(board)
    mod = types.ModuleType("lgpio", "Simulated lgpio (qavoid.pi.sim): the calls gpiozero makes.")
    for name in _FUNCTIONS:
        setattr(mod, name, getattr(state, name))
    for name, value in dict(SET_ACTIVE_LOW=SET_ACTIVE_LOW, SET_OPEN_DRAIN=SET_OPEN_DRAIN,
                            SET_OPEN_SOURCE=SET_OPEN_SOURCE, SET_PULL_UP=SET_PULL_UP,
                            SET_PULL_DOWN=SET_PULL_DOWN, SET_PULL_NONE=SET_PULL_NONE,
                            SET_BIAS_PULL_UP=SET_PULL_UP, SET_BIAS_PULL_DOWN=SET_PULL_DOWN,
                            SET_BIAS_DISABLE=SET_PULL_NONE, RISING_EDGE=RISING_EDGE,
                            FALLING_EDGE=FALLING_EDGE, BOTH_EDGES=BOTH_EDGES).items():
        setattr(mod, name, value)
    mod.error = LgpioError
    mod._sim = state
    return mod
