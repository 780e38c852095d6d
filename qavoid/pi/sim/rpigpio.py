"""An RPi.GPIO 0.7.1 work-alike backed by a simulated :class:`~qavoid.pi.sim.board.Board`.

:func:`make_gpio` returns a module object named ``RPi.GPIO`` with the same constants, functions,
signatures (keyword names included), check order, exception types, messages and RuntimeWarnings
as RPi.GPIO 0.7.1 (see the project's reference notes on the C source). Each module object is one
"process": it remembers which channels *it* set up, like the C library's ``gpio_direction``
array, while the board (pin functions and levels) outlives it, as real hardware does.

Edge detection lives in :mod:`qavoid.pi.sim.events`; this module checks the arguments.

``library`` picks which package answers ``import RPi.GPIO``:

* ``"rpi.gpio"``: RPi.GPIO 0.7.1 (apt ``python3-rpi.gpio``). On kernel 6.6+ (the board's
  ``system="bookworm"``) its sysfs edge detection fails ("Failed to add edge detection", "Error
  waiting for edge"); polling still works. On a Pi 5 the first ``setup`` or ``gpio_function``
  fails: "Cannot determine SOC peripheral base address". During ``wait_for_edge`` no Python
  signal handler runs (the C code waits with the GIL released and retries ``epoll_wait`` on
  EINTR with the full timeout): a Ctrl-C is raised as KeyboardInterrupt only once the edge or
  the timeout comes.
* ``"rpi-lgpio"``: rpi-lgpio (``python3-rpi-lgpio``, over lgpio and ``/dev/gpiochip``), as its
  "differences" page documents it: ``VERSION`` 0.7.2, ``RPI_INFO['RAM']`` like ``'1GB'``,
  ``gpio_function`` returns only IN or OUT, ``setup`` takes ``None`` for ``pull_up_down`` and
  ``initial``, debounce waits for the line to be stable for ``bouncetime``, a PWM object whose
  pin was switched to an input fails with ``lgpio.error: 'bad PWM micros'`` the next time it is
  used, edge detection works on every kernel and model, and ``wait_for_edge`` is a Python wait
  that Ctrl-C interrupts at once.
"""
import math
import operator
import types
import warnings

from . import board as _board
from .events import BOTH, FALLING, NO_BOUNCE as _NO_BOUNCE, RISING, EdgeEngine
from .lgpio import LgpioError
from .signals import DeferredSignals

HIGH, LOW = 1, 0
OUT, IN = 0, 1
BOARD, BCM, UNKNOWN = 10, 11, -1
PUD_OFF, PUD_DOWN, PUD_UP = 20, 21, 22
SERIAL, SPI, I2C, HARD_PWM = 40, 41, 42, 43
VERSION = "0.7.1"
RPI_INFO = {"P1_REVISION": 3, "REVISION": "a02082", "TYPE": "Pi 3 Model B",
            "MANUFACTURER": "Sony UK", "PROCESSOR": "BCM2837", "RAM": "1G"}
LIBRARIES = ("rpi.gpio", "rpi-lgpio")
MSG_PI5 = "Cannot determine SOC peripheral base address"

# physical header pin -> BCM GPIO on a 40-pin board (pin_to_gpio_rev3); missing pins are power/GND/ID
BOARD_TO_BCM = {3: 2, 5: 3, 7: 4, 8: 14, 10: 15, 11: 17, 12: 18, 13: 27, 15: 22, 16: 23, 18: 24,
                19: 10, 21: 9, 22: 25, 23: 11, 24: 8, 26: 7, 29: 5, 31: 6, 32: 12, 33: 13, 35: 19,
                36: 16, 37: 26, 38: 20, 40: 21}
BCM_TO_BOARD = {v: k for k, v in BOARD_TO_BCM.items()}

MSG_MODE = "Please set pin numbering mode using GPIO.setmode(GPIO.BOARD) or GPIO.setmode(GPIO.BCM)"
MSG_INVALID = "The channel sent is invalid on a Raspberry Pi"
MSG_CHANLIST = "Channel must be an integer or list/tuple of integers"
MSG_CHAN = "Channel must be an integer"
MSG_INPUT_FIRST = "You must setup() the GPIO channel as an input first"
MSG_EDGE = "The edge must be set to RISING, FALLING or BOTH"
MSG_BOUNCE = "Bouncetime must be greater than 0"
MSG_DUTY = "dutycycle must have a value from 0.0 to 100.0"
MSG_FREQ = "frequency must be greater than 0.0"
WARN_IN_USE = ("This channel is already in use, continuing anyway.  "
               "Use GPIO.setwarnings(False) to disable warnings.")
WARN_PULLUP = "A physical pull up resistor is fitted on this channel!"
WARN_CLEANUP = ("No channels have been set up yet - nothing to clean up!  "
                "Try cleaning up at the end of your program instead!")

_MISSING = object()        # callback not passed at all (an explicit None is an error in C)


def _i(x):
    """Parse like PyArg_ParseTuple's "i": ints and bools, TypeError for anything else."""
    return operator.index(x)


def _f(x):
    """Parse like "f": anything with __float__ (not str), else TypeError."""
    if isinstance(x, (str, bytes)) or not hasattr(x, "__float__"):
        raise TypeError(f"must be real number, not {type(x).__name__}")
    return float(x)


class SimGPIO:
    """The state of one RPi.GPIO "process" on a board; its bound methods become the module's functions."""

    def __init__(self, board, library="rpi.gpio"):
        if library not in LIBRARIES:
            raise ValueError(f"library must be one of {LIBRARIES}, got {library!r}")
        self.board, self.library = board, library
        self.lgpio = library == "rpi-lgpio"
        self._mode = None
        self._warnings = True
        self._direction = {}          # bcm -> IN/OUT, channels this process set up
        self._module_setup = False
        self._pwm = {}                # bcm -> {"freq", "duty", "running"} (soft_pwm.c records)
        self.events = EdgeEngine(board, self._channel_of,
                                 debounce="stable" if self.lgpio else "timestamp",
                                 sysfs=not self.lgpio)

    def _mmap(self):
        """RPi.GPIO's ``mmap_gpio_mem``: on a Pi 5 there are no BCM2835 registers to map."""
        if not self.lgpio and self.board.pi == 5:
            raise RuntimeError(MSG_PI5)

    # -- numbering ----------------------------------------------------------------------------
    def _gpio_number(self, channel):
        if self._mode not in (BOARD, BCM):
            raise RuntimeError(MSG_MODE)
        if self._mode == BCM:
            if not 0 <= channel <= 53:
                raise ValueError(MSG_INVALID)
            return channel
        if channel not in BOARD_TO_BCM:
            raise ValueError(MSG_INVALID)
        return BOARD_TO_BCM[channel]

    def _channel_of(self, bcm):
        return BCM_TO_BOARD.get(bcm, bcm) if self._mode == BOARD else bcm

    # -- mode and warnings ----------------------------------------------------------------------
    def setmode(self, mode, /):
        mode = _i(mode)
        if self._mode is not None and mode != self._mode:
            raise ValueError("A different mode has already been set!")
        if mode not in (BOARD, BCM):
            raise ValueError("An invalid mode was passed to setmode()")
        self._mode = mode

    def getmode(self, /):
        return self._mode

    def setwarnings(self, flag, /):
        self._warnings = bool(_i(flag))

    # -- setup / output / input -----------------------------------------------------------------
    def setup(self, channel, direction, pull_up_down=PUD_OFF, initial=-1):
        if self.lgpio:          # rpi-lgpio takes None for both
            pull_up_down = PUD_OFF if pull_up_down is None else pull_up_down
            initial = -1 if initial is None else initial
        direction, pud, initial = _i(direction), _i(pull_up_down), _i(initial)
        channels = _channel_list(channel)
        self._mmap()
        if direction not in (IN, OUT):
            raise ValueError("An invalid direction was passed to setup()")
        if direction == OUT and pud != PUD_OFF:
            raise ValueError("pull_up_down parameter is not valid for outputs")
        if direction == IN and initial != -1:
            raise ValueError("initial parameter is not valid for inputs")
        if pud not in (PUD_OFF, PUD_DOWN, PUD_UP):
            raise ValueError("Invalid value for pull_up_down - should be either PUD_OFF, PUD_UP or PUD_DOWN")
        self._module_setup = True
        for ch in channels:
            if not isinstance(ch, int):
                raise ValueError(MSG_CHAN)
            bcm = self._gpio_number(ch)
            pin = self.board.pins[bcm]
            if self._warnings and (pin.function not in (IN, OUT)
                                   or (bcm not in self._direction and pin.function == OUT)):
                warnings.warn(WARN_IN_USE, RuntimeWarning, stacklevel=2)
            if self._warnings and bcm in (2, 3) and pud in (PUD_UP, PUD_DOWN):
                warnings.warn(WARN_PULLUP, RuntimeWarning, stacklevel=2)
            if direction == OUT and initial in (LOW, HIGH):
                self.board.write(bcm, initial)      # before the switch to output: no glitch
            pull = {PUD_OFF: _board.PULL_OFF, PUD_DOWN: _board.PULL_DOWN, PUD_UP: _board.PULL_UP}[pud]
            self.board.set_function(bcm, direction, pull)
            self._direction[bcm] = direction

    def output(self, channel, value, /):
        if isinstance(channel, int):
            chans, chan_is_list = [channel], False
        elif isinstance(channel, (list, tuple)):
            chans, chan_is_list = list(channel), True
        else:
            raise ValueError(MSG_CHANLIST)
        if isinstance(value, int):
            values, value_is_list = None, False
        elif isinstance(value, (list, tuple)):
            values, value_is_list = list(value), True
        else:
            raise ValueError("Value must be an integer/boolean or a list/tuple of integers/booleans")
        if value_is_list and (not chan_is_list or len(chans) != len(values)):
            raise RuntimeError("Number of channels != number of values")
        for i, ch in enumerate(chans):
            if not isinstance(ch, int):
                raise ValueError(MSG_CHAN)
            v = value if values is None else values[i]
            if not isinstance(v, int):
                raise ValueError("Value must be an integer or boolean")
            bcm = self._gpio_number(ch)
            if self._direction.get(bcm) != OUT:
                raise RuntimeError("The GPIO channel has not been set up as an OUTPUT")
            self.board.write(bcm, 1 if v else 0)

    def input(self, channel, /):
        bcm = self._gpio_number(_i(channel))
        if bcm not in self._direction:
            raise RuntimeError("You must setup() the GPIO channel first")
        with self.board.lock:
            t = self.board.clock.now()
            self.events.poll(t)
            return self.board.level(bcm, t)

    def gpio_function(self, channel, /):
        bcm = self._gpio_number(_i(channel))
        self._mmap()
        self._module_setup = True
        f = self.board.pins[bcm].function
        if self.lgpio:          # the gpiochip device reports no alternate functions
            return OUT if f == OUT else IN
        return f if f in (IN, OUT, SERIAL, SPI, I2C, HARD_PWM) else UNKNOWN

    # -- cleanup ----------------------------------------------------------------------------------
    def cleanup(self, channel=_MISSING):
        if channel is _MISSING:        # only "not passed" means all: cleanup(None) is a ValueError in C
            chans = None
        elif isinstance(channel, int):
            chans = [channel]
        elif isinstance(channel, (list, tuple)):
            chans = list(channel)
        else:
            raise ValueError(MSG_CHANLIST)
        found = False
        if self._module_setup:
            if chans is None:
                self.events.remove()
                for bcm in sorted(self._direction):
                    self._reset(bcm)
                    found = True
                self._direction.clear()
                self._mode = None
            else:
                for ch in chans:
                    if not isinstance(ch, int):
                        raise ValueError(MSG_CHAN)
                    bcm = self._gpio_number(ch)
                    self.events.remove(bcm)
                    if bcm in self._direction:
                        self._reset(bcm)
                        del self._direction[bcm]
                        found = True
        if not found and self._warnings:
            warnings.warn(WARN_CLEANUP, RuntimeWarning, stacklevel=2)

    def _reset(self, bcm):
        # to INPUT with no pull. A soft-PWM thread keeps running; it has no effect on an input.
        self.board.set_function(bcm, IN, _board.PULL_OFF)

    # -- software PWM (soft_pwm.c) ------------------------------------------------------------
    def _pwm_record(self, bcm):
        # find_pwm: creates a fresh record at the default 1000 Hz, duty 0, if there is none
        return self._pwm.setdefault(bcm, {"freq": 1000.0, "duty": 0.0, "running": False})

    def _pwm_apply(self, bcm):
        rec = self._pwm.get(bcm)
        if rec is not None and rec["running"]:
            self.board.set_pwm(bcm, rec["freq"], rec["duty"])

    # -- edge detection -------------------------------------------------------------------------
    def _edge_args(self, channel, edge, bouncetime):
        """The checks add_event_detect and wait_for_edge share, in the C order; returns the BCM number."""
        bcm = self._gpio_number(channel)
        if self._direction.get(bcm) != IN:
            raise RuntimeError(MSG_INPUT_FIRST)
        if edge not in (RISING, FALLING, BOTH):
            raise ValueError(MSG_EDGE)
        if bouncetime <= 0 and bouncetime != _NO_BOUNCE:
            raise ValueError(MSG_BOUNCE)
        return bcm

    def add_event_detect(self, gpio, edge, callback=_MISSING, bouncetime=_NO_BOUNCE):
        channel, edge, bouncetime = _i(gpio), _i(edge), _i(bouncetime)
        if callback is not _MISSING and not callable(callback):
            raise TypeError("Parameter must be callable")
        bcm = self._edge_args(channel, edge, bouncetime)
        self.events.add(bcm, edge, bouncetime, None if callback is _MISSING else callback)

    def add_event_callback(self, gpio, callback):
        channel = _i(gpio)
        if not callable(callback):
            raise TypeError("Parameter must be callable")
        bcm = self._gpio_number(channel)
        if self._direction.get(bcm) != IN:
            raise RuntimeError(MSG_INPUT_FIRST)
        if not self.events.add_callback(bcm, callback):
            raise RuntimeError("Add event detection using add_event_detect first before adding a callback")

    def remove_event_detect(self, channel, /):
        self.events.remove(self._gpio_number(_i(channel)))

    def event_detected(self, channel, /):
        return self.events.take_flag(self._gpio_number(_i(channel)))

    def wait_for_edge(self, channel, edge, bouncetime=_NO_BOUNCE, timeout=-1):
        channel, edge = _i(channel), _i(edge)
        bouncetime, timeout = _i(bouncetime), _i(timeout)
        bcm = self._edge_args(channel, edge, bouncetime)
        if timeout <= 0 and timeout != -1:
            raise ValueError("Timeout must be greater than 0")
        timeout_s = math.inf if timeout == -1 else timeout / 1000.0
        if self.lgpio:
            hit = self.events.wait(bcm, edge, bouncetime, timeout_s)
        else:
            with DeferredSignals(self.board.clock) as deferred:
                hit = self.events.wait(bcm, edge, bouncetime, timeout_s, deferred.last_t)
        return channel if hit else None


class _PWMBase:
    """Software PWM on one channel, as RPi.GPIO.PWM (one object per channel)."""

    _gpio = None          # the SimGPIO this class belongs to (set per module)

    def __init__(self, channel, frequency, /):
        g = self._gpio
        self._bcm = 0 if not g.lgpio else None    # the C object starts zeroed: gpio 0
        channel, frequency = _i(channel), _f(frequency)
        bcm = g._gpio_number(channel)
        if not g.lgpio:
            # set before the checks, as PWM_init sets self->gpio: if a check fails, the object's
            # dealloc still calls pwm_stop(gpio), which stops a PWM already running on the pin
            self._bcm = bcm
        if bcm in g._pwm:
            raise RuntimeError("A PWM object already exists for this GPIO channel")
        if g._direction.get(bcm) != OUT:
            raise RuntimeError("You must setup() the GPIO channel as an output first")
        if frequency <= 0.0:
            raise ValueError(MSG_FREQ)
        self._bcm, self._freq = bcm, frequency
        g._pwm_record(bcm)["freq"] = frequency

    def _lgpio_check(self):
        g = self._gpio
        if g.lgpio and g._direction.get(self._bcm) != OUT:
            raise LgpioError("bad PWM micros")

    def start(self, dutycycle, /):
        self._lgpio_check()
        dc = _f(dutycycle)
        if not 0.0 <= dc <= 100.0:
            raise ValueError(MSG_DUTY)
        rec = self._gpio._pwm_record(self._bcm)
        rec["duty"] = dc
        rec["running"] = True
        self._gpio._pwm_apply(self._bcm)

    def ChangeDutyCycle(self, dutycycle, /):
        self._lgpio_check()
        dc = _f(dutycycle)
        if not 0.0 <= dc <= 100.0:
            raise ValueError(MSG_DUTY)
        self._gpio._pwm_record(self._bcm)["duty"] = dc
        self._gpio._pwm_apply(self._bcm)

    def ChangeFrequency(self, frequency, /):
        self._lgpio_check()
        f = _f(frequency)
        if f <= 0.0:
            raise ValueError(MSG_FREQ)
        self._freq = f
        self._gpio._pwm_record(self._bcm)["freq"] = f
        self._gpio._pwm_apply(self._bcm)

    def stop(self, /):
        g = self._gpio
        if g.lgpio and self._bcm in g._pwm:
            self._lgpio_check()
        rec = g._pwm.pop(self._bcm, None)
        if rec is not None and rec["running"]:
            g.board.set_pwm(self._bcm, None, None)     # the thread drives the pin LOW and exits

    def __del__(self):
        if getattr(self, "_bcm", None) is not None:
            try:
                self.stop()
            except Exception:      # during interpreter shutdown the module may be half gone
                return


def _channel_list(channel):
    if isinstance(channel, int):
        return [channel]
    if isinstance(channel, (list, tuple)):
        return list(channel)
    raise ValueError(MSG_CHANLIST)


_CONSTANTS = dict(HIGH=HIGH, LOW=LOW, OUT=OUT, IN=IN, BOARD=BOARD, BCM=BCM, UNKNOWN=UNKNOWN,
                  PUD_OFF=PUD_OFF, PUD_DOWN=PUD_DOWN, PUD_UP=PUD_UP, RISING=RISING,
                  FALLING=FALLING, BOTH=BOTH, SERIAL=SERIAL, SPI=SPI, I2C=I2C, HARD_PWM=HARD_PWM)
_FUNCTIONS = ("setmode", "getmode", "setwarnings", "setup", "output", "input", "cleanup",
              "gpio_function", "add_event_detect", "add_event_callback", "remove_event_detect",
              "event_detected", "wait_for_edge")


def make_gpio(board=None, library="rpi.gpio"):
    """A fresh ``RPi.GPIO``-compatible module object on ``board`` (a new Board if None).

    ``library``: ``"rpi.gpio"`` (RPi.GPIO 0.7.1) or ``"rpi-lgpio"`` (see the module docstring).
    """
    from .kernel import MODELS
    board = _board.Board() if board is None else board
    state = SimGPIO(board, library)
    mod = types.ModuleType("RPi.GPIO", f"Simulated {'rpi-lgpio' if state.lgpio else 'RPi.GPIO 0.7.1'} "
                                       "(qavoid.pi.sim).")
    mod.__dict__.update(_CONSTANTS)
    mod.VERSION = "0.7.2" if state.lgpio else VERSION
    m = MODELS[board.pi]
    mod.RPI_INFO = dict(RPI_INFO, REVISION=board.revision, TYPE=m["type"], PROCESSOR=m["processor"],
                        RAM=m["ram"] + ("B" if state.lgpio else ""))
    mod.RPI_REVISION = RPI_INFO["P1_REVISION"]
    for name in _FUNCTIONS:
        setattr(mod, name, getattr(state, name))
    mod.PWM = type("PWM", (_PWMBase,), {"_gpio": state, "__module__": "RPi.GPIO",
                                        "__qualname__": "PWM", "__doc__": _PWMBase.__doc__})
    mod._sim = state          # the simulation behind this module (board, clock); not in RPi.GPIO
    return mod
