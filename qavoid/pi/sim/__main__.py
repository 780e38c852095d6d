"""Run an unmodified RPi.GPIO or gpiozero script against the simulated board.

    python -m qavoid.pi.sim [--hcsr04 trig=17,echo=18,distance_cm=80[,t2=10,t3=80] ...]
                            [--l298n [ena=BCM|high,]in1=BCM,in2=BCM[,enb=..,in3=..,in4=..] ...]
                            [--world LAYOUT | --line pin=25,track=oval] [--wire 17=27 ...]
                            [--button PIN:T[-T2],... ...] [--input PIN:LEVEL[,tS=LEVEL ...] ...]
                            [--pi 3|4|5] [--os bullseye|bookworm] [--gpio rpi.gpio|rpi-lgpio]
                            [--virtual-clock] [--report] [--state FILE] [--reset-state]
                            SCRIPT.py [args ...]

The board: ``--pi`` is the model (default 3), ``--os`` the Raspberry Pi OS release (bullseye,
kernel 6.1, by default; bookworm, kernel 6.6, on a Pi 5) and ``--gpio`` the package that answers
``import RPi.GPIO``: ``rpi.gpio`` (RPi.GPIO 0.7.1, the default) or ``rpi-lgpio`` (see
:mod:`qavoid.pi.sim.rpigpio` for what differs, and what fails where, as on the real board).
gpiozero scripts run as they are: the board answers gpiozero's questions about what Pi it is.

Inputs: ``--button 17:2,5-6.5`` is a push button from BCM 17 to GND, pressed at 2 s (for 0.1 s)
and from 5 s to 6.5 s (use a pull-up: gpiozero's Button has one); ``--input 4:0,t2=1,t2.5=z``
drives BCM 4 LOW, HIGH from 2 s, and lets go of it (``z``: the pull decides) from 2.5 s.

Pins are BCM numbers. ``--hcsr04`` also takes ``fault=no_echo|stuck_high``, ``noise_cm=`` and
``seed=``; ``distance_cm=80,t2=10,t3=80`` is a schedule: 80 cm, 10 cm from 2 s, 80 cm from 3 s
(seconds since the run started). ``--l298n`` without ``ena`` (or with ``ena=high``) has its
enable tied high, as on two-pin motor boards; with ``in3``/``in4`` it has a second motor.
``--world LAYOUT`` puts the sonars without a ``distance_cm`` on a car in the qavoid World
(``train``, ``test`` or ``random``), driven by the L298N's two motors (left = a, right = b);
``--world-scale`` divides the World's metres into the sonar's (20: the 10 m/s World car
becomes a 0.5 m/s kit robot). ``--line pin=BCM,track=oval|circle`` puts the two motors' robot on
a floor with a black line and an IR line sensor on ``pin`` (0 over the line).

The script runs as ``__main__`` with ``sys.argv = [SCRIPT.py, args...]``; stdin and stdout are
the terminal's, Ctrl-C raises KeyboardInterrupt in it as usual, and its exit code is this
command's exit code. ``--report`` prints the devices' final state to stderr afterwards.

The board keeps its pins' state between runs in a small JSON file, as a real Pi keeps it until
power-off, so a script re-run after skipping ``cleanup()`` gets RPi.GPIO's "This channel is
already in use" warning. The file is written at every pin change, so a script killed by any
signal (SIGKILL too) leaves its outputs as they were, as real pins latch; a software-PWM pin keeps
the level its wave had. The script's ``atexit`` handlers run before the final state is written
and the report printed. The file is ``--state FILE``, else ``$QAVOID_PI_STATE``, else
``qavoid-pi-sim.json`` in ``$XDG_RUNTIME_DIR`` (or the temporary directory); ``--reset-state``
starts from the power-on state.
"""
import argparse
import atexit
import builtins
import io
import os
import re
import sys
import tempfile
import types

from . import Board, SimCar, SimHCSR04, SimL298N, VirtualClock, install, vtime
from .devices import SimButton, SimInput, StepSchedule
from .floor import TRACKS, Floor, SimLineSensor

_HCSR04_KEYS = {"trig": int, "echo": int, "distance_cm": float, "fault": str, "noise_cm": float,
                "seed": int}
_SCHEDULE_KEY = re.compile(r"t(\d+(\.\d*)?|\.\d+)$")        # t2=10: 10 cm from 2 s


def _pin_or_high(text):
    return "high" if text == "high" else int(text)


_L298N_KEYS = {"ena": _pin_or_high, "in1": int, "in2": int, "enb": _pin_or_high, "in3": int,
               "in4": int}
_LINE_KEYS = {"pin": int, "track": str}


def parse_spec(text, keys, what, schedule=False):
    """``"trig=23,echo=24"`` -> ``{"trig": 23, "echo": 24}``, checked against ``keys``.

    With ``schedule``, items ``tS=V`` (S seconds, V a float) are collected, in order, as
    ``out["schedule"] = [(S, V), ...]``.
    """
    out = {}
    for item in filter(None, text.split(",")):
        name, sep, value = item.partition("=")
        if schedule and sep and _SCHEDULE_KEY.match(name):
            try:
                out.setdefault("schedule", []).append((float(name[1:]), float(value)))
            except ValueError:
                raise argparse.ArgumentTypeError(f"{what}: {name}={value!r} is not a number")
            continue
        if not sep or name not in keys:
            raise argparse.ArgumentTypeError(
                f"{what}: bad item {item!r}; expected key=value with key in {sorted(keys)}"
                + (" or tSECONDS=CM" if schedule else ""))
        try:
            out[name] = keys[name](value)
        except ValueError:
            kind = "BCM pin or 'high'" if keys[name] is _pin_or_high else keys[name].__name__
            raise argparse.ArgumentTypeError(f"{what}: {name}={value!r} is not a {kind}")
    return out


def parse_button(text):
    """``"17:2,5-6.5"`` -> ``(17, [(2.0, 2.1), (5.0, 6.5)])`` (a press without an end lasts 0.1 s)."""
    pin, sep, times = text.partition(":")
    try:
        bcm = int(pin)
        presses = []
        for item in filter(None, times.split(",")):
            down, dash, up = item.partition("-")
            presses.append((float(down), float(up) if dash else float(down) + 0.1))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not PIN:T[-T2],... (BCM pin, then press times in seconds, "
            f"e.g. 17:2,5-6.5)") from None
    if not sep or not presses:
        raise argparse.ArgumentTypeError(f"{text!r} has no press times (e.g. 17:2,5-6.5)")
    return bcm, presses


def _level(text, what):
    if text in ("0", "1"):
        return int(text)
    if text in ("z", "Z"):
        return None
    raise argparse.ArgumentTypeError(f"level {text!r} is not 0, 1 or z (not driven)")


def parse_input(text):
    """``"4:0,t2=1,t2.5=z"`` -> ``(4, 0, [(2.0, 1), (2.5, None)])``."""
    pin, sep, rest = text.partition(":")
    items = rest.split(",")
    try:
        bcm = int(pin)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: {pin!r} is not a BCM pin") from None
    if not sep or not items[0]:
        raise argparse.ArgumentTypeError(f"{text!r} is not PIN:LEVEL[,tS=LEVEL...] (e.g. 4:0,t2=1,t3=z)")
    initial, schedule = _level(items[0], "--input"), []
    for item in items[1:]:
        name, eq, value = item.partition("=")
        if not eq or not _SCHEDULE_KEY.match(name):
            raise argparse.ArgumentTypeError(f"bad item {item!r} in {text!r}; expected tSECONDS=LEVEL")
        schedule.append((float(name[1:]), _level(value, "--input")))
    return bcm, initial, schedule


def default_state_file():
    """``$QAVOID_PI_STATE``, else ``qavoid-pi-sim.json`` in ``$XDG_RUNTIME_DIR`` or the temp dir."""
    if os.environ.get("QAVOID_PI_STATE"):
        return os.environ["QAVOID_PI_STATE"]
    folder = os.environ.get("XDG_RUNTIME_DIR") or tempfile.gettempdir()
    return os.path.join(folder, "qavoid-pi-sim.json")


def build_parser():
    p = argparse.ArgumentParser(prog="python -m qavoid.pi.sim", description=__doc__.split("\n")[0])
    p.add_argument("--hcsr04", action="append", default=[], metavar="SPEC",
                   type=lambda s: parse_spec(s, _HCSR04_KEYS, "--hcsr04", schedule=True),
                   help="trig=BCM,echo=BCM[,distance_cm=CM[,tS=CM ...],fault=no_echo|stuck_high,"
                        "noise_cm=,seed=]")
    p.add_argument("--l298n", action="append", default=[], metavar="SPEC",
                   type=lambda s: parse_spec(s, _L298N_KEYS, "--l298n"),
                   help="[ena=BCM|high,]in1=BCM,in2=BCM[,enb=BCM|high,in3=BCM,in4=BCM]")
    drive = p.add_mutually_exclusive_group()
    drive.add_argument("--world", metavar="LAYOUT", choices=("train", "test", "random"),
                       help="sonars without distance_cm see a World car driven by the motors")
    drive.add_argument("--line", metavar="SPEC", type=lambda s: parse_spec(s, _LINE_KEYS, "--line"),
                       help=f"pin=BCM,track={'|'.join(sorted(TRACKS))}: IR line sensor on a floor car")
    p.add_argument("--world-scale", type=float, default=20.0,
                   help="World metres per sonar metre (default 20)")
    p.add_argument("--wire", action="append", default=[], metavar="A=B",
                   help="connect BCM pins A and B with a wire")
    p.add_argument("--button", action="append", default=[], metavar="PIN:T[-T2],...",
                   type=parse_button, help="a push button from PIN to GND pressed at these times (s)")
    p.add_argument("--input", action="append", default=[], metavar="PIN:LEVEL[,tS=LEVEL...]",
                   type=parse_input, help="drive an input over time: 0, 1 or z (not driven)")
    p.add_argument("--pi", type=int, choices=(3, 4, 5), default=3, help="the board's model (default 3)")
    p.add_argument("--os", choices=("bullseye", "bookworm"), default=None,
                   help="Raspberry Pi OS release: bullseye (kernel 6.1) or bookworm (kernel 6.6); "
                        "default bullseye, bookworm on a Pi 5")
    p.add_argument("--gpio", choices=("rpi.gpio", "rpi-lgpio"), default="rpi.gpio",
                   help="the package behind `import RPi.GPIO`: RPi.GPIO 0.7.1 (default) or rpi-lgpio")
    p.add_argument("--virtual-clock", action="store_true",
                   help="run the script on a virtual clock: sleeps, timeouts, timers and edge "
                        "callbacks take no real time")
    p.add_argument("--report", action="store_true", help="print the devices' state to stderr at the end")
    p.add_argument("--state", metavar="FILE", help="board state file (see below)")
    p.add_argument("--reset-state", action="store_true", help="start from the power-on state")
    p.add_argument("script")
    p.add_argument("args", nargs=argparse.REMAINDER)
    return p


def _car(board, bridges, world, what):
    motors = [m for b in bridges for m in (b.a, b.b) if m is not None]
    if len(motors) != 2:
        raise SystemExit(f"{what} needs exactly two motors (--l298n with in1..in4, or two "
                         f"--l298n), got {len(motors)}")
    return SimCar(world, motors[0], motors[1])


def build_devices(opts, board):
    """The device models the options ask for, on ``board``: ``(sonars, bridges, car, line)``."""
    sonars, bridges = [], []
    for spec in opts.l298n:
        if not {"in1", "in2"} <= set(spec):
            raise SystemExit("--l298n needs in1 and in2")
        try:
            bridges.append(SimL298N(board, **spec))
        except ValueError as e:
            raise SystemExit(f"--l298n: {e}")
    car = line = None
    if opts.world:
        from ...world import World        # numpy only, but only needed here
        world = World(layout=opts.world, sensors=3, seed=0)
        world.reset()
        car = _car(board, bridges, world, "--world")
        car.distance_scale = float(opts.world_scale)
    elif opts.line:
        if "pin" not in opts.line:
            raise SystemExit("--line needs pin=BCM")
        try:
            floor = Floor(opts.line.get("track", "oval"))
        except ValueError as e:
            raise SystemExit(f"--line: {e}")
        car = _car(board, bridges, floor, "--line")
        line = SimLineSensor(board, opts.line["pin"], car)
    for spec in opts.hcsr04:
        missing = {"trig", "echo"} - set(spec)
        if missing:
            raise SystemExit(f"--hcsr04 needs {sorted(missing)}")
        if "schedule" in spec and "distance_cm" not in spec:
            raise SystemExit("--hcsr04: a schedule tS=CM needs distance_cm= before it")
        if "distance_cm" in spec:
            d = spec["distance_cm"] / 100.0
            if "schedule" in spec:
                d = StepSchedule(d, [(t, cm / 100.0) for t, cm in spec["schedule"]])
        else:
            d = car if opts.world else 1.0
        sonars.append(SimHCSR04(board, spec["trig"], spec["echo"], distance=d,
                                fault=spec.get("fault"), noise_m=spec.get("noise_cm", 0.0) / 100.0,
                                seed=spec.get("seed")))
    inputs = []
    for bcm, presses in opts.button:
        try:
            inputs.append(SimButton(board, bcm, presses))
        except ValueError as e:
            raise SystemExit(f"--button {bcm}: {e}")
    for bcm, initial, schedule in opts.input:
        try:
            inputs.append(SimInput(board, bcm, initial, schedule))
        except ValueError as e:
            raise SystemExit(f"--input {bcm}: {e}")
    return sonars, bridges, car, line, inputs


def pin_report(board):
    """``--report`` lines for the pins the script drove: writes per output, PWM settings in order."""
    out = []
    writes = {}
    for _, bcm, level in board.trace:
        writes.setdefault(bcm, []).append(level)
    for bcm in sorted(writes):
        levels = writes[bcm]
        out.append(f"gpio {bcm}: {len(levels)} writes, {sum(levels)} HIGH, last "
                   f"{'HIGH' if levels[-1] else 'LOW'}")
    waves = {}
    for _, bcm, freq, duty in board.pwm_trace:
        step = "stopped" if duty is None else f"{freq:g} Hz {duty:g}%"
        if waves.get(bcm, [None])[-1] != step:
            waves.setdefault(bcm, []).append(step)
    for bcm in sorted(waves):
        out.append(f"pwm {bcm}: " + " -> ".join(waves[bcm]))
    return out


def report(sonars, bridges, car, line, inputs=()):
    """The ``--report`` lines (a list of str)."""
    out = []
    for s in sonars:
        out.append(f"hcsr04 trig={s.trig} echo={s.echo}: {len(s.pings)} pings"
                   + (f", last {s.pings[-1][1] * 100:.1f} cm" if s.pings else ""))
    for b in bridges:
        out += [m.describe() for m in (b.a, b.b) if m is not None]
    if car is not None:
        car.sync()
        if line is not None:
            f = car.world
            out.append(f"line pin={line.pin} track={f.track}: {f.travelled_m:.2f} m along the line "
                       f"({f.travelled_m / f.length_m:.2f} laps), sensor at most "
                       f"{f.max_off_m * 100:.1f} cm off it")
        else:
            out.append(f"world car: {car.steps} steps, {len(car.crashes)} crashes")
    for s in sonars:
        if s.late_reads:
            worst = max(late for _, late in s.late_reads)
            out.append(f"hcsr04 echo={s.echo}: {len(s.late_reads)} readings unreliable (ECHO read up "
                       f"to {worst * 1e3:.1f} ms late: the process was held up)")
    for d in inputs:
        if isinstance(d, SimButton):
            out.append(f"button pin={d.bcm}: {len(d.presses)} presses, at "
                       + ", ".join(f"{a:g}-{b:g} s" for a, b in d.presses))
        else:
            out.append(f"input pin={d.bcm}: {len(d.schedule)} changes")
    return out


_KEEP = []       # the script's __main__ module lives to the end, as a real script's does


def run_script(path):
    """Run ``path`` as ``__main__`` the way ``python path`` does: its module stays in
    ``sys.modules["__main__"]`` (its globals, PWM objects included, live until the interpreter
    exits, after the ``atexit`` handlers)."""
    with io.open_code(os.path.abspath(path)) as f:
        code = compile(f.read(), path, "exec")
    mod = types.ModuleType("__main__")
    mod.__file__, mod.__builtins__ = path, builtins
    mod.__loader__ = mod.__spec__ = mod.__package__ = None
    _KEEP.append(mod)
    sys.modules["__main__"] = mod
    exec(code, mod.__dict__)


def main(argv=None):
    opts = build_parser().parse_args(argv)
    try:
        board = Board(clock=VirtualClock() if opts.virtual_clock else None, pi=opts.pi,
                      system=opts.os)
    except ValueError as e:
        raise SystemExit(f"--pi {opts.pi} --os {opts.os}: {e}")
    state = opts.state or default_state_file()
    if not opts.reset_state:
        try:
            board.load_state(state)
        except ValueError as e:
            raise SystemExit(str(e))
    devices = build_devices(opts, board)
    for w in opts.wire:
        a, _, b = w.partition("=")
        board.connect(int(a), int(b))
    if opts.virtual_clock:
        reasons = vtime.check_script(opts.script)
        if reasons:
            raise SystemExit("--virtual-clock cannot run this script (run it without the flag):\n  "
                             + "\n  ".join(reasons))
    board.persist(state)        # from here on every pin change is on disk at once
    gpio = install(board, library=opts.gpio)
    monitor = vtime.StallMonitor(board.clock).start() if opts.virtual_clock else None

    def at_exit():
        # registered before the script runs, so it runs after the script's own atexit handlers
        # (gpiozero's closes its devices and calls GPIO.cleanup()), as the last thing
        if monitor is not None:
            monitor.stop()
        gpio._sim.events.close()    # RPi.GPIO's own atexit: unexport its sysfs lines
        board.persist(None)
        board.save_state(state)
        if opts.report:
            print("\n".join(report(*devices) + pin_report(board)), file=sys.stderr, flush=True)

    atexit.register(at_exit)
    sys.argv = [opts.script] + opts.args
    sys.path.insert(0, os.path.dirname(os.path.abspath(opts.script)))
    try:
        run_script(opts.script)
    finally:
        if opts.virtual_clock:
            board.clock.detach()      # threads still running finish in virtual time without us


if __name__ == "__main__":
    main()
