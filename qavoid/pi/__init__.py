"""qavoid.pi: the paper's Raspberry Pi stop-go car (section 3.4), runnable on a laptop.

* :func:`gpio` picks the GPIO backend: the real ``RPi.GPIO`` (or rpi-lgpio, which installs under
  the same name) on a Pi, the simulation (:mod:`qavoid.pi.sim`) elsewhere. ``QAVOID_GPIO=sim``
  or ``QAVOID_GPIO=real`` forces the choice.
* Drivers that work on either backend: :class:`HCSR04` (ultrasonic range), :class:`L298N`
  (motors, 50 Hz PWM), :class:`StopGo` (the controller), :class:`PolicyRunner` (drive with a
  trained MLPQ), with :class:`SafetyGate` and :class:`Watchdog`.
* :mod:`qavoid.pi.failsafe`: what makes the stop path hold on every way out (every step run,
  every stop signal caught, signals masked during the shutdown); the guarantee is stated in
  :class:`ControlLoop` and in docs chapter 06, "The stop guarantee".

Only the standard library and numpy are needed.
"""
import os

from .control import FAULT, GO, STOP, ControlLoop, RunSummary, SafetyGate, StopGo, Terminated, Watchdog
from .hcsr04 import HCSR04, Reading, SensorError
from .l298n import L298N, HBridge
from .policy import PolicyRunner, load_agent, wheel_speeds
from .wiring import Wiring, attach_sim_car

__all__ = ["gpio", "HCSR04", "Reading", "SensorError", "L298N", "HBridge", "SafetyGate",
           "Watchdog", "ControlLoop", "StopGo", "PolicyRunner", "RunSummary", "Terminated",
           "load_agent", "wheel_speeds", "Wiring", "attach_sim_car", "GO", "STOP", "FAULT"]


def _real_gpio():
    import RPi.GPIO as GPIO    # raises RuntimeError off a Pi, ImportError if not installed
    if getattr(GPIO, "_sim", None) is not None:
        raise ImportError("RPi.GPIO in sys.modules is the qavoid simulation")
    return GPIO


def gpio(backend=None):
    """The RPi.GPIO module to use: ``backend`` "real", "sim" or None (env ``QAVOID_GPIO``, else auto).

    Auto: the real module if it imports (it only does on a Pi), else the simulation installed
    with :func:`qavoid.pi.sim.install` (an already installed simulation is reused).
    """
    choice = backend if backend is not None else os.environ.get("QAVOID_GPIO", "").strip().lower() or None
    if choice not in (None, "sim", "real"):
        raise ValueError(f"GPIO backend must be 'sim' or 'real' (argument or QAVOID_GPIO), got {choice!r}")
    from . import sim
    if choice == "real" or choice is None:
        try:
            return _real_gpio()
        except (ImportError, RuntimeError) as exc:
            if choice == "real":
                raise RuntimeError(
                    f"QAVOID_GPIO=real but the real RPi.GPIO is not usable here ({exc}). On a "
                    "Raspberry Pi install it with `sudo apt install python3-rpi.gpio` (or "
                    "`pip install rpi-lgpio` on kernels >= 6.6) and create the venv with "
                    "--system-site-packages; elsewhere use QAVOID_GPIO=sim.") from exc
    current = sim.installed()
    return current if current is not None else sim.install()
