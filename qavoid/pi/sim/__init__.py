"""Simulated Raspberry Pi hardware: an RPi.GPIO 0.7.1 work-alike, a board, HC-SR04 and L298N models.

In-process::

    from qavoid.pi import sim
    GPIO = sim.install()                 # now `import RPi.GPIO as GPIO` gives the simulation
    sonar = sim.SimHCSR04(GPIO._sim.board, trig=23, echo=24, distance=0.5)
    ...
    sim.uninstall()

From the shell, an unmodified RPi.GPIO script::

    python -m qavoid.pi.sim --hcsr04 trig=23,echo=24,distance_cm=50 my_script.py

``install(clock=VirtualClock())`` (or a board whose clock is virtual) also points ``time``
(sleep, time, monotonic, perf_counter), ``threading`` (Condition/Event waits, Timer,
Thread.start/join) and ``queue`` at the virtual clock, so that all of the script's waiting and
timing runs on it (see :mod:`qavoid.pi.sim.vtime`); ``uninstall`` restores them. With the
default real clock they are left alone. No top-level ``RPi`` package is ever
created on disk: the modules live only in ``sys.modules``, so on a Pi the real one still wins.

``install`` also shows the script the board's kernel files (its identity in ``/proc/cpuinfo``
and ``/proc/device-tree``, the sysfs GPIO interface; see :mod:`qavoid.pi.sim.kernel`), which is
what gpiozero reads to know what Pi it runs on. With ``library="rpi-lgpio"``, ``import lgpio``
gives a simulated lgpio on the same board (:mod:`qavoid.pi.sim.lgpio`; rpi-lgpio needs it, and
gpiozero's default pin factory then uses it, as on Pi OS bookworm); otherwise ``import lgpio``
fails, as where it is not installed, and gpiozero falls back to the simulated RPi.GPIO.
``import pigpio`` always fails (the pigpio daemon would be the host's). The real ``lgpio`` and
``pigpio`` would talk to the host's real devices, so they are never reached.
"""
import sys
import types

from ..clock import RealClock, VirtualClock
from .board import Board
from .devices import Corridor, SimCar, SimHCSR04, StepSchedule
from .motors import SimL298N, SimMotor
from .floor import Floor, SimLineSensor
from .rpigpio import make_gpio
from . import ospatch, vtime

__all__ = ["install", "uninstall", "installed", "make_gpio", "Board", "RealClock",
           "VirtualClock", "SimHCSR04", "SimL298N", "SimMotor", "SimCar", "Corridor", "StepSchedule",
           "Floor", "SimLineSensor"]

_saved = None        # previous sys.modules entries while installed
_installed = None    # the installed module


_BLOCKED = ("lgpio", "pigpio")       # imports that must fail while installed (see the module docstring)


class _Absent:
    """A meta-path finder: ``import lgpio`` fails as it does where lgpio is not installed."""

    @staticmethod
    def find_spec(name, path=None, target=None):
        if name.split(".")[0] in _BLOCKED:
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return None


def install(board=None, clock=None, library="rpi.gpio", files=True):
    """Put a simulated RPi.GPIO into ``sys.modules`` as ``RPi`` and ``RPi.GPIO``; returns the module.

    ``board`` defaults to a new :class:`Board` on ``clock`` (real time by default). ``library``
    is ``"rpi.gpio"`` (RPi.GPIO 0.7.1) or ``"rpi-lgpio"`` (see :mod:`qavoid.pi.sim.rpigpio`).
    ``files`` serves the board's kernel files to ``open`` and ``os`` (see the module docstring).
    Installing again replaces the previous simulation.
    """
    global _saved, _installed
    if _saved is not None:
        uninstall()
    if board is None:
        board = Board(clock=clock)
    elif clock is not None and clock is not board.clock:
        raise ValueError("pass either board or clock, or a clock equal to board.clock")
    gpio = make_gpio(board, library)
    rpi = types.ModuleType("RPi", "Simulated RPi package (qavoid.pi.sim); not on disk.")
    rpi.__path__ = []
    rpi.GPIO = gpio
    prev_modules = {name: sys.modules.get(name) for name in ("RPi", "RPi.GPIO")}
    sys.modules["RPi"], sys.modules["RPi.GPIO"] = rpi, gpio
    for name in _BLOCKED:
        prev_modules[name] = sys.modules.pop(name, None)
    sys.meta_path.insert(0, _Absent)
    if library == "rpi-lgpio":
        from .lgpio import make_lgpio
        sys.modules["lgpio"] = make_lgpio(board)
    if files:
        ospatch.patch(board)
    if board.clock.virtual:
        vtime.patch(board.clock)
    _saved, _installed = prev_modules, gpio
    return gpio


def uninstall():
    """Remove the simulated modules (restoring whatever was there before), restore ``time`` and the
    kernel files, and end the installed module's edge-detection thread."""
    global _saved, _installed
    if _saved is None:
        return
    lg = sys.modules.get("lgpio")
    for name, mod in _saved.items():
        if mod is None:
            sys.modules.pop(name, None)
        else:
            sys.modules[name] = mod
    if _Absent in sys.meta_path:
        sys.meta_path.remove(_Absent)
    vtime.restore()
    ospatch.restore()
    if _installed is not None:
        _installed._sim.events.close()      # the "process" ends: its edge thread with it
        if getattr(lg, "_sim", None) is not None:
            lg._sim.events.close()
    _installed = None
    _saved = None


def installed():
    """The installed simulated GPIO module, or None."""
    return sys.modules.get("RPi.GPIO") if _saved is not None else None
