"""An RPi.GPIO 0.7.1 work-alike backed by a simulated :class:`~qavoid.pi.sim.board.Board`.

:func:`make_gpio` returns a module object named ``RPi.GPIO`` with the same constants, functions,
signatures (keyword names included), check order, exception types, messages and RuntimeWarnings
as RPi.GPIO 0.7.1 (see the project's reference notes on the C source). Each module object is one
"process": it remembers which channels *it* set up, like the C library's ``gpio_direction``
array, while the board (pin functions and levels) outlives it, as real hardware does.

Edge detection finds edges from the board's timestamps (``Board.next_change``) and from output
writes, reports them with RPi.GPIO's timestamp debounce, and runs callbacks one after another on
a single thread, printing and swallowing their exceptions, as the C library's epoll thread does.
"""
import math
import operator
import threading
import traceback
import types
import warnings

from . import board as _board

HIGH, LOW = 1, 0
OUT, IN = 0, 1
BOARD, BCM, UNKNOWN = 10, 11, -1
PUD_OFF, PUD_DOWN, PUD_UP = 20, 21, 22
RISING, FALLING, BOTH = 31, 32, 33
SERIAL, SPI, I2C, HARD_PWM = 40, 41, 42, 43
VERSION = "0.7.1"
RPI_INFO = {"P1_REVISION": 3, "REVISION": "a02082", "TYPE": "Pi 3 Model B",
            "MANUFACTURER": "Sony UK", "PROCESSOR": "BCM2837", "RAM": "1G"}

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

_NO_BOUNCE = -666          # the C library's "not given" value for bouncetime
_MISSING = object()        # callback not passed at all (an explicit None is an error in C)
_MAX_EDGES_PER_SCAN = 100_000


def _i(x):
    """Parse like PyArg_ParseTuple's "i": ints and bools, TypeError for anything else."""
    return operator.index(x)


def _f(x):
    """Parse like "f": anything with __float__ (not str), else TypeError."""
    if isinstance(x, (str, bytes)) or not hasattr(x, "__float__"):
        raise TypeError(f"must be real number, not {type(x).__name__}")
    return float(x)


class _Detect:
    """Edge detection on one BCM line: what to report, the latch flag, the callbacks."""

    def __init__(self, bcm, edge, bouncetime, level, t, added):
        self.bcm, self.edge, self.bouncetime = bcm, edge, bouncetime
        self.level, self.scan_t, self.last_report_t = level, t, None
        self.callbacks, self.flag, self.added, self.hits = [], False, added, 0


class SimGPIO:
    """The state of one RPi.GPIO "process" on a board; its bound methods become the module's functions."""

    def __init__(self, board):
        self.board = board
        self._mode = None
        self._warnings = True
        self._direction = {}          # bcm -> IN/OUT, channels this process set up
        self._module_setup = False
        self._pwm = {}                # bcm -> {"freq", "duty", "running"} (soft_pwm.c records)
        self._detects = {}            # bcm -> _Detect from add_event_detect
        self._waits = []              # temporary _Detect of running wait_for_edge calls
        self._queue = []              # (callback, bcm) waiting for the callback thread
        self._cond = threading.Condition(board.lock)
        self._thread = None
        board.before_change.append(self._scan)
        board.after_change.append(self._after_change)
        if board.clock.virtual:
            board.clock.on_advance(self._on_advance)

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
        direction, pud, initial = _i(direction), _i(pull_up_down), _i(initial)
        channels = _channel_list(channel)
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
            if self._detects or self._waits:
                self._scan(t)
            return self.board.level(bcm, t)

    def gpio_function(self, channel, /):
        bcm = self._gpio_number(_i(channel))
        self._module_setup = True
        f = self.board.pins[bcm].function
        return f if f in (IN, OUT, SERIAL, SPI, I2C, HARD_PWM) else UNKNOWN

    # -- cleanup ----------------------------------------------------------------------------------
    def cleanup(self, channel=None):
        if channel is None:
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
                with self.board.lock:
                    self._detects.clear()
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
                    with self.board.lock:
                        self._detects.pop(bcm, None)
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
    def add_event_detect(self, gpio, edge, callback=_MISSING, bouncetime=_NO_BOUNCE):
        channel, edge, bouncetime = _i(gpio), _i(edge), _i(bouncetime)
        if callback is not _MISSING and not callable(callback):
            raise TypeError("Parameter must be callable")
        bcm = self._gpio_number(channel)
        if self._direction.get(bcm) != IN:
            raise RuntimeError(MSG_INPUT_FIRST)
        if edge not in (RISING, FALLING, BOTH):
            raise ValueError(MSG_EDGE)
        if bouncetime <= 0 and bouncetime != _NO_BOUNCE:
            raise ValueError(MSG_BOUNCE)
        with self.board.lock:
            if bcm in self._detects:
                raise RuntimeError("Conflicting edge detection already enabled for this GPIO channel")
            t = self.board.clock.now()
            self._scan(t)
            self._detects[bcm] = _Detect(bcm, edge, bouncetime, self.board.level(bcm, t), t, True)
            if callback is not _MISSING:
                self._detects[bcm].callbacks.append(callback)
        self._start_thread()

    def add_event_callback(self, gpio, callback):
        channel = _i(gpio)
        if not callable(callback):
            raise TypeError("Parameter must be callable")
        bcm = self._gpio_number(channel)
        if self._direction.get(bcm) != IN:
            raise RuntimeError(MSG_INPUT_FIRST)
        with self.board.lock:
            if bcm not in self._detects:
                raise RuntimeError("Add event detection using add_event_detect first before adding a callback")
            self._detects[bcm].callbacks.append(callback)

    def remove_event_detect(self, channel, /):
        bcm = self._gpio_number(_i(channel))
        with self.board.lock:
            self._detects.pop(bcm, None)

    def event_detected(self, channel, /):
        bcm = self._gpio_number(_i(channel))
        with self.board.lock:
            self._scan(self.board.clock.now())
            rec = self._detects.get(bcm)
            if rec is None or not rec.flag:
                return False
            rec.flag = False
            return True

    def wait_for_edge(self, channel, edge, bouncetime=_NO_BOUNCE, timeout=-1):
        channel, edge = _i(channel), _i(edge)
        bouncetime, timeout = _i(bouncetime), _i(timeout)
        bcm = self._gpio_number(channel)
        if self._direction.get(bcm) != IN:
            raise RuntimeError(MSG_INPUT_FIRST)
        if edge not in (RISING, FALLING, BOTH):
            raise ValueError(MSG_EDGE)
        if bouncetime <= 0 and bouncetime != _NO_BOUNCE:
            raise ValueError(MSG_BOUNCE)
        if timeout <= 0 and timeout != -1:
            raise ValueError("Timeout must be greater than 0")
        clock = self.board.clock
        with self.board.lock:
            existing = self._detects.get(bcm)
            if existing is not None and (existing.callbacks or (
                    bouncetime != _NO_BOUNCE and existing.bouncetime != bouncetime)):
                raise RuntimeError("Conflicting edge detection events already exist for this GPIO channel")
            t = clock.now()
            self._scan(t)
            waiter = _Detect(bcm, edge, bouncetime, self.board.level(bcm, t), t, False)
            self._waits.append(waiter)
        deadline = math.inf if timeout == -1 else t + timeout / 1000.0
        try:
            while True:
                with self.board.lock:
                    now = clock.now()
                    self._scan(min(now, deadline))
                    if waiter.hits:
                        return channel
                    if now >= deadline:
                        return None
                    wake = min(self.board.next_change(bcm, now), deadline)
                    if clock.virtual and wake < math.inf:
                        clock.sleep_until(wake + 1e-9)
                    else:   # real time, or virtual with nothing scheduled: wait for another thread
                        self._cond.wait(None if wake == math.inf else max(wake - now, 0.0) + 1e-5)
        finally:
            with self.board.lock:
                self._waits.remove(waiter)

    # -- the edge engine -------------------------------------------------------------------------
    def _scan(self, t_end):
        """Find every edge on detected lines up to ``t_end``: computed ones, then output-driven ones."""
        recs = list(self._detects.values()) + self._waits
        for rec in recs:
            for _ in range(_MAX_EDGES_PER_SCAN):
                tc = self.board.next_change(rec.bcm, rec.scan_t)
                if tc > t_end:
                    break
                self._level_seen(rec, self.board.level(rec.bcm, tc), tc)
                rec.scan_t = tc
            rec.scan_t = max(rec.scan_t, t_end)
            self._level_seen(rec, self.board.level(rec.bcm, t_end), t_end)

    def _level_seen(self, rec, level, t):
        if level == rec.level:
            return
        rec.level = level
        wanted = rec.edge == BOTH or (rec.edge == RISING) == (level == 1)
        if not wanted:
            return
        if (rec.bouncetime != _NO_BOUNCE and rec.last_report_t is not None
                and (t - rec.last_report_t) * 1000.0 <= rec.bouncetime):
            return
        rec.last_report_t = t
        rec.flag = True
        rec.hits += 1
        for cb in rec.callbacks:
            self._queue.append((cb, rec.bcm))
        self._cond.notify_all()

    def _after_change(self, t):
        if self._detects or self._waits:
            self._scan(t)
        self._cond.notify_all()

    def _on_advance(self, t):
        if self._detects or self._waits:
            with self.board.lock:
                self._scan(t)

    def _start_thread(self):
        if self._thread is None:
            self._thread = threading.Thread(target=self._callback_loop, name="qavoid-gpio-events",
                                            daemon=True)
            self._thread.start()

    def _callback_loop(self):
        clock = self.board.clock
        while True:
            with self.board.lock:
                while not self._queue:
                    if clock.virtual or not self._detects:
                        self._cond.wait(0.05)
                    else:
                        now = clock.now()
                        wake = min(self.board.next_change(r.bcm, now) for r in self._detects.values())
                        self._cond.wait(min(max(wake - now, 0.0) + 1e-5, 0.05))
                    if not clock.virtual and self._detects:
                        self._scan(clock.now())
                batch, self._queue = self._queue, []
            for cb, bcm in batch:     # outside the lock: callbacks may call GPIO functions
                try:
                    cb(self._channel_of(bcm))
                except Exception:
                    traceback.print_exc()


class _PWMBase:
    """Software PWM on one channel, as RPi.GPIO.PWM (one object per channel)."""

    _gpio = None          # the SimGPIO this class belongs to (set per module)

    def __init__(self, channel, frequency, /):
        g = self._gpio
        channel, frequency = _i(channel), _f(frequency)
        self._bcm = None
        bcm = g._gpio_number(channel)
        if bcm in g._pwm:
            raise RuntimeError("A PWM object already exists for this GPIO channel")
        if g._direction.get(bcm) != OUT:
            raise RuntimeError("You must setup() the GPIO channel as an output first")
        if frequency <= 0.0:
            raise ValueError(MSG_FREQ)
        self._bcm, self._freq = bcm, frequency
        g._pwm_record(bcm)["freq"] = frequency

    def start(self, dutycycle, /):
        dc = _f(dutycycle)
        if not 0.0 <= dc <= 100.0:
            raise ValueError(MSG_DUTY)
        rec = self._gpio._pwm_record(self._bcm)
        rec["duty"] = dc
        rec["running"] = True
        self._gpio._pwm_apply(self._bcm)

    def ChangeDutyCycle(self, dutycycle, /):
        dc = _f(dutycycle)
        if not 0.0 <= dc <= 100.0:
            raise ValueError(MSG_DUTY)
        self._gpio._pwm_record(self._bcm)["duty"] = dc
        self._gpio._pwm_apply(self._bcm)

    def ChangeFrequency(self, frequency, /):
        f = _f(frequency)
        if f <= 0.0:
            raise ValueError(MSG_FREQ)
        self._freq = f
        self._gpio._pwm_record(self._bcm)["freq"] = f
        self._gpio._pwm_apply(self._bcm)

    def stop(self, /):
        g = self._gpio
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


def make_gpio(board=None):
    """A fresh ``RPi.GPIO``-compatible module object on ``board`` (a new Board if None)."""
    board = _board.Board() if board is None else board
    state = SimGPIO(board)
    mod = types.ModuleType("RPi.GPIO", "Simulated RPi.GPIO 0.7.1 (qavoid.pi.sim).")
    mod.__dict__.update(_CONSTANTS)
    mod.VERSION = VERSION
    mod.RPI_INFO = dict(RPI_INFO, REVISION=board.revision)
    mod.RPI_REVISION = RPI_INFO["P1_REVISION"]
    for name in _FUNCTIONS:
        setattr(mod, name, getattr(state, name))
    mod.PWM = type("PWM", (_PWMBase,), {"_gpio": state, "__module__": "RPi.GPIO",
                                        "__qualname__": "PWM", "__doc__": _PWMBase.__doc__})
    mod._sim = state          # the simulation behind this module (board, clock); not in RPi.GPIO
    return mod
