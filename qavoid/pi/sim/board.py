"""The simulated circuit board: 54 BCM GPIO lines, their levels, pulls, wires, devices and traces.

A pin is an input or an output (or an alternate function). Pins joined by :meth:`Board.connect`
form one *net* (a wire). The level of a net at time ``t`` is, in order of precedence:

1. an output pin on the net: its latch, or its software-PWM wave if PWM runs on it;
2. a device that drives the net (for example the HC-SR04's ECHO), asked for its level at ``t``
   (a device may answer None, not driving, like an open switch: then the next rule);
3. a pull resistor on the net: up reads 1, down reads 0;
4. nothing: the net floats and reads ``floating_level`` (0 by default; a real floating pin is
   undefined).

Levels are *computed from timestamps* when someone reads them, never toggled by a background
thread. Devices and PWM waves tell the board when they change next (``next_change``), which is how
edge detection finds edges at their exact times. Changes made by outputs are announced to
listeners: ``before_change`` hooks run first (so lazy models can catch up to the old state), then
the pin's watchers (devices), then ``after_change`` hooks.

``trace`` records ``(t_s, bcm, level)`` for every output write and ``pwm_trace`` records
``(t_s, bcm, frequency_hz, duty_percent)`` for every PWM change (duty ``None`` = PWM stopped).
"""
import json
import math
import os
import threading

from ..clock import REAL

N_GPIO = 54
IN, OUT = 1, 0          # same values as RPi.GPIO's direction constants
PULL_OFF, PULL_DOWN, PULL_UP = 0, 1, 2


_LIVE_MAGIC = b"qavoid-pi-sim-live-board "      # the persist() form of the state file
_LIVE_SLOT = 16384


class Pin:
    """State of one BCM line. ``function``: IN, OUT or an alternate-function code."""

    __slots__ = ("bcm", "function", "latch", "pull", "pwm")

    def __init__(self, bcm, pull):
        self.bcm, self.function, self.latch, self.pull, self.pwm = bcm, IN, 0, pull, None


class Board:
    """A Raspberry Pi board in simulation; ``clock`` is a RealClock (default) or VirtualClock.

    ``pi`` (3, 4 or 5) is the model and ``system`` the Pi OS release (``"bullseye"``, kernel 6.1,
    or ``"bookworm"``, kernel 6.6); they set the identity the kernel files report (``revision``
    defaults to the model's code, see :mod:`qavoid.pi.sim.kernel`) and ``gpio_base``, the sysfs
    number of BCM 0 (0 before kernel 6.6, 512 from 6.6 on, 571 on a Pi 5). ``exported`` maps the
    BCM lines exported through sysfs to their ``edge`` and ``active_low`` settings.

    With :meth:`persist`, the pins' state is written to a file at every change (see there), as a
    real board's pins hold their state whatever happens to the process.
    """

    def __init__(self, clock=None, revision=None, floating_level=0, pi=3, system=None):
        from .kernel import MODELS, SYSTEMS
        if pi not in MODELS:
            raise ValueError(f"pi must be one of {sorted(MODELS)}, got {pi!r}")
        system = ("bookworm" if pi == 5 else "bullseye") if system is None else system
        if system not in SYSTEMS:
            raise ValueError(f"system must be one of {sorted(SYSTEMS)}, got {system!r}")
        if SYSTEMS[system]["base"][pi] is None:
            raise ValueError(f"Raspberry Pi OS {system} does not run on a Pi {pi} "
                             f"(the Pi 5 needs bookworm)")
        self.clock = REAL if clock is None else clock
        self.pi, self.system = pi, system
        self.revision = MODELS[pi]["revision"] if revision is None else revision
        self.gpio_base = SYSTEMS[system]["base"][pi]
        self.exported = {}
        self._state_path = self._saved_json = self._map = None
        self.floating_level = int(floating_level)
        # power-on pulls of the BCM2835 (GPIO0-8 up, the rest down)
        self.pins = [Pin(n, PULL_UP if n <= 8 else PULL_DOWN) for n in range(N_GPIO)]
        self._net = {n: {n} for n in range(N_GPIO)}
        self._drivers = {}          # bcm -> device with level(t), next_change(t)
        self._watchers = {}         # bcm -> [fn(bcm, level, t)]
        self.before_change, self.after_change = [], []
        self.devices = []
        self.trace, self.pwm_trace = [], []
        # one lock for board and virtual clock, so the two can never deadlock each other
        self.lock = getattr(self.clock, "_lock", None) or threading.RLock()
        self.t0 = self.clock.now()

    # -- wiring -------------------------------------------------------------------------------
    def connect(self, a, b):
        """Join BCM pins ``a`` and ``b`` with a wire (their nets merge)."""
        self._check(a), self._check(b)
        merged = self._net[a] | self._net[b]
        for n in merged:
            self._net[n] = merged

    def drive(self, bcm, device):
        """Let ``device`` (with ``level(t)`` and ``next_change(t)``) drive the net of ``bcm``."""
        self._check(bcm)
        self._drivers[bcm] = device

    def watch(self, bcm, fn):
        """Call ``fn(bcm, level, t)`` whenever an output changes the net of ``bcm``."""
        self._check(bcm)
        self._watchers.setdefault(bcm, []).append(fn)

    def attach(self, device):
        """Keep a reference to a device model (it wires itself in its constructor)."""
        self.devices.append(device)
        return device

    def _check(self, bcm):
        if not (isinstance(bcm, int) and 0 <= bcm < N_GPIO):
            raise ValueError(f"bcm must be an int in 0..{N_GPIO - 1}, got {bcm!r}")

    # -- levels -------------------------------------------------------------------------------
    def level(self, bcm, t=None):
        """The electrical level (0 or 1) of the net of ``bcm`` at time ``t`` (default: now)."""
        t = self.clock.now() if t is None else t
        net = self._net[bcm]
        for n in net:
            pin = self.pins[n]
            if pin.function == OUT:
                return _pwm_level(pin.pwm, t) if pin.pwm is not None else pin.latch
        for n in net:
            if n in self._drivers:
                lv = self._drivers[n].level(t)
                if lv is not None:          # None: the device lets go of the line (an open switch)
                    return int(lv)
        for n in net:
            if self.pins[n].pull == PULL_UP:
                return 1
        for n in net:
            if self.pins[n].pull == PULL_DOWN:
                return 0
        return self.floating_level

    def next_change(self, bcm, t):
        """The first time after ``t`` at which the level of ``bcm``'s net changes by itself (inf if none)."""
        net = self._net[bcm]
        for n in net:
            pin = self.pins[n]
            if pin.function == OUT:
                return _pwm_next_change(pin.pwm, t) if pin.pwm is not None else math.inf
        for n in net:
            if n in self._drivers:
                return self._drivers[n].next_change(t)
        return math.inf

    def wave(self, bcm):
        """``(t_start_s, frequency_hz, duty_percent)`` of the PWM on the output driving ``bcm``'s net, or None."""
        for n in self._net[bcm]:
            pin = self.pins[n]
            if pin.function == OUT:
                return pin.pwm
        return None

    def duty(self, bcm, t=None):
        """Mean level of the net's driving output in 0..1 (PWM duty, or the latch level)."""
        for n in self._net[bcm]:
            pin = self.pins[n]
            if pin.function == OUT:
                if pin.pwm is not None:
                    return pin.pwm[2] / 100.0
                return float(pin.latch)
        return float(self.level(bcm, t))

    # -- changes (called by the GPIO layer) ----------------------------------------------------
    def _change(self, bcm, apply, record):
        with self.lock:
            t = self.clock.now()
            for fn in self.before_change:
                fn(t)
            apply()
            record(t)
            level = self.level(bcm, t)
            for n in self._net[bcm]:
                for fn in self._watchers.get(n, ()):
                    fn(bcm, level, t)
            for fn in self.after_change:
                fn(t)
            if self._state_path is not None:
                self._write_state(t)

    def write(self, bcm, level):
        """Set the output latch of ``bcm`` to 1 if ``level`` is truthy else 0, at the clock's now.

        Runs the change hooks and watchers and appends ``(t_s, bcm, latch)`` to ``trace``. The
        latch only shows on the net while the pin is an output; ``bcm`` is not checked here
        (the GPIO layer does that).
        """
        pin = self.pins[bcm]

        def apply():
            pin.latch = 1 if level else 0

        self._change(bcm, apply, lambda t: self.trace.append((t, bcm, pin.latch)))

    def set_function(self, bcm, function, pull=None):
        """Make ``bcm`` an input (IN), output (OUT) or alternate function; ``pull`` (PULL_*) if not None.

        Runs the change hooks and watchers like a write, but records nothing in ``trace``.
        """
        pin = self.pins[bcm]

        def apply():
            pin.function = function
            if pull is not None:
                pin.pull = pull

        self._change(bcm, apply, lambda t: None)

    def set_pwm(self, bcm, frequency_hz, duty_percent):
        """Run software PWM on ``bcm`` (duty ``None`` stops it and drives the pin LOW)."""
        pin = self.pins[bcm]
        if duty_percent is not None and pin.pwm is not None and \
                pin.pwm[1:] == (float(frequency_hz), float(duty_percent)):
            self.clock.now()    # the call still takes its time, but nothing on the pin changes
            return

        def apply():
            if duty_percent is None:
                pin.pwm, pin.latch = None, 0
            else:
                t_start = self.clock.now() if pin.pwm is None else pin.pwm[0]
                pin.pwm = (t_start, float(frequency_hz), float(duty_percent))

        self._change(bcm, apply,
                     lambda t: self.pwm_trace.append((t, bcm, frequency_hz, duty_percent)))

    # -- sysfs exports (the kernel's state) ---------------------------------------------------
    def export(self, bcm):
        """Export BCM line ``bcm`` through sysfs; False if it already was (EBUSY on a real board)."""
        if bcm in self.exported:
            return False
        self.exported[bcm] = {"edge": "none", "active_low": 0}
        self.state_changed()
        return True

    def unexport(self, bcm):
        """Unexport BCM line ``bcm``; False if it was not exported (EINVAL on a real board)."""
        if self.exported.pop(bcm, None) is None:
            return False
        self.state_changed()
        return True

    # -- what outlives a run ------------------------------------------------------------------
    def state(self, t=None):
        """The pins not in their power-on state and the sysfs exports, as a JSON-ready dict.

        Each pin is ``[function, latch, pull]``; an output running software PWM is saved at the
        level its wave has at time ``t`` (default now): HIGH at 100 % duty, LOW at 0 %, in between
        whatever phase it is in, as a soft-PWM pin freezes when its process dies.
        """
        t = self.clock.peek() if t is None else t
        pins = {}
        for p in self.pins:
            latch = _pwm_level(p.pwm, t) if p.pwm is not None and p.function == OUT else p.latch
            if p.function != IN or p.pull != (PULL_UP if p.bcm <= 8 else PULL_DOWN):
                pins[str(p.bcm)] = [p.function, latch, p.pull]
        exported = {str(k): dict(v) for k, v in sorted(self.exported.items())}
        return {"format": "qavoid-pi-sim-board", "version": 2, "pins": pins, "exported": exported}

    def save_state(self, path, t=None):
        """Write :meth:`state` (at time ``t``, default now) to the JSON file ``path``, atomically.

        A real Pi keeps its pin functions and output levels after a process exits; the CLI saves
        them at every change and after each run and loads them before the next, which is how a
        script that skipped ``cleanup()``, or was killed, makes the next run warn "This channel is
        already in use" and find its outputs still driven.
        """
        data = json.dumps(self.state(t))
        tmp = f"{path}.tmp{os.getpid()}"
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(data)
        os.replace(tmp, path)      # atomic: a run killed mid-write never leaves half a file

    def persist(self, path):
        """From now on keep the state in ``path`` at every pin change and sysfs store.

        The file is mapped into memory (``mmap``), so each change costs a copy into memory, not a
        write to disk, and is in the file (the kernel's page cache) at once: a process killed at
        any instant, SIGKILL included, leaves the state of its last completed change. The file
        holds two slots and a header naming the complete one, so a kill in the middle of a copy
        leaves the previous state, never half of one. :meth:`load_state` reads this form and the
        plain JSON of :meth:`save_state`. ``None`` stops it (the file stays as it is).
        """
        import mmap
        if self._state_path is not None:
            self._map.close()
            self._state_path = self._map = None
        if path is None:
            return
        size = len(_LIVE_MAGIC) + 2 + 2 * _LIVE_SLOT
        tmp = f"{path}.tmp{os.getpid()}"
        with open(tmp, "wb") as f:
            f.write(_LIVE_MAGIC + b"0\n" + b" " * (2 * _LIVE_SLOT))
        os.replace(tmp, path)
        with open(path, "r+b") as f:
            self._map = mmap.mmap(f.fileno(), size)
        self._state_path, self._saved_json, self._slot = path, None, 0
        self._slot_len = [0, 0]
        self._write_state(self.clock.peek())

    def state_changed(self):
        """Called after a change outside the pins (a sysfs export or setting): persist it."""
        if self._state_path is not None:
            self._write_state(self.clock.peek())

    def _write_state(self, t):
        data = json.dumps(self.state(t)).encode()
        if data == self._saved_json:
            return
        if len(data) > _LIVE_SLOT:
            raise RuntimeError(f"board state of {len(data)} bytes does not fit the {_LIVE_SLOT} "
                               "bytes of a live state slot")
        slot = 1 - self._slot
        start = len(_LIVE_MAGIC) + 2 + slot * _LIVE_SLOT
        # the new text, and spaces over what is left of the slot's previous (longer) text
        size = max(len(data), self._slot_len[slot])
        self._map[start:start + size] = data.ljust(size)
        self._map[len(_LIVE_MAGIC)] = ord("0") + slot      # one byte: the switch is atomic
        self._slot, self._saved_json = slot, data
        self._slot_len[slot] = len(data)

    def load_state(self, path):
        """Set the pins from a file written by :meth:`save_state`; a missing file means power-on state.

        Raises ValueError naming the file if it is not such a state file. Temporary files left by
        a process killed while writing (``PATH.tmpPID``) are removed.
        """
        folder, name = os.path.split(os.path.abspath(path))
        try:
            for leftover in os.listdir(folder):
                if leftover.startswith(name + ".tmp") and leftover[len(name) + 4:].isdigit():
                    try:
                        os.kill(int(leftover[len(name) + 4:]), 0)
                    except ProcessLookupError:
                        os.unlink(os.path.join(folder, leftover))
                    except OSError:
                        pass
        except OSError:
            pass
        try:
            with open(path, "rb") as f:
                raw = f.read()
            if raw.startswith(_LIVE_MAGIC):          # left by a run that did not exit normally
                slot = raw[len(_LIVE_MAGIC)] - ord("0")
                start = len(_LIVE_MAGIC) + 2 + slot * _LIVE_SLOT
                raw = raw[start:start + _LIVE_SLOT]
            data = json.loads(raw.decode("utf-8"))
        except FileNotFoundError:
            return
        except (OSError, ValueError) as e:
            raise ValueError(f"board state file {path!r} is unreadable ({e}); "
                             "delete it or pass --reset-state") from None
        try:
            if data.get("format") != "qavoid-pi-sim-board":
                raise ValueError("not a qavoid-pi-sim-board file")
            pins = []
            for key, (function, latch, pull) in data["pins"].items():
                bcm = int(key)
                if not 0 <= bcm < N_GPIO:
                    raise ValueError(f"pin {key} is not a BCM line 0..{N_GPIO - 1}")
                if function not in (IN, OUT) and not 2 <= function <= 7 or latch not in (0, 1) \
                        or pull not in (PULL_OFF, PULL_DOWN, PULL_UP):
                    raise ValueError(f"pin {key}: {[function, latch, pull]!r}")
                pins.append((bcm, function, latch, pull))
            exported = {}
            for key, attrs in data.get("exported", {}).items():
                bcm = int(key)
                if not 0 <= bcm < N_GPIO or attrs.get("edge") not in ("none", "rising", "falling", "both") \
                        or attrs.get("active_low") not in (0, 1):
                    raise ValueError(f"export {key}: {attrs!r}")
                exported[bcm] = {"edge": attrs["edge"], "active_low": attrs["active_low"]}
        except (AttributeError, KeyError, TypeError, ValueError, IndexError) as e:
            raise ValueError(f"board state file {path!r} is not a qavoid-pi-sim-board state "
                             f"({e}); delete it or pass --reset-state") from None
        for bcm, function, latch, pull in pins:         # all checked: now apply
            pin = self.pins[bcm]
            pin.function, pin.latch, pin.pull = function, latch, pull
        self.exported = exported

    def levels_at(self, bcm, times):
        """Levels of ``bcm`` at each time in ``times`` (a list of ints), for inspecting waves."""
        return [self.level(bcm, t) for t in times]


def _pwm_level(pwm, t):
    t_start, f, duty = pwm
    if duty <= 0.0:
        return 0
    if duty >= 100.0:
        return 1
    return 1 if ((t - t_start) * f) % 1.0 < duty / 100.0 else 0


def _pwm_next_change(pwm, t):
    t_start, f, duty = pwm
    if duty <= 0.0 or duty >= 100.0:
        return math.inf
    period = 1.0 / f
    k = math.floor((t - t_start) / period)
    while True:     # rounding may put t a hair past the edge floor() placed it before: step on
        on_end = t_start + k * period + period * duty / 100.0
        if on_end > t:
            return on_end
        k += 1
        if t_start + k * period > t:
            return t_start + k * period
